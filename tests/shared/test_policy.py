"""The collector actor rebuilt from safetensors acts as the SB3 policy it came from."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch
from safetensors.numpy import save as save_safetensors
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecNormalize

from client.collect.presets import PPO_SETTINGS
from client.collect.training import actor_from_sb3, build_ppo, learn, make_training_env
from shared.domains import make_env
from shared.policy import (
    OBS_MEAN,
    OBS_VAR,
    Actor,
    ActorConfig,
    actor_from_safetensors,
    actor_to_safetensors,
)


@pytest.fixture(scope="module")
def sb3_model() -> PPO:
    torch.manual_seed(0)
    env = make_env("swimmer-fluid", 3)
    model = PPO(
        "MlpPolicy",
        env,
        seed=3,
        device="cpu",
        policy_kwargs={
            "net_arch": {"pi": [64, 64], "vf": [64, 64]},
            "activation_fn": torch.nn.Tanh,
        },
    )
    # Push the weights away from the tiny initial output layer, so clipping matters.
    with torch.no_grad():
        model.policy.action_net.weight.mul_(300.0)
    return model


def test_actor_matches_sb3_deterministic_actions(sb3_model: PPO) -> None:
    actor = actor_from_sb3(sb3_model.policy, sb3_model.action_space)
    observations = np.random.default_rng(0).normal(size=(256, 8)).astype(np.float32)
    expected, _ = sb3_model.predict(observations, deterministic=True)
    actions = actor.act(observations)
    assert actions.shape == (256, 2)
    np.testing.assert_allclose(actions, expected, atol=1e-5)
    # Some actions are clipped to the box, some are not: both paths are compared.
    assert 0 < np.mean(np.abs(actions) == 1.0) < 1


def test_safetensors_round_trip_keeps_the_actor(sb3_model: PPO) -> None:
    actor = actor_from_sb3(sb3_model.policy, sb3_model.action_space)
    data, config = actor_to_safetensors(actor)
    rebuilt = actor_from_safetensors(data, config.to_json())
    assert rebuilt.config == config
    assert config.to_json()["hidden"] == [64, 64] and config.obs_dim == 8
    observations = np.random.default_rng(1).normal(size=(32, 8))
    np.testing.assert_array_equal(rebuilt.act(observations), actor.act(observations))
    np.testing.assert_array_equal(rebuilt.act(observations[0]), actor.act(observations)[0])


def test_config_json_round_trip_and_validation() -> None:
    config = ActorConfig(obs_dim=2, act_dim=2, action_low=(-3.0, -3.0), action_high=(3.0, 3.0))
    assert ActorConfig.from_json(config.to_json()) == config
    with pytest.raises(ValueError, match="activation"):
        ActorConfig(2, 2, (-1.0, -1.0), (1.0, 1.0), activation="swish")
    with pytest.raises(ValueError, match="action_low"):
        ActorConfig(2, 2, (-1.0,), (1.0, 1.0))
    with pytest.raises(ValueError, match="kind"):
        ActorConfig.from_json({**config.to_json(), "kind": "decoder"})


def test_weights_that_do_not_fit_the_config_are_refused() -> None:
    config = ActorConfig(obs_dim=2, act_dim=2, action_low=(-1.0, -1.0), action_high=(1.0, 1.0))
    tensors = {name: np.zeros(shape, np.float32) for name, shape in config.layer_shapes().items()}
    Actor(config, tensors)  # fits
    with pytest.raises(ValueError, match="hidden.0.weight has shape"):
        Actor(config, {**tensors, "hidden.0.weight": np.zeros((64, 3), np.float32)})
    with pytest.raises(ValueError, match="missing"):
        Actor(config, {k: v for k, v in tensors.items() if k != "mean.bias"})


@pytest.fixture(scope="module")
def normalised_model() -> tuple[PPO, VecNormalize]:
    """PPO on VecNormalize(halfcheetah) after one short update: statistics far from 0/1."""
    settings = dataclasses.replace(
        PPO_SETTINGS["halfcheetah-mass"], n_envs=4, n_steps=256, batch_size=256, n_epochs=1
    )
    assert settings.normalize
    env = make_training_env("halfcheetah-mass", 1, settings, seed=0)
    model = build_ppo(env, settings, seed=0)
    learn(model, settings, 1024)
    with torch.no_grad():  # away from the tiny initial output layer, as above
        model.policy.action_net.weight.mul_(300.0)
    assert isinstance(env, VecNormalize)
    return model, env


def test_normalised_actor_acts_on_raw_observations_as_normalise_then_act(
    normalised_model: tuple[PPO, VecNormalize],
) -> None:
    model, env = normalised_model
    actor = actor_from_sb3(model.policy, model.action_space, env)
    assert actor.config.normalises and actor.config.obs_clip == 10.0
    np.testing.assert_array_equal(actor.tensors[OBS_MEAN], env.obs_rms.mean)
    np.testing.assert_array_equal(actor.tensors[OBS_VAR], env.obs_rms.var)
    rng = np.random.default_rng(2)
    raw = env.obs_rms.mean + rng.normal(size=(512, 17)) * np.sqrt(env.obs_rms.var) * 3
    raw[:8] *= 100.0  # far outside: the clip to +-10 matters
    normalised = env.normalize_obs(raw)
    assert np.abs(normalised).max() == 10.0
    # VecNormalize hands the policy float32; the actor keeps float64.
    np.testing.assert_allclose(actor.normalise(raw), normalised, rtol=1e-6, atol=1e-6)
    expected, _ = model.predict(normalised, deterministic=True)
    data, config = actor_to_safetensors(actor)
    rebuilt = actor_from_safetensors(data, json.loads(json.dumps(config.to_json())))
    for candidate in (actor, rebuilt):
        np.testing.assert_allclose(candidate.act(raw), expected, atol=1e-5)
    # Without the statistics the same weights would act otherwise: they do matter here.
    plain = Actor(
        dataclasses.replace(config, obs_clip=None, obs_epsilon=None),
        {k: v for k, v in actor.tensors.items() if not k.startswith("obs_norm.")},
    )
    assert np.abs(plain.act(raw) - expected).max() > 0.5
    assert 0 < np.mean(np.abs(expected) == 1.0) < 1


def test_an_old_format_actor_loads_acts_and_keeps_its_json(sb3_model: PPO) -> None:
    old_json = {
        "kind": "gaussian-mlp-actor",
        "obs_dim": 8,
        "act_dim": 2,
        "hidden": [64, 64],
        "activation": "tanh",
        "action_low": [-1.0, -1.0],
        "action_high": [1.0, 1.0],
    }
    actor = actor_from_sb3(sb3_model.policy, sb3_model.action_space)
    data = save_safetensors(dict(actor.tensors), metadata={"kind": "gaussian-mlp-actor"})
    old = actor_from_safetensors(data, old_json)
    assert not old.config.normalises
    assert json.dumps(old.config.to_json()) == json.dumps(old_json)
    observations = np.random.default_rng(3).normal(size=(64, 8)) * 5
    np.testing.assert_array_equal(old.normalise(observations), observations)
    expected, _ = sb3_model.predict(observations.astype(np.float32), deterministic=True)
    np.testing.assert_allclose(old.act(observations), expected, atol=1e-5)


def test_normalisation_fields_are_checked() -> None:
    with pytest.raises(ValueError, match="obs_clip/obs_epsilon"):
        ActorConfig(2, 2, (-1.0, -1.0), (1.0, 1.0), obs_clip=10.0)
    with pytest.raises(ValueError, match="obs_clip/obs_epsilon"):
        ActorConfig(2, 2, (-1.0, -1.0), (1.0, 1.0), obs_clip=-1.0, obs_epsilon=1e-8)
    config = ActorConfig(2, 2, (-1.0, -1.0), (1.0, 1.0), obs_clip=5.0, obs_epsilon=1e-8)
    assert ActorConfig.from_json(config.to_json()) == config
    tensors = {name: np.ones(shape) for name, shape in config.layer_shapes().items()}
    Actor(config, tensors)
    with pytest.raises(ValueError, match="missing"):
        Actor(config, {k: v for k, v in tensors.items() if k != OBS_VAR})
    with pytest.raises(ValueError, match=">= 0"):
        Actor(config, {**tensors, OBS_VAR: np.array([1.0, -1.0])})
