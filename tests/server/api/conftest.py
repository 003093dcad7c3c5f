"""In-process app fixtures: `create_app` over a real, migrated SQLite file, driven by
Starlette's TestClient (lifespan included; the job runner off, so jobs stay queued)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy.orm import Session

from benchmarks.ingest import random_episode
from server.app import create_app
from server.learning.checkpoint import model_to_safetensors
from server.learning.data import OfflineData
from server.learning.presets import make_config
from server.learning.synthetic import synthetic_arrays
from server.learning.trainer import train
from server.schema import upgrade
from server.settings import Settings
from server.store.files import write_model_files
from server.store.tables import Dataset, Model, utc_now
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


@pytest.fixture(scope="module")
def trained_model():
    """A tiny trained pandr model (synthetic data, smoke preset; about a second)."""
    arrays = synthetic_arrays(
        num_variants=2, num_policies=2, episodes_per_pair=3, episode_length=20, min_length=12
    )
    return train(
        OfflineData.from_arrays(arrays),
        "pandr-no-mi",
        make_config("smoke", {"segment_length": 10}),
        seed=0,
    )


def store_model(api: TestClient, model, dataset_name: str = "trained") -> int:
    settings = api.app.state.settings
    weights, config = model_to_safetensors(model)
    weights_file, digest = write_model_files(
        settings.checkpoints_dir, "model-test", weights, {"config": config}
    )
    with Session(api.app.state.engine) as session:
        dataset = Dataset(name=dataset_name, domain=DOMAIN)
        session.add(dataset)
        session.flush()
        row = Model(
            dataset_id=dataset.id,
            domain=DOMAIN,
            algorithm=model.algorithm,
            seed=0,
            config=config,
            metrics=config["metrics"],
            weights_file=weights_file,
            weights_sha256=digest,
            created=utc_now(),
        )
        session.add(row)
        session.commit()
        return row.id
