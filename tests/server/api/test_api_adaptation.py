"""Which /adapt requests run on the event loop (short) and which in a worker thread; the
incumbent rule's answer and its bad input (in process, on a real SQLite file)."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from server.api.adaptation import adapt_work
from server.settings import Settings
from shared.training_schemas import AdaptIn
from tests.server.api.conftest import store_model


def request(**fields) -> AdaptIn:
    return AdaptIn(model=1, z_e=[0.0] * 8, initial_states=[[0.0, 0.0]], **fields)


def test_adapt_work_is_steps_times_starts_times_states() -> None:
    assert adapt_work(request()) == 100 * 16  # defaults: 100 steps, the presets' 16 starts
    assert adapt_work(request(steps=200, starts=4)) == 800
    many = AdaptIn(model=1, z_e=[0.0] * 8, initial_states=[[0.0, 0.0]] * 5, steps=100, starts=16)
    assert adapt_work(many) == 8000
    assert adapt_work(request(steps=0)) == 0


def test_the_default_limit_keeps_the_benchmark_request_inline_and_big_ones_off_the_loop(
    monkeypatch,
) -> None:
    monkeypatch.delenv("PANDR_INLINE_ADAPT_WORK", raising=False)
    limit = Settings().inline_adapt_work
    assert adapt_work(request()) <= limit < adapt_work(request(steps=1000, starts=256))
    monkeypatch.setenv("PANDR_INLINE_ADAPT_WORK", "0")
    assert Settings().inline_adapt_work == 0


@pytest.mark.slow  # trains a model
def test_adapt_scores_the_incumbent_and_rejects_one_the_model_lacks(
    api: TestClient, trained_model
) -> None:
    model_id = store_model(api, trained_model)
    spec = trained_model.spec
    body = {
        "model": model_id,
        "z_e": [0.1] * spec.env_dim,
        "initial_states": [[0.2] * spec.obs_dim, [-0.3] * spec.obs_dim],
        "steps": 5,
        "starts": 2,
    }
    plain = api.post("/adapt", json=body).json()
    assert plain["incumbent"] is None
    worst = min(plain["policies"], key=lambda row: row["predicted_value"])
    answer = api.post("/adapt", json={**body, "incumbent": worst["policy"]}).json()
    rule = answer["incumbent"]
    assert rule["policy"] == worst["policy"]
    assert rule["predicted_value"] == pytest.approx(worst["predicted_value"])
    # one value head (pandr-no-mi): no spread, kappa 0, the gain a plain difference of
    # what the client would switch to (z_pi where gain_confident, else the V-ranked)
    assert rule["gain_std"] == 0.0 and rule["kappa"] == 0.0
    switch_to = answer if answer["gain_confident"] else answer["ranked"]
    assert rule["gain"] == pytest.approx(
        switch_to["predicted_value"] - worst["predicted_value"], rel=1e-4, abs=1e-6
    )
    assert rule["confident"] is (rule["gain"] > 1e-6)
    # the incumbent as what the client would switch to: no gain, not confident
    same = api.post("/adapt", json={**body, "incumbent": answer["ranked"]["policy"], "steps": 0})
    assert same.json()["incumbent"]["confident"] is False
    before = len(api.get("/adaptations").json())
    unknown = api.post("/adapt", json={**body, "incumbent": 987654})
    assert unknown.status_code == 422
    assert "incumbent" in unknown.text and "987654" in unknown.text
    assert len(api.get("/adaptations").json()) == before  # nothing recorded
