"""shared/domains/rules.py's batched spaceship-charge rules are the env's own."""

from __future__ import annotations

import math

import numpy as np
import pytest

from shared.domains.rules import RULES, spaceship_rules
from shared.domains.spaceship import EPISODE_LENGTH, REWARD_DECAY, distance_to_door, end_reason


def test_spaceship_rules_are_the_envs_end_reason_and_final_reward() -> None:
    rng = np.random.default_rng(0)
    states = rng.uniform(-0.5, 5.5, size=(4000, 2))
    states[:50] = rng.uniform(-0.2, 0.2, size=(50, 2))  # near the charge at the origin
    for steps in (1, EPISODE_LENGTH - 1, EPISODE_LENGTH):
        ended, reward = spaceship_rules(states, steps)
        for (x, y), done, paid in zip(states, ended, reward, strict=True):
            reason = end_reason(float(x), float(y), steps)
            assert bool(done) == (reason is not None), (x, y, steps)
            expected = math.exp(-REWARD_DECAY * distance_to_door(float(x), float(y)))
            assert paid == pytest.approx(expected if reason is not None else 0.0, rel=1e-12)
        assert ended.any() and (steps == EPISODE_LENGTH or not ended.all())
    assert RULES["spaceship-charge"] is spaceship_rules
