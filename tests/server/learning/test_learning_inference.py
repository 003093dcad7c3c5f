from __future__ import annotations

import numpy as np
import pytest

from server.learning.inference import (
    adapt,
    decode_actions,
    encode_behaviour,
    encode_context,
    predict_value,
)
from server.learning.presets import make_config
from server.learning.trainer import train

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def neural(tiny_data):
    return train(tiny_data, "pandr-no-mi", make_config("smoke", {"segment_length": 20}), seed=0)


@pytest.fixture(scope="module")
def quadratic(tiny_data):
    return train(tiny_data, "pdvf-cer", make_config("smoke", {"segment_length": 20}), seed=0)


def first_episode(data):
    steps = int(data.lengths[0])
    obs = data.observations[: steps + 1]
    return obs[:-1], data.actions[:steps], obs[1:]


def test_encoders_give_one_embedding_for_any_length(neural, tiny_data):
    obs, act, next_obs = first_episode(tiny_data)
    z_e = encode_context(neural, obs, act, next_obs)
    assert z_e.shape == (8,) and np.all(np.isfinite(z_e))
    long = encode_context(neural, *(np.concatenate([x] * 3) for x in (obs, act, next_obs)))
    assert long.shape == (8,)
    assert encode_behaviour(neural, obs, act).shape == (8,)
    with pytest.raises(ValueError, match="same number of rows"):
        encode_context(neural, obs, act[:-1], next_obs)


def test_adapt_returns_the_best_recorded_iterate(neural, tiny_data):
    obs, act, next_obs = first_episode(tiny_data)
    z_e = encode_context(neural, obs, act, next_obs)
    states = tiny_data.initial_states()[:4]
    result = adapt(neural, z_e, states, steps=30, lr=0.05, starts=8, record_every=10, seed=2)
    assert result["method"] == "gradient_ascent"
    assert [c["step"] for c in result["candidates"]] == [0, 10, 20, 30]
    assert result["predicted_value"] >= max(c["predicted_value"] for c in result["candidates"])
    predicted = predict_value(neural, z_e, np.array([result["z_pi"]]), states)
    assert predicted[0] == pytest.approx(result["predicted_value"], rel=1e-4, abs=1e-4)
    init = adapt(neural, z_e, states, steps=0, starts=3, init="policies", seed=0)
    assert np.allclose(
        init["candidates"][0]["z_pi"],
        neural.policy_centroids[init["candidates"][0]["start"]].numpy(),
    )
    actions = decode_actions(neural, states, np.array(result["z_pi"]))
    assert actions.shape == (4, tiny_data.act_dim)


@pytest.mark.parametrize("name", ["neural", "quadratic"])
def test_policy_rows_carry_the_collectors_centroids(name, request, tiny_data):
    model = request.getfixturevalue(name)
    z_e = encode_context(model, *first_episode(tiny_data))
    result = adapt(model, z_e, tiny_data.initial_states()[:4], steps=5)
    assert [row["policy"] for row in result["policies"]] == model.policy_ids
    assert [row["z_pi"] for row in result["policies"]] == model.policy_centroids.tolist()
    assert result["ranked"] in result["policies"]
    predicted = predict_value(
        model, z_e, model.policy_centroids.numpy(), tiny_data.initial_states()[:4]
    )
    assert [row["predicted_value"] for row in result["policies"]] == pytest.approx(
        predicted.tolist(), rel=1e-5, abs=1e-5
    )


def test_quadratic_models_use_the_closed_form(quadratic, tiny_data):
    obs, act, next_obs = first_episode(tiny_data)
    z_e = encode_context(quadratic, obs, act, next_obs)
    result = adapt(quadratic, z_e, tiny_data.initial_states()[:4])
    assert result["method"] == "closed_form" and len(result["candidates"]) == 2
    first, second = (np.array(c["z_pi"]) for c in result["candidates"])
    assert np.allclose(first, -second) and np.linalg.norm(first) == pytest.approx(1.0, abs=1e-5)


@pytest.mark.parametrize("unit", [False, True])
def test_contrastive_unit_env_puts_z_e_on_the_sphere(tiny_data, unit):
    config = make_config("smoke", {"segment_length": 20, "contrastive_unit_env": unit})
    model = train(tiny_data, "pandr-no-mi", config, seed=0)
    assert model.spec.normalize_env is unit
    z_e = encode_context(model, *first_episode(tiny_data))
    assert (abs(float(np.linalg.norm(z_e)) - 1.0) < 1e-5) is unit
    # PDVF's dynamics z_e is on the sphere whatever the switch says.
    assert train(tiny_data, "pdvf", config, seed=0).spec.normalize_env
