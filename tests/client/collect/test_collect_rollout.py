"""Pair rollouts: the EPISODE format, and data fixed by the seeds alone."""

from __future__ import annotations

import numpy as np
import pytest

from client.collect.rollout import PairJob, collect_pair, run_episodes
from client.collect.seeds import derive_seed, episode_seed
from shared.policy import Actor, ActorConfig, actor_to_safetensors


def _actor(obs_dim: int, act_dim: int, bound: float, seed: int = 0) -> Actor:
    config = ActorConfig(obs_dim, act_dim, (-bound,) * act_dim, (bound,) * act_dim)
    rng = np.random.default_rng(seed)
    tensors = {
        name: rng.normal(scale=0.8, size=shape).astype(np.float32)
        for name, shape in config.layer_shapes().items()
    }
    tensors["mean.bias"][:] = 0.0
    tensors["mean.bias"][-1] = 2.0  # thrust upwards: spaceship episodes last a while
    return Actor(config, tensors)


@pytest.fixture(scope="module")
def ship_actor() -> Actor:
    return _actor(2, 2, 3.0)


def test_episodes_have_the_stored_format(ship_actor: Actor) -> None:
    episodes = run_episodes("spaceship-charge", 4, ship_actor, [11, 12, 13], policy_id=7)
    assert [e["seed"] for e in episodes] == [11, 12, 13]
    for episode in episodes:
        steps = len(episode["rewards"])
        assert 1 <= steps <= 50
        assert episode["observations"].shape == (steps + 1, 2)
        assert episode["actions"].shape == (steps, 2)
        assert episode["observations"].dtype == np.float64
        assert episode["actions"].dtype == np.float32
        assert episode["terminated"] and not episode["truncated"]
        assert episode["variant"] == 4 and episode["policy"] == 7
        assert episode["params"] == {"charge_angle_low_deg": 72.0, "charge_angle_high_deg": 90.0}
        np.testing.assert_array_equal(episode["observations"][0], [2.5, 0.2])
        assert np.abs(episode["actions"]).max() <= 3.0
        assert (episode["rewards"][:-1] == 0).all() and 0 < episode["rewards"][-1] <= 1


def test_an_episode_does_not_depend_on_its_batch(ship_actor: Actor) -> None:
    seeds = [episode_seed(5, 3, 2, e) for e in range(7)]
    one_by_one = run_episodes("spaceship-charge", 3, ship_actor, seeds, batch=1)
    batched = run_episodes("spaceship-charge", 3, ship_actor, seeds, batch=4)
    alone = run_episodes("spaceship-charge", 3, ship_actor, seeds[5:6])
    for a, b in zip(one_by_one, batched, strict=True):
        for key in ("observations", "actions", "rewards"):
            np.testing.assert_array_equal(a[key], b[key])
    np.testing.assert_array_equal(alone[0]["actions"], batched[5]["actions"])
    # Different seeds draw different charges: the episodes are not all the same.
    assert (
        len({len(e["rewards"]) for e in batched} | {float(e["rewards"][-1]) for e in batched}) > 2
    )


def test_random_policy_is_reproducible_and_mujoco_episodes_are_truncated() -> None:
    first = run_episodes("swimmer-fluid", 2, None, [1, 2], batch=2)
    again = run_episodes("swimmer-fluid", 2, None, [1, 2], batch=1)
    for a, b in zip(first, again, strict=True):
        np.testing.assert_array_equal(a["actions"], b["actions"])
        assert a["actions"].shape == (1000, 2) and a["observations"].shape == (1001, 8)
        assert a["truncated"] and not a["terminated"]
    assert not np.array_equal(first[0]["actions"], first[1]["actions"])


def test_collect_pair_rebuilds_the_actor_from_safetensors(ship_actor: Actor) -> None:
    weights, config = actor_to_safetensors(ship_actor)
    job = PairJob(
        "spaceship-charge",
        6,
        2,
        policy_id=42,
        weights=weights,
        architecture=config.to_json(),
        seed=9,
        episodes=3,
    )
    result = collect_pair(job)
    expected = run_episodes(
        "spaceship-charge", 6, ship_actor, [episode_seed(9, 6, 2, e) for e in range(3)]
    )
    assert (result.variant, result.policy_index, result.policy_id) == (6, 2, 42)
    assert result.steps == sum(len(e["rewards"]) for e in expected)
    assert result.returns == pytest.approx([float(e["rewards"].sum()) for e in expected])


def test_seeds_differ_by_every_coordinate() -> None:
    seeds = {
        episode_seed(0, v, p, e, k)
        for v in range(4)
        for p in range(4)
        for e in range(4)
        for k in range(3)
    }
    assert len(seeds) == 192  # snapshots (k > 0) draw their own
    # A collector's episodes keep the seeds they had before snapshots existed.
    assert episode_seed(0, 1, 2, 3) == episode_seed(0, 1, 2, 3, 0) == derive_seed(0, 2, 1, 2, 3)
    assert episode_seed(1, 0, 0, 0) != episode_seed(0, 0, 0, 0)
    assert derive_seed(3, 1, 2) == derive_seed(3, 1, 2) < 2**31
    with pytest.raises(ValueError, match="seed"):
        derive_seed(-1, 1)
