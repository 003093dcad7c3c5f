"""One collector's training unit: real PPO on real envs, tiny budgets."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from stable_baselines3.common.vec_env import DummyVecEnv

from client.collect.presets import PPO_SETTINGS
from client.collect.training import (
    LeanDummyVecEnv,
    SigmoidTanh,
    actor_from_sb3,
    build_ppo,
    learn,
    make_training_env,
)
from client.collect.units import CollectorJob, train_collector
from shared.domains import make_env
from shared.policy import actor_from_safetensors

pytestmark = pytest.mark.slow

TINY_SHIP = dataclasses.replace(
    PPO_SETTINGS["spaceship-charge"], n_envs=16, n_steps=32, batch_size=256
)


def test_collector_unit_returns_a_loadable_actor_and_its_stats() -> None:
    job = CollectorJob(
        "spaceship-charge",
        3,
        seed=1,
        ppo_steps=1000,
        eval_episodes=3,
        preset="smoke",
        settings=TINY_SHIP,
    )
    result = train_collector(job)
    actor = actor_from_safetensors(result.weights, result.architecture)
    assert actor.act(np.zeros((5, 2))).shape == (5, 2)
    stats = result.stats
    assert (stats["preset"], stats["seed"], stats["variant"]) == ("smoke", 1, 3)
    assert stats["training_steps"] == 1024  # whole rollouts of 16 envs x 32 steps
    assert stats["train_steps_per_s"] > 0 and stats["eval_episodes"] == 3
    assert 0.0 <= stats["random_return_mean"] <= 1.0 and 0.0 <= stats["return_mean"] <= 1.0
    assert stats["ppo"]["vec_env"] == "spaceship" and stats["ppo"]["shaped_reward"]
    again = train_collector(job)
    assert again.weights == result.weights  # same seed, same collector
    other = train_collector(dataclasses.replace(job, seed=2))
    assert other.weights != result.weights


def test_lean_vec_env_steps_like_dummy_vec_env() -> None:
    def fns():
        return [lambda: make_env("halfcheetah-mass", 2) for _ in range(3)]

    lean, dummy = LeanDummyVecEnv(fns()), DummyVecEnv(fns())
    lean.seed(5)
    dummy.seed(5)
    np.testing.assert_array_equal(lean.reset(), dummy.reset())
    rng = np.random.default_rng(0)
    for _ in range(1005):  # through a time-limit reset
        actions = rng.uniform(-1, 1, size=(3, 6)).astype(np.float32)
        a, b = lean.step(actions), dummy.step(actions)
        for x, y in zip(a[:3], b[:3], strict=True):
            np.testing.assert_array_equal(x, y)
        for info_a, info_b in zip(a[3], b[3], strict=True):
            if "terminal_observation" in info_b:
                np.testing.assert_array_equal(
                    info_a["terminal_observation"], info_b["terminal_observation"]
                )
                assert info_a["TimeLimit.truncated"] == info_b["TimeLimit.truncated"] is True
    assert b[2].sum() == 0  # episodes ran on after the reset


def test_sigmoid_tanh_is_tanh_with_its_gradient() -> None:
    x = torch.linspace(-8, 8, 2001, dtype=torch.float64, requires_grad=True)
    y = SigmoidTanh()(x)
    torch.testing.assert_close(y, torch.tanh(x), atol=1e-12, rtol=0)
    (grad,) = torch.autograd.grad(y.sum(), x)
    torch.testing.assert_close(grad, 1 - torch.tanh(x.detach()) ** 2, atol=1e-12, rtol=0)
    assert torch.autograd.gradcheck(SigmoidTanh(), (x[::97].detach().requires_grad_(),))


def test_lean_kernels_train_the_same_actor_family() -> None:
    """The lean settings build SB3 PPO with SigmoidTanh and fused Adam; the exported numpy
    actor (tanh) acts as the SB3 policy's deterministic action does; validation is
    restored after training."""
    settings = dataclasses.replace(TINY_SHIP, kernels="lean")
    assert settings.to_json()["kernels"] == "lean"
    assert "kernels" not in dataclasses.replace(settings, kernels="torch").to_json()
    env = make_training_env("spaceship-charge", 3, settings, seed=0)
    model = build_ppo(env, settings, seed=0)
    assert {
        type(m).__name__
        for m in model.policy.mlp_extractor.policy_net
        if not isinstance(m, torch.nn.Linear)
    } == {"SigmoidTanh"}
    assert model.policy.optimizer.defaults["fused"] is True
    validating = torch.distributions.Distribution._validate_args
    learn(model, settings, 512)
    assert torch.distributions.Distribution._validate_args == validating
    actor = actor_from_sb3(model.policy, env.action_space)
    observations = np.random.default_rng(1).uniform(-1, 1, size=(64, 2)).astype(np.float32)
    expected, _ = model.predict(observations, deterministic=True)
    np.testing.assert_allclose(actor.act(observations), expected, atol=1e-5)


def test_normalised_collector_with_snapshots_acts_on_raw_observations() -> None:
    """VecNormalize settings: the stored actor carries the statistics and acts on raw
    observations; snapshots are taken after the update that crosses their threshold, carry
    their own role, and reading them leaves the training as it was."""
    settings = dataclasses.replace(
        PPO_SETTINGS["halfcheetah-mass"], n_envs=4, n_steps=64, batch_size=128, n_epochs=1
    )
    job = CollectorJob(
        "halfcheetah-mass",
        2,
        seed=3,
        ppo_steps=1024,
        eval_episodes=1,
        preset="smoke",
        settings=settings,
        snapshots=3,
    )
    result = train_collector(job)
    assert result.architecture["obs_clip"] == 10.0 and "obs_epsilon" in result.architecture
    actor = actor_from_safetensors(result.weights, result.architecture)
    assert actor.config.normalises and actor.tensors["obs_norm.var"].dtype == np.float64
    assert [s.index for s in result.snapshots] == [1, 2, 3]
    # 256 steps per update; thresholds 256, 512, 768 are met after updates 1, 2, 3.
    assert [s.stats["training_steps"] for s in result.snapshots] == [256, 512, 768]
    for snapshot in result.snapshots:
        stats = snapshot.stats
        assert (stats["role"], stats["variant"], stats["snapshots"]) == ("snapshot", 2, 3)
        assert stats["ppo"] == result.stats["ppo"] and "return_mean" in stats
        assert snapshot.weights != result.weights
        assert actor_from_safetensors(snapshot.weights, snapshot.architecture).config.normalises
    plain = train_collector(dataclasses.replace(job, snapshots=0))
    assert plain.weights == result.weights and plain.snapshots == []
    assert result.stats["role"] == "collector" and "attempt" not in result.stats
