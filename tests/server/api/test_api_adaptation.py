"""Which /adapt requests run on the event loop (short) and which in a worker thread; the
incumbent rule's answer and its bad input; act "nearest" (in process, on a real SQLite
file)."""

from __future__ import annotations

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy.orm import Session

from server.api.adaptation import adapt_work
from server.learning.data import OfflineData
from server.learning.presets import make_config
from server.learning.synthetic import synthetic_arrays
from server.learning.trainer import train
from server.settings import Settings
from server.store.tables import Policy
from shared.training_schemas import AdaptIn
from tests.server.api.conftest import DOMAIN, store_model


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


@pytest.fixture(scope="module")
def conservative_model():
    """A tiny pandr-c model (synthetic data: 3 variants, 3 policies)."""
    arrays = synthetic_arrays(
        num_variants=3, num_policies=3, episodes_per_pair=3, episode_length=20, min_length=12
    )
    config = make_config("smoke", {"segment_length": 10, "value_heads": 2})
    return train(OfflineData.from_arrays(arrays), "pandr-c", config, seed=0)


def _store_policy(api: TestClient, policy_id: int, variant: int | None, role: str) -> None:
    with Session(api.app.state.engine) as session:
        session.add(
            Policy(
                id=policy_id,
                domain=DOMAIN,
                variant=variant,
                name=f"p{policy_id}",
                architecture={},
                stats={"role": role},
                weights_bytes=1,
                weights_sha256="0" * 64,
                weights=b"0",
            )
        )
        session.commit()


@pytest.mark.slow  # trains a model
def test_act_nearest_answers_the_nearest_variants_own_collector(
    api: TestClient, conservative_model
) -> None:
    model = conservative_model
    model_id = store_model(api, model)
    centroids = model.env_centroids.numpy()
    body = {
        "model": model_id,
        "z_e": centroids[2].tolist(),  # exactly the third train variant's centroid
        "initial_states": [[0.2] * model.spec.obs_dim],
        "act": "nearest",
    }
    before = len(api.get("/adaptations").json())
    none = api.post("/adapt", json=body)  # no policy row says where a collector was trained
    assert none.status_code == 409 and "act" in none.text and "nearest" in none.text
    assert len(api.get("/adaptations").json()) == before
    variants, policies = model.variant_ids, model.policy_ids
    _store_policy(api, policies[0], variants[0], "collector")
    _store_policy(api, policies[1], variants[2], "snapshot")  # not a collector: no home
    _store_policy(api, policies[2], variants[1], "collector")
    answer = api.post("/adapt", json=body).json()
    # variant 2 has no collector of its own: the nearest variant that has one
    order = np.argsort(np.linalg.norm(centroids - centroids[2], axis=1), kind="stable")
    home = {variants[0]: policies[0], variants[1]: policies[2]}
    expected = next(variants[i] for i in order if variants[i] in home)
    assert answer["method"] == "nearest" and answer["nearest_variant"] == expected
    assert answer["mixture"] == {"policies": [home[expected]], "weights": [1.0]}
    assert answer["gain_confident"] is True and answer["step"] == 0
    row = next(r for r in answer["policies"] if r["policy"] == home[expected])
    assert answer["z_pi"] == pytest.approx(row["z_pi"])
    assert answer["predicted_value"] == pytest.approx(row["predicted_value"])
    assert [c["step"] for c in answer["candidates"]] == [0]
    # the incumbent rule judges the switch to that collector
    rule = api.post("/adapt", json={**body, "incumbent": home[expected]}).json()["incumbent"]
    assert rule["gain"] == pytest.approx(0.0, abs=1e-4) and rule["confident"] is False
    # the default act of the model is its config's: decoded ascent here
    assert api.post("/adapt", json={**body, "act": None}).json()["method"] == "gradient_ascent"
