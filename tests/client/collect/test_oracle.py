"""Oracles fine-tuned from the best train collector: the warm start, the pick, the keep."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from client.collect.oracle import StartCandidate, best_start
from client.collect.presets import PPO_SETTINGS, get_preset
from client.collect.resume import TrainedCollectors
from client.collect.training import (
    actor_from_sb3,
    build_ppo,
    make_training_env,
    own_returns,
    warm_start,
)
from client.collect.units import CollectorJob, train_collector
from shared.domains import get_domain, make_env
from shared.policy import actor_from_safetensors, actor_to_safetensors

DOMAIN = "halfcheetah-mass"
SETTINGS = dataclasses.replace(
    PPO_SETTINGS[DOMAIN], n_envs=4, n_steps=64, batch_size=128, n_epochs=1
)


def _candidate(variant: int, seed: int, steps: int = 256) -> StartCandidate:
    """A collector of `variant` after `steps` env steps of statistics and a perturbed actor
    (no training: the test needs distinct weights and statistics, not skill)."""
    env = make_training_env(DOMAIN, variant, SETTINGS, seed)
    model = build_ppo(env, SETTINGS, seed)
    env.reset()
    for _ in range(steps // SETTINGS.n_envs):
        env.step(np.stack([env.action_space.sample() for _ in range(SETTINGS.n_envs)]))
    actor = actor_from_sb3(model.policy, env.action_space, env)
    env.close()
    rng = np.random.default_rng(seed)
    for name, tensor in actor.tensors.items():
        if not name.startswith("obs_norm"):
            actor.tensors[name] = tensor + rng.normal(0, 0.3, tensor.shape).astype(np.float32)
    weights, config = actor_to_safetensors(actor)
    return StartCandidate(variant, weights, config.to_json(), steps)


def test_warm_start_loads_the_actor_and_its_statistics() -> None:
    """After the warm start, the PPO policy behind the normalised env is the candidate:
    extracting it again gives its tensors and its actions on raw observations."""
    candidate = _candidate(0, seed=5)
    env = make_training_env(DOMAIN, 8, SETTINGS, seed=9)
    model = build_ppo(env, SETTINGS, seed=9)
    warm_start(model, env, candidate)
    started = actor_from_sb3(model.policy, env.action_space, env)
    source = candidate.actor()
    for name, tensor in source.tensors.items():
        np.testing.assert_array_equal(started.tensors[name], tensor, err_msg=name)
    assert env.obs_rms.count == candidate.training_steps
    raw = np.stack([make_env(DOMAIN, 8).reset(seed=s)[0] for s in range(6)])
    np.testing.assert_allclose(started.act(raw), source.act(raw), atol=1e-6)
    # what PPO acts with during fine-tuning: normalise with the loaded statistics, then act
    expected, _ = model.predict(env.normalize_obs(raw), deterministic=True)
    np.testing.assert_allclose(source.act(raw), expected, atol=1e-5)
    env.close()


def test_warm_start_refuses_another_architecture() -> None:
    candidate = _candidate(0, seed=5)
    settings = dataclasses.replace(SETTINGS, hidden=(32, 32))
    env = make_training_env(DOMAIN, 8, settings, seed=9)
    with pytest.raises(ValueError, match="hidden layers"):
        warm_start(build_ppo(env, settings, seed=9), env, candidate)
    env.close()


def test_best_start_is_the_highest_return_lowest_variant_among_equals() -> None:
    assert best_start({3: 1.0, 1: 5.0, 2: 4.0}) == 1
    assert best_start({4: 2.0, 2: 2.0}) == 2


@pytest.mark.slow
def test_an_oracle_starts_from_the_best_candidate_and_keeps_the_better(tmp_path) -> None:
    test_variant = get_domain(DOMAIN).test_variants[0]
    starts = (_candidate(0, seed=5), _candidate(1, seed=6))
    job = CollectorJob(
        DOMAIN,
        test_variant,
        seed=2,
        ppo_steps=256,
        eval_episodes=1,
        preset="smoke",
        settings=SETTINGS,
        starts=starts,
    )
    assert job.label() == f"oracle v{test_variant}"
    returns = {c.variant: float(own_returns(job, c.actor()).mean()) for c in starts}
    result = train_collector(job)
    start = result.stats["start"]
    assert result.stats["oracle_start"] == "best-train"
    assert start["variant"] == best_start(returns)
    assert start["candidates"] == {str(v): r for v, r in returns.items()}
    kept_start = start["return_mean"] > start["fine_tuned_return_mean"]
    assert start["kept"] == ("start" if kept_start else "fine-tuned")
    best = next(c for c in starts if c.variant == start["variant"])
    assert (result.weights == best.weights) == kept_start
    assert result.stats["return_mean"] == max(start["return_mean"], start["fine_tuned_return_mean"])
    kept = actor_from_safetensors(result.weights, result.architecture)
    assert float(own_returns(job, kept).mean()) == result.stats["return_mean"]
    # a stopped run's cache finds the oracle's job again by its candidates' digests
    cache = TrainedCollectors(tmp_path)
    cache.save(job, result)
    assert cache.load(job) is not None
    assert cache.load(dataclasses.replace(job, starts=starts[:1])) is None


def test_bench_oracles_start_from_the_train_collectors() -> None:
    assert get_preset("bench").oracle_start == "best-train"
    assert get_preset("smoke").oracle_start == "scratch"
