"""In-process app fixtures: `create_app` over a real, migrated SQLite file, driven by
Starlette's TestClient (lifespan included; the job runner off, so jobs stay queued)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from benchmarks.ingest import random_episode
from server.app import create_app
from server.schema import upgrade
from server.settings import Settings
from shared.domains import get_domain

DOMAIN = "spaceship-charge"
SPEC = get_domain(DOMAIN)
AppFactory = Callable[..., TestClient]


@pytest.fixture
def app_factory(tmp_path: Path) -> Iterator[AppFactory]:
    """app_factory(**settings) -> a started TestClient over a fresh migrated data dir."""
    clients: list[TestClient] = []

    def make(**settings: object) -> TestClient:
        data_dir = tmp_path / f"app-{len(clients)}"
        configured = Settings(data_dir=data_dir, run_jobs=False, **settings)
        configured.ensure_dirs()
        upgrade(configured.resolved_database_url)
        client = TestClient(create_app(configured))
        client.__enter__()
        clients.append(client)
        return client

    try:
        yield make
    finally:
        for client in clients:
            client.__exit__(None, None, None)


@pytest.fixture
def api(app_factory: AppFactory) -> TestClient:
    return app_factory()


def make_episode(rng: np.random.Generator, steps: int = 5, seed: int | None = None) -> dict:
    return random_episode(rng, SPEC, steps, variant=0, seed=seed)


def episode_json(episode: dict) -> dict:
    return {
        key: value.tolist() if isinstance(value, np.ndarray) else value
        for key, value in episode.items()
    }


def make_dataset(api: TestClient, name: str = "d") -> str:
    response = api.post("/datasets", json={"name": name, "domain": DOMAIN})
    assert response.status_code == 201, response.text
    return name
