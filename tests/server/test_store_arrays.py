"""The store in process: ingestion's all-or-nothing insert and the training-array path."""

from __future__ import annotations

import base64
from collections.abc import Iterator

import numpy as np
import pytest
import safetensors.numpy
from sqlalchemy import func, select
from sqlalchemy.orm import Session, sessionmaker

from server.db import make_engine, make_sessionmaker
from server.schema import upgrade
from server.store.arrays import load_dataset_arrays
from server.store.datasets import create_dataset
from server.store.errors import Invalid, NotFound
from server.store.ingest import insert_episodes
from server.store.policies import create_policy
from server.store.tables import Episode
from shared.codec import decode_batch, encode_episodes
from shared.schemas import DatasetIn, PolicyIn
from tests.server.store_helpers import DOMAIN, SPEC, episode


@pytest.fixture
def sessions(database_url: str) -> Iterator[sessionmaker[Session]]:
    upgrade(database_url)
    engine = make_engine(database_url)
    try:
        yield make_sessionmaker(engine)
    finally:
        engine.dispose()


def add_dataset(sessions: sessionmaker[Session], name: str, domain: str = DOMAIN) -> None:
    with sessions() as session:
        create_dataset(session, DatasetIn(name=name, domain=domain))


def add_policy(sessions: sessionmaker[Session], domain: str = DOMAIN) -> int:
    weights = safetensors.numpy.save({"w": np.ones(3, np.float32)})
    request = PolicyIn(
        domain=domain, variant=0, architecture={}, weights=base64.b64encode(weights).decode()
    )
    with sessions() as session:
        return create_policy(session, request)


def test_arrays_follow_the_documented_layout(sessions) -> None:
    rng = np.random.default_rng(0)
    add_dataset(sessions, "cheetah")
    add_dataset(sessions, "other")
    policy = add_policy(sessions)
    sent = [
        episode(rng, 3, variant=2, policy=policy, terminated=True),
        episode(rng, 1),
        episode(rng, 5, variant=7),
    ]
    with sessions() as session:
        insert_episodes(session, "other", [episode(rng, 4)])  # must not leak into "cheetah"
    with sessions() as session:
        first = insert_episodes(session, "cheetah", sent[:2])
    with sessions() as session:
        second = insert_episodes(session, "cheetah", decode_batch(encode_episodes(sent[2:])))
    with sessions() as session:
        arrays = load_dataset_arrays(session, "cheetah")

    assert arrays["episode_id"].tolist() == first + second
    assert arrays["lengths"].tolist() == [3, 1, 5]
    assert arrays["variant"].tolist() == [2, -1, 7]
    assert arrays["policy"].tolist() == [policy, -1, -1]
    assert arrays["terminated"].tolist() == [True, False, False]
    assert arrays["observations"].dtype == np.float32
    assert arrays["observations"].shape == (9 + 3, SPEC.observation_dim)
    assert arrays["actions"].shape == (9, SPEC.action_dim) and arrays["rewards"].shape == (9,)
    offsets = np.concatenate([[0], np.cumsum(arrays["lengths"])])
    for i, ep in enumerate(sent):
        steps = slice(offsets[i], offsets[i + 1])
        observations = slice(offsets[i] + i, offsets[i + 1] + i + 1)
        np.testing.assert_array_equal(
            arrays["observations"][observations], ep["observations"].astype(np.float32)
        )
        np.testing.assert_array_equal(arrays["actions"][steps], ep["actions"].astype(np.float32))
        np.testing.assert_array_equal(arrays["rewards"][steps], ep["rewards"].astype(np.float32))


def test_empty_and_unknown_datasets(sessions) -> None:
    add_dataset(sessions, "empty")
    with sessions() as session:
        arrays = load_dataset_arrays(session, "empty")
        assert arrays["observations"].shape == (0, SPEC.observation_dim)
        assert all(len(a) == 0 for a in arrays.values())
        with pytest.raises(NotFound, match="dataset: no dataset named 'missing'"):
            load_dataset_arrays(session, "missing")


def count_episodes(sessions: sessionmaker[Session]) -> int:
    with sessions() as session:
        return session.scalar(select(func.count(Episode.id)))


def test_a_batch_with_one_bad_episode_stores_nothing(sessions) -> None:
    rng = np.random.default_rng(1)
    add_dataset(sessions, "cheetah")
    swimmer_policy = add_policy(sessions, domain="swimmer-fluid")
    bad_cases = [
        (episode(rng, 2, policy=swimmer_policy), r"episodes\[1\].policy: .*swimmer-fluid"),
        (episode(rng, 2, policy=swimmer_policy + 100), r"episodes\[1\].policy: unknown"),
        (episode(rng, 2, variant=len(SPEC.variants)), r"episodes\[1\].variant"),
        ({**episode(rng, 2), "params": {"gravity": 1.0}}, r"episodes\[1\].params.gravity"),
        ({**episode(rng, 2), "params": {"mass_scale": 50.0}}, r"outside \[0.1, 5.0\]"),
        ({**episode(rng, 2), "actions": np.zeros((2, 5))}, r"episodes\[1\].actions: width 5"),
    ]
    for bad, message in bad_cases:
        with sessions() as session, pytest.raises(Invalid, match=message):
            insert_episodes(session, "cheetah", [episode(rng, 2), bad, episode(rng, 2)])
    assert count_episodes(sessions) == 0
