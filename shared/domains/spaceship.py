"""spaceship-charge: fly out of a 5x5 room through its top wall past two charges.

Pure Python arithmetic on two floats per step: the env is tiny, so per-step numpy
calls would cost more than the physics.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from shared.domains.catalogue import get_domain
from shared.domains.rules import CHARGE_POSITIONS

_SPEC = get_domain("spaceship-charge")
_C = _SPEC.constants

ROOM_SIZE = _C["room_size"]
START = (_C["start_x"], _C["start_y"])
DOOR = (_C["door_x"], _C["door_y"])
MAX_THRUST = _C["max_thrust"]
CHARGE_STRENGTH = _C["charge_strength"]
FIELD_SOFTENING = _C["field_softening"]
FIELD_GAIN = _C["field_gain"]
STEP_SCALE = _C["step_scale"]
CHARGE_RADIUS = _C["charge_radius"]
REWARD_DECAY = _C["reward_decay"]
EPISODE_LENGTH = _SPEC.episode_length

# The last step starts inside the room, at least CHARGE_RADIUS from both charges.
# |q1| + |q2| <= 1.5 sqrt(2) and d / (d^3 + 0.1) <= 2.46, so |F| <= 5.22 and one step
# moves at most (3 sqrt(2) + 5 * 5.22) * 0.045 < 1.37: every observation lies in
# [-1.37, 6.37]^2. The box below is that bound, rounded out.
OBSERVATION_LOW = -1.5
OBSERVATION_HIGH = ROOM_SIZE + 1.5


def charge_field(x: float, y: float, theta: float) -> tuple[float, float]:
    """The field of both charges at (x, y): sum of q (r - r_q) / (|r - r_q|^3 + 0.1)."""
    fx = fy = 0.0
    strengths = (CHARGE_STRENGTH * math.cos(theta), CHARGE_STRENGTH * math.sin(theta))
    for q, (cx, cy) in zip(strengths, CHARGE_POSITIONS, strict=True):
        dx, dy = x - cx, y - cy
        scale = q / (math.hypot(dx, dy) ** 3 + FIELD_SOFTENING)
        fx += scale * dx
        fy += scale * dy
    return fx, fy


def end_reason(x: float, y: float, steps: int) -> str | None:
    """Why the episode ends at (x, y) after `steps` steps, or None while it goes on."""
    if y > ROOM_SIZE:
        return "door"
    if x < 0.0 or x > ROOM_SIZE or y < 0.0:
        return "wall"
    for cx, cy in CHARGE_POSITIONS:
        if math.hypot(x - cx, y - cy) < CHARGE_RADIUS:
            return "charge"
    if steps >= EPISODE_LENGTH:
        return "time"
    return None


def distance_to_door(x: float, y: float) -> float:
    return math.hypot(x - DOOR[0], y - DOOR[1])


class SpaceshipChargeEnv(gym.Env[np.ndarray, np.ndarray]):
    """Observation: the ship's (x, y). Action: a thrust in [-3, 3]^2 (clipped).

    At every reset theta ~ U[charge_angle_low_deg, charge_angle_high_deg) (degrees),
    drawn from the env's np_random; the charges are 1.5 cos(theta) and 1.5 sin(theta).
    Reward 0 until the last step, then exp(-3 |pos - door|). The 50-step limit ends the
    episode as `terminated` (it pays the final reward), so `truncated` is always False.
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(
        self,
        charge_angle_low_deg: float = _SPEC.param_defaults["charge_angle_low_deg"],
        charge_angle_high_deg: float = _SPEC.param_defaults["charge_angle_high_deg"],
    ) -> None:
        if not charge_angle_low_deg <= charge_angle_high_deg:
            raise ValueError(
                f"charge_angle_high_deg: must be >= charge_angle_low_deg "
                f"({charge_angle_high_deg!r} < {charge_angle_low_deg!r})"
            )
        self._params = {
            "charge_angle_low_deg": float(charge_angle_low_deg),
            "charge_angle_high_deg": float(charge_angle_high_deg),
        }
        self._theta_low = math.radians(charge_angle_low_deg)
        self._theta_high = math.radians(charge_angle_high_deg)
        self.action_space = spaces.Box(-MAX_THRUST, MAX_THRUST, shape=(2,), dtype=np.float32)
        self.observation_space = spaces.Box(
            OBSERVATION_LOW, OBSERVATION_HIGH, shape=(2,), dtype=np.float64
        )
        self._x, self._y = START
        self._theta = self._theta_low
        self._steps = 0

    @property
    def theta(self) -> float:
        """This episode's charge angle, in radians."""
        return self._theta

    def set_position(self, x: float, y: float) -> None:
        """Move the ship (for tests and probes); the episode's step count is kept."""
        self._x, self._y = float(x), float(y)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self._theta = float(self.np_random.uniform(self._theta_low, self._theta_high))
        self._x, self._y = START
        self._steps = 0
        return np.array(START), self._info()

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        ax = min(max(float(action[0]), -MAX_THRUST), MAX_THRUST)
        ay = min(max(float(action[1]), -MAX_THRUST), MAX_THRUST)
        fx, fy = charge_field(self._x, self._y, self._theta)
        self._x += (ax + FIELD_GAIN * fx) * STEP_SCALE
        self._y += (ay + FIELD_GAIN * fy) * STEP_SCALE
        self._steps += 1
        reason = end_reason(self._x, self._y, self._steps)
        info = self._info()
        reward = 0.0
        if reason is not None:
            reward = math.exp(-REWARD_DECAY * info["distance_to_door"])
            info["end_reason"] = reason
        return np.array((self._x, self._y)), reward, reason is not None, False, info

    def _info(self) -> dict[str, Any]:
        return {
            "params": dict(self._params),
            "charge_angle_deg": math.degrees(self._theta),
            "distance_to_door": distance_to_door(self._x, self._y),
        }
