"""Concurrent writers against one real server: all land, none sees "database is locked"."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from benchmarks.ingest import random_episode
from shared.domains import get_domain

pytestmark = pytest.mark.slow

DOMAIN = "spaceship-charge"
SPEC = get_domain(DOMAIN)
WRITERS = 8
EPISODES_PER_WRITER = 50


def episode(rng: np.random.Generator, writer: int, index: int) -> dict:
    steps = int(rng.integers(5, SPEC.episode_length + 1))
    return random_episode(rng, SPEC, steps, variant=writer, seed=index, terminated=True)


def test_eight_concurrent_writers_all_land(backend_factory, unique_name) -> None:
    server = backend_factory()
    name = unique_name("concurrent")
    with server.client() as client:
        client.create_dataset(name, DOMAIN)

    def write(writer: int) -> tuple[list[int], int]:
        rng = np.random.default_rng(writer)
        ids, steps = [], 0
        with server.client(timeout=120.0) as client:
            for index in range(EPISODES_PER_WRITER):  # one request (transaction) per episode
                sent = episode(rng, writer, index)
                ids += client.post_episodes(name, [sent], binary=index % 2 == 0)
                steps += len(sent["rewards"])
        return ids, steps

    with ThreadPoolExecutor(WRITERS) as pool:
        results = list(pool.map(write, range(WRITERS)))

    ids = [i for writer_ids, _ in results for i in writer_ids]
    assert len(ids) == len(set(ids)) == WRITERS * EPISODES_PER_WRITER
    with server.client() as client:
        summary = client.dataset_summary(name)
        assert summary["episodes"] == WRITERS * EPISODES_PER_WRITER
        assert summary["transitions"] == sum(steps for _, steps in results)
        per_variant = {p["variant"]: p["episodes"] for p in summary["pairs"]}
        assert per_variant == dict.fromkeys(range(WRITERS), EPISODES_PER_WRITER)
        listed = client.list_episodes(name, limit=1000)
        assert sorted(e["id"] for e in listed["episodes"]) == sorted(ids)
    log = server.log()
    assert "database is locked" not in log and "Traceback" not in log
