"""Steps per second of each domain under random actions, next to the stock Gymnasium env.

Run: `python -m shared.domains.bench [--steps N] [--repeats R]`. Not a test: figures are
noisy on a shared machine, so each figure is the best of R timed runs.
"""

from __future__ import annotations

import argparse
import contextlib
import tempfile
import time
from typing import Any

import gymnasium as gym

from shared.domains import DOMAINS, make_env

STOCK_ENVS: dict[str, tuple[str, dict[str, Any]]] = {
    "ant-wind": ("Ant-v5", {"include_cfrc_ext_in_observation": False}),
    "swimmer-fluid": ("Swimmer-v5", {}),
    "halfcheetah-mass": ("HalfCheetah-v5", {}),
}


def stock_env(env_id: str, kwargs: dict[str, Any]) -> gym.Env:
    # Stock HalfCheetah-v5 makes MuJoCo write MUJOCO_LOG.TXT into the working directory.
    with tempfile.TemporaryDirectory() as scratch, contextlib.chdir(scratch):
        return gym.make(env_id, **kwargs)


def steps_per_second(env: gym.Env, steps: int, seed: int = 0) -> float:
    """Random actions (sampled beforehand), resetting at every episode end."""
    env.action_space.seed(seed)
    actions = [env.action_space.sample() for _ in range(steps)]
    env.reset(seed=seed)
    start = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    return steps / (time.perf_counter() - start)


def best_of(env: gym.Env, steps: int, repeats: int) -> float:
    return max(steps_per_second(env, steps, seed) for seed in range(repeats))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    print(f"{'env':<36} {'steps/s':>10}")
    for name in DOMAINS:
        rows = [(f"{name} (make_env)", make_env(name, 1))]
        rows.append((f"{name} (unwrapped)", make_env(name, 1).unwrapped))
        if name in STOCK_ENVS:
            stock_id, kwargs = STOCK_ENVS[name]
            rows.append((f"{stock_id} (gym.make)", stock_env(stock_id, kwargs)))
        for label, env in rows:
            rate = best_of(env, args.steps, args.repeats)
            print(f"{label:<36} {rate:>10.0f}")
            env.close()


if __name__ == "__main__":
    main()
