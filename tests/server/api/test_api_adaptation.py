"""Which /adapt requests run on the event loop (short) and which in a worker thread; the
incumbent rule's answer and its bad input; acts "nearest" and "rollout" (in process, on a
real SQLite file)."""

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
from server.learning.world_model import predicted_returns
from server.settings import Settings
from server.store.tables import Policy
from shared.domains import get_domain
from shared.domains.rules import RULES
from shared.policy import Actor, ActorConfig, actor_to_safetensors
from shared.training_schemas import AdaptIn
from shared.value import beats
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


def tiny_model(algorithm: str, **shape: int):
    """A tiny conservative model (synthetic data: 3 variants, 3 policies), smoke preset."""
    arrays = synthetic_arrays(
        num_variants=3, num_policies=3, episodes_per_pair=3, episode_length=20, **shape
    )
    config = make_config("smoke", {"segment_length": 10, "value_heads": 2})
    return train(OfflineData.from_arrays(arrays), algorithm, config, seed=0)


@pytest.fixture(scope="module")
def conservative_model():
    """A tiny pandr-c model."""
    return tiny_model("pandr-c", min_length=12)


def _store_policy(
    api: TestClient,
    policy_id: int,
    variant: int | None,
    role: str,
    architecture: dict | None = None,
    weights: bytes = b"0",
) -> None:
    with Session(api.app.state.engine) as session:
        session.add(
            Policy(
                id=policy_id,
                domain=DOMAIN,
                variant=variant,
                name=f"p{policy_id}",
                architecture=architecture or {},
                stats={"role": role},
                weights_bytes=len(weights),
                weights_sha256="0" * 64,
                weights=weights,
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


@pytest.fixture(scope="module")
def world_model_model():
    """A tiny pandr-cm model of 2-d states."""
    return tiny_model("pandr-cm", obs_dim=2)


def _store_actor(api: TestClient, policy_id: int, action: float) -> Actor:
    """A collector whose own policy always takes `action` in both action dimensions."""
    config = ActorConfig(obs_dim=2, act_dim=2, action_low=(-1.0, -1.0), action_high=(1.0, 1.0))
    tensors = {name: np.zeros(shape, np.float32) for name, shape in config.layer_shapes().items()}
    tensors["mean.bias"][:] = action
    actor = Actor(config, tensors)
    weights, _ = actor_to_safetensors(actor)
    _store_policy(api, policy_id, None, "collector", config.to_json(), weights)
    return actor


@pytest.mark.slow  # trains a model
def test_act_rollout_answers_the_collector_the_world_model_predicts_best(
    api: TestClient, world_model_model, conservative_model
) -> None:
    model = world_model_model
    model_id = store_model(api, model)
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(20, 2))
    context = {
        "observations": obs.tolist(),
        "actions": rng.uniform(-1, 1, size=(20, 2)).tolist(),
        "rewards": [0.0] * 20,
        "next_observations": (obs + rng.normal(0, 0.1, size=(20, 2))).tolist(),
    }
    starts = [[0.1, -0.2], [0.3, 0.0]]
    body = {"model": model_id, "context": context, "initial_states": starts, "act": "rollout"}
    actions = zip(model.policy_ids, (-0.8, 0.1, 0.9), strict=True)
    actors = {p: _store_actor(api, p, a) for p, a in actions}
    answer = api.post("/adapt", json=body).json()
    assert answer["method"] == "rollout" and answer["gain_confident"] is True
    predicted = {row["policy"]: row["predicted_return"] for row in answer["rollout_returns"]}
    assert set(predicted) == set(model.policy_ids)
    best = max(predicted, key=predicted.__getitem__)
    assert answer["mixture"] == {"policies": [best], "weights": [1.0]}
    rows = np.concatenate(
        [obs, np.asarray(context["actions"]), np.asarray(context["next_observations"]) - obs], 1
    )
    world = model.world_model
    expected = predicted_returns(
        world,
        world.encode(rows),
        [actors[p].act for p in model.policy_ids],
        np.asarray(starts),
        get_domain(DOMAIN).episode_length,
        RULES[DOMAIN],  # spaceship-charge states its ends and rewards: the server uses them
    )
    assert [predicted[p] for p in model.policy_ids] == pytest.approx(expected.tolist(), rel=1e-5)
    # the incumbent rule asks the world model: switch only to what it predicts higher
    worst = min(predicted, key=predicted.__getitem__)
    keep = api.post("/adapt", json={**body, "incumbent": best}).json()["incumbent"]
    assert keep["gain"] == 0.0 and keep["confident"] is False
    switch = api.post("/adapt", json={**body, "incumbent": worst}).json()["incumbent"]
    assert switch["gain"] == pytest.approx(predicted[best] - predicted[worst])
    assert switch["confident"] is beats(predicted[best] - predicted[worst], 0.0)
    before = len(api.get("/adaptations").json())
    by_z_e = api.post("/adapt", json={**body, "context": None, "z_e": [0.0] * model.spec.env_dim})
    assert by_z_e.status_code == 422 and "context" in by_z_e.text
    plain = store_model(api, conservative_model, "plain")  # pandr-c: no world model
    other = api.post("/adapt", json={**body, "model": plain, "initial_states": [[0.0] * 4]})
    assert other.status_code == 409 and "rollout" in other.text and "world model" in other.text
    assert len(api.get("/adaptations").json()) == before
