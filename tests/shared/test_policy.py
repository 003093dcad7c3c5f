"""The collector actor rebuilt from safetensors acts as the SB3 policy it came from."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from stable_baselines3 import PPO

from client.collect.training import actor_from_sb3
from shared.domains import make_env
from shared.policy import Actor, ActorConfig, actor_from_safetensors, actor_to_safetensors


@pytest.fixture(scope="module")
def sb3_model() -> PPO:
    torch.manual_seed(0)
    env = make_env("swimmer-fluid", 3)
    model = PPO("MlpPolicy", env, seed=3, device="cpu",
                policy_kwargs={"net_arch": {"pi": [64, 64], "vf": [64, 64]},
                               "activation_fn": torch.nn.Tanh})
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
