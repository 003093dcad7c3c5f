"""A random policy in each domain: episode lengths and the range of returns."""

from __future__ import annotations

import numpy as np
import pytest
from domain_helpers import rollout

from shared.domains import get_domain, make_env


def test_spaceship_random_episodes_end_within_fifty_steps_with_returns_in_unit_range() -> None:
    env = make_env("spaceship-charge", 3)
    for seed in range(100):
        _, rewards, terminated, truncated = rollout(env, seed)
        assert 1 <= len(rewards) <= 50
        assert terminated and not truncated
        assert 0.0 <= rewards.sum() <= 1.0
        assert np.all(rewards[:-1] == 0.0) and rewards[-1] > 0.0


def test_ant_random_episode_is_at_most_256_steps() -> None:
    for seed in range(2):
        observations, rewards, terminated, truncated = rollout(make_env("ant-wind", 7), seed)
        assert len(rewards) <= 256
        assert terminated or (truncated and len(rewards) == 256)
        assert observations.shape[1] == 27
        # Per step: |forward velocity| is a few m/s, healthy 1, control cost at most 4.
        assert -10.0 * len(rewards) < rewards.sum() < 10.0 * len(rewards)


@pytest.mark.parametrize(
    ("domain_name", "low", "high"),
    # Swimmer: drift with a 0.1 current is worth about +-94 over an episode.
    # HalfCheetah: the control cost alone is about -0.2 per step (-200 per episode).
    [("swimmer-fluid", -300.0, 300.0), ("halfcheetah-mass", -1000.0, 300.0)],
)
def test_random_episode_is_truncated_at_exactly_1000_steps(
    domain_name: str, low: float, high: float
) -> None:
    observations, rewards, terminated, truncated = rollout(make_env(domain_name, 4), seed=0)
    assert len(rewards) == 1000 == get_domain(domain_name).episode_length
    assert truncated and not terminated
    assert np.isfinite(observations).all()
    assert low < rewards.sum() < high


def test_swimmer_drift_follows_the_current() -> None:
    # Reward counts forward x-velocity, so a random swimmer gains with the current along +x
    # (variant 0) and loses against it (variant 10, 180 degrees).
    with_current = rollout(make_env("swimmer-fluid", 0), seed=1)[1].sum()
    against_current = rollout(make_env("swimmer-fluid", 10), seed=1)[1].sum()
    assert with_current > 30.0 > -30.0 > against_current
