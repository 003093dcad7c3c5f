"""spaceship-charge as a natively batched stable-baselines3 VecEnv, for collector training.

The gymnasium env steps one ship with Python floats; training wants hundreds of ships
per process, so this steps them all at once in numpy with the same constants and the
same order of checks (door, wall, charge, time) as shared/domains/spaceship.py.
Only collector training uses it; stored episodes come from the gymnasium env.

With `shaped=True` the end reward is -3 * distance to the door instead of the paper's
exp(-3 * distance): the paper's reward is about 1e-6 under random actions, and PPO on it
learned nothing here (../shared/reference/domains.md).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices

from shared.domains import spaceship as ship
from shared.domains import variant_params
from shared.domains.rules import CHARGE_POSITIONS, spaceship_ended


class SpaceshipVecEnv(VecEnv):
    """`num_envs` ships of one parameter setting, reset automatically when they end."""

    def __init__(
        self,
        num_envs: int,
        variant: int | None = None,
        *,
        shaped: bool = False,
        seed: int | None = None,
        **params: float,
    ) -> None:
        resolved = variant_params("spaceship-charge", variant, **params)
        self.params = resolved
        self._theta_low = math.radians(resolved["charge_angle_low_deg"])
        self._theta_high = math.radians(resolved["charge_angle_high_deg"])
        self.shaped = shaped
        observation_space = spaces.Box(
            ship.OBSERVATION_LOW, ship.OBSERVATION_HIGH, shape=(2,), dtype=np.float64
        )
        action_space = spaces.Box(-ship.MAX_THRUST, ship.MAX_THRUST, shape=(2,), dtype=np.float32)
        self.render_mode = None
        super().__init__(num_envs, observation_space, action_space)
        self._rng = np.random.default_rng(seed)
        self.positions = np.empty((num_envs, 2))
        self.thetas = np.empty(num_envs)
        self.steps = np.zeros(num_envs, dtype=np.int64)
        self._actions = np.zeros((num_envs, 2))

    # --- VecEnv API -------------------------------------------------------------------
    def seed(self, seed: int | None = None) -> list[int | None]:
        self._rng = np.random.default_rng(seed)
        return [seed] * self.num_envs

    def reset(self) -> np.ndarray:
        self._reset_ships(np.ones(self.num_envs, dtype=bool))
        return self.positions.copy()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=np.float64)

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        ended, distance = self._advance(self._actions)
        rewards = np.zeros(self.num_envs, dtype=np.float32)
        if self.shaped:
            rewards[ended] = -ship.REWARD_DECAY * distance[ended]
        else:
            rewards[ended] = np.exp(-ship.REWARD_DECAY * distance[ended])
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if ended.any():
            for index in np.flatnonzero(ended):
                infos[index]["terminal_observation"] = self.positions[index].copy()
            self._reset_ships(ended)
        return self.positions.copy(), rewards, ended, infos

    def close(self) -> None:
        pass

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [getattr(self, attr_name)] * len(list(self._get_indices(indices)))

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        setattr(self, attr_name, value)

    def env_method(
        self, method_name: str, *args: Any, indices: VecEnvIndices = None, **kwargs: Any
    ) -> list[Any]:
        raise AttributeError(f"{method_name}: SpaceshipVecEnv has no per-env methods")

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [False] * len(list(self._get_indices(indices)))

    # --- physics ----------------------------------------------------------------------
    def _reset_ships(self, mask: np.ndarray) -> None:
        count = int(mask.sum())
        self.thetas[mask] = self._rng.uniform(self._theta_low, self._theta_high, size=count)
        self.positions[mask] = ship.START
        self.steps[mask] = 0

    def _advance(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One step of every ship; returns (ended, distance to the door)."""
        thrust = np.clip(actions, -ship.MAX_THRUST, ship.MAX_THRUST)
        field = charge_field(self.positions, self.thetas)
        self.positions += (thrust + ship.FIELD_GAIN * field) * ship.STEP_SCALE
        self.steps += 1
        ended = self._ended()
        x, y = self.positions[:, 0], self.positions[:, 1]
        distance = np.hypot(x - ship.DOOR[0], y - ship.DOOR[1])
        return ended, distance

    def _ended(self) -> np.ndarray:
        return spaceship_ended(self.positions, self.steps)


def charge_field(positions: np.ndarray, thetas: np.ndarray) -> np.ndarray:
    """`shared.domains.spaceship.charge_field` for a batch: positions (N, 2), thetas (N,)."""
    strengths = (ship.CHARGE_STRENGTH * np.cos(thetas), ship.CHARGE_STRENGTH * np.sin(thetas))
    field = np.zeros_like(positions)
    for q, (cx, cy) in zip(strengths, CHARGE_POSITIONS, strict=True):
        dx, dy = positions[:, 0] - cx, positions[:, 1] - cy
        scale = q / (np.hypot(dx, dy) ** 3 + ship.FIELD_SOFTENING)
        field[:, 0] += scale * dx
        field[:, 1] += scale * dy
    return field
