"""Constants and helpers shared by the domain tests."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

MUJOCO_DOMAINS = ("ant-wind", "swimmer-fluid", "halfcheetah-mass")

# The stock Gymnasium env each MuJoCo domain is built on, as the domain uses it.
STOCK_ENVS: dict[str, tuple[str, dict[str, object]]] = {
    "ant-wind": ("Ant-v5", {"include_cfrc_ext_in_observation": False}),
    "swimmer-fluid": ("Swimmer-v5", {}),
    "halfcheetah-mass": ("HalfCheetah-v5", {}),
}

# One off-grid parameter set per domain.
OFF_GRID: dict[str, dict[str, float]] = {
    "spaceship-charge": {"charge_angle_low_deg": 33.0, "charge_angle_high_deg": 47.5},
    "ant-wind": {"wind_angle_deg": 33.0},
    "swimmer-fluid": {"fluid_angle_deg": 33.0},
    "halfcheetah-mass": {"damping_scale": 0.6, "mass_scale": 1.3},
}


def rollout(
    env: gym.Env, seed: int, max_steps: int | None = None
) -> tuple[np.ndarray, np.ndarray, bool, bool]:
    """One seeded random-action episode: (observations, rewards, terminated, truncated)."""
    env.action_space.seed(seed)
    observation, _ = env.reset(seed=seed)
    observations, rewards = [observation], []
    terminated = truncated = False
    while not (terminated or truncated) and (max_steps is None or len(rewards) < max_steps):
        observation, reward, terminated, truncated, _ = env.step(env.action_space.sample())
        observations.append(observation)
        rewards.append(float(reward))
    return np.array(observations), np.array(rewards), terminated, truncated
