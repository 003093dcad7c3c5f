"""Training as server jobs, through the HTTP API of a real server process."""

from __future__ import annotations

import json
import time

import pytest
import safetensors
from safetensors.numpy import load as load_safetensors

from client.api import ApiError
from tests.integration.conftest import DOMAIN, invoke_client, wait_for_job

pytestmark = pytest.mark.slow

METRICS = ("env_id_accuracy", "policy_id_accuracy", "club_mi", "value_r2")
LONG_CONFIG = {"representation_steps": 200_000}


@pytest.mark.parametrize("algorithm", ["pandr", "pdvf"])
def test_smoke_training_yields_a_downloadable_model(live_server, smoke_models, algorithm) -> None:
    client = live_server.client()
    job = smoke_models[algorithm]
    assert job["state"] == "succeeded", job
    assert job["progress"]["fraction"] == 1.0
    assert job["losses"], "the job resource reports its losses"
    model = client.get_model(job["model"])
    assert model["algorithm"] == algorithm and model["domain"] == DOMAIN
    for name in METRICS:
        assert name in model["metrics"]
    assert 0.0 <= model["metrics"]["env_id_accuracy"] <= 1.0
    weights = client.get_model_weights(model["id"])
    tensors = load_safetensors(weights)  # safetensors only: no pickle anywhere
    assert any(name.startswith("value.") for name in tensors)
    assert any(name.startswith("policy_decoder.") for name in tensors)
    assert model["id"] in {m["id"] for m in client.list_models(domain=DOMAIN)}
    assert safetensors.deserialize(weights)


def test_client_train_prints_the_model_resource(live_server, smoke_dataset) -> None:
    done = invoke_client(
        "train",
        "--domain",
        DOMAIN,
        "--dataset",
        smoke_dataset,
        "--algo",
        "pandr-no-mi",
        "--preset",
        "smoke",
        "--server",
        live_server.url,
        "--json",
    )
    assert done.returncode == 0, done.stderr
    model = json.loads(done.stdout)
    assert model["algorithm"] == "pandr-no-mi"
    assert set(METRICS) <= set(model["metrics"])


def test_bad_job_requests_are_refused(live_server, smoke_dataset) -> None:
    client = live_server.client()
    before = len(client.list_jobs())
    cases = [
        ({"algorithm": "pandr++"}, 422, "algorithm"),
        ({"dataset": "no-such-dataset"}, 404, "dataset"),
        ({"preset": "huge"}, 422, "preset"),
        ({"config": {"learning_speed": 3}}, 422, "config"),
    ]
    for change, status, field in cases:
        body = {
            "dataset": smoke_dataset,
            "algorithm": "pandr",
            "seed": 0,
            "preset": "smoke",
            **change,
        }
        with pytest.raises(ApiError) as error:
            client.submit_job(**body)
        assert error.value.status == status, (change, error.value)
        assert field in error.value.detail
    assert len(client.list_jobs()) == before


def test_a_running_job_can_be_cancelled(live_server, smoke_dataset, smoke_models) -> None:
    client = live_server.client()
    job = client.submit_job(smoke_dataset, "pandr", preset="smoke", config=LONG_CONFIG)
    deadline = time.monotonic() + 60
    while client.get_job(job["id"])["state"] != "running" and time.monotonic() < deadline:
        time.sleep(0.2)
    client.cancel_job(job["id"])
    final = wait_for_job(client, job["id"], timeout_s=60)
    assert final["state"] == "cancelled"
    assert final["model"] is None
