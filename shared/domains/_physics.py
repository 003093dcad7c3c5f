"""What the three MuJoCo domains share: a planar flow vector and the variant's params in info."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray


def planar_vector(speed: float, angle_deg: float) -> np.ndarray:
    """(speed cos a, speed sin a, 0): the value of MuJoCo's `opt.wind` for a flow direction."""
    angle = math.radians(angle_deg)
    return np.array([speed * math.cos(angle), speed * math.sin(angle), 0.0])


class ParamsInInfo:
    """Mixin for a Gymnasium MuJoCo env: adds `info["params"]` (a fresh copy) on reset and step.

    The variant's parameters go to info for logging only, never to the observation.
    """

    _params: dict[str, float]

    # MujocoEnv.step's types (its info is dict[str, np.float64]; params make it Any here)
    def step(
        self, action: NDArray[np.float32]
    ) -> tuple[NDArray[np.float64], np.float64, bool, bool, dict[str, Any]]:
        observation, reward, terminated, truncated, info = super().step(action)  # type: ignore[misc]
        info["params"] = dict(self._params)
        return observation, reward, terminated, truncated, info

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        observation, info = super().reset(seed=seed, options=options)  # type: ignore[misc]
        info["params"] = dict(self._params)
        return observation, info
