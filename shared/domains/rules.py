"""When an episode ends and what its steps pay, where a domain states them as functions of
the state alone: what a world model's rollouts may use instead of learning them
(server/learning/world_model.py). Numpy only, no environment.

spaceship-charge's are its env's (shared/domains/spaceship.py: `end_reason` and the final
reward exp(-decay |pos - door|)), batched; tests/shared/domains/test_rules.py holds the two
equal. The MuJoCo domains pay for velocities their observations do not all carry exactly,
so they have none here.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from shared.domains.catalogue import get_domain

_SPACESHIP = get_domain("spaceship-charge")
CHARGE_POSITIONS = ((0.0, 0.0), (0.0, _SPACESHIP.constants["room_size"]))
"""spaceship-charge's two charges (their strengths are the variant's)."""

EpisodeRules = Callable[[np.ndarray, int], tuple[np.ndarray, np.ndarray]]
"""(N, obs) states after step `steps` (1-based), steps -> (ended (N,) bool, reward (N,))."""


def spaceship_ended(positions: np.ndarray, steps: int | np.ndarray) -> np.ndarray:
    """(N,) whether each ship at (N, 2) `positions` after `steps` steps (one count, or one
    per ship) has ended its episode: through the door, into a wall or a charge, or out
    of time."""
    c = _SPACESHIP.constants
    x, y = positions[:, 0], positions[:, 1]
    size = c["room_size"]
    ended = (y > size) | (x < 0.0) | (x > size) | (y < 0.0)
    for cx, cy in CHARGE_POSITIONS:
        ended |= np.hypot(x - cx, y - cy) < c["charge_radius"]
    out_of_time: np.ndarray = ended | (np.asarray(steps) >= _SPACESHIP.episode_length)
    return out_of_time


def spaceship_rules(states: np.ndarray, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Whether each step ended its episode, and its reward: exp(-decay |pos - door|) at
    the end, 0 before."""
    positions = np.asarray(states, dtype=np.float64)
    ended = spaceship_ended(positions, steps)
    c = _SPACESHIP.constants
    distance = np.hypot(positions[:, 0] - c["door_x"], positions[:, 1] - c["door_y"])
    return ended, np.where(ended, np.exp(-c["reward_decay"] * distance), 0.0)


RULES: dict[str, EpisodeRules] = {"spaceship-charge": spaceship_rules}
