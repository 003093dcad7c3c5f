"""One collector's learning curve: SB3 PPO on `LeanDummyVecEnv` + `VecNormalize` for one
variant, its deterministic actor evaluated on the raw env every `--every` steps.

The actor is evaluated as the stored one acts: VecNormalize's normalisation of the raw
observation with the training's running statistics, then the policy's mean clipped to the
box. Settings are given on the command line (defaults: halfcheetah's in
client/collect/presets.py). Prints one JSON line per evaluation.

    nice -n 10 python benchmarks/collector_curve.py halfcheetah-mass 4 --steps 1000000
    nice -n 10 python benchmarks/collector_curve.py ant-wind 9 --n-steps 64 --batch 256 \\
        --epochs 10 --log-std -1
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecNormalize

from client.collect.presets import PPOSettings
from client.collect.training import LeanDummyVecEnv, build_ppo
from shared.domains import make_env


def parse() -> argparse.Namespace:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("domain")
    p.add_argument("variant", type=int)
    p.add_argument("--steps", type=int, default=1_000_000)
    p.add_argument("--n-envs", type=int, default=32)
    p.add_argument("--n-steps", type=int, default=128)
    p.add_argument("--batch", type=int, default=1024)
    p.add_argument("--epochs", type=int, default=4)
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--gamma", type=float, default=0.99)
    p.add_argument("--gae", type=float, default=0.95)
    p.add_argument("--log-std", type=float, default=0.0)
    p.add_argument("--every", type=int, default=250_000)
    p.add_argument("--eval-eps", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    return p.parse_args()


def evaluate(args: argparse.Namespace, model: PPO, venv: VecNormalize) -> dict[str, float]:
    returns, lengths = [], []
    for episode in range(args.eval_eps):
        env = make_env(args.domain, args.variant)
        obs, _ = env.reset(seed=10_000 + episode)
        total, steps, done = 0.0, 0, False
        while not done:
            action, _ = model.predict(venv.normalize_obs(obs), deterministic=True)
            obs, reward, terminated, truncated, _ = env.step(action)
            total, steps, done = total + float(reward), steps + 1, terminated or truncated
        returns.append(total)
        lengths.append(steps)
    return {
        "ret": round(float(np.mean(returns)), 1),
        "min": round(float(np.min(returns)), 1),
        "len": float(np.mean(lengths)),
    }


class Curve(BaseCallback):
    def __init__(self, args: argparse.Namespace, venv: VecNormalize, start: float) -> None:
        super().__init__()
        self.args, self.venv, self.start, self.next = args, venv, start, args.every

    def _on_step(self) -> bool:
        if self.num_timesteps >= self.next:
            self.next += self.args.every
            row: dict[str, Any] = {
                "steps": self.num_timesteps,
                **evaluate(self.args, self.model, self.venv),
                "wall": round(time.perf_counter() - self.start, 1),
            }
            print(json.dumps(row), flush=True)
        return True


def main() -> None:
    args = parse()
    torch.set_num_threads(1)
    env = LeanDummyVecEnv([lambda: make_env(args.domain, args.variant) for _ in range(args.n_envs)])
    env.seed(args.seed)
    venv = VecNormalize(env, gamma=args.gamma, clip_obs=10.0, clip_reward=10.0)
    settings = PPOSettings(
        n_envs=args.n_envs,
        n_steps=args.n_steps,
        batch_size=args.batch,
        n_epochs=args.epochs,
        learning_rate=args.lr,
        gamma=args.gamma,
        gae_lambda=args.gae,
        log_std_init=args.log_std,
        normalize=True,
    )
    model = build_ppo(venv, settings, args.seed)
    start = time.perf_counter()
    model.learn(args.steps, callback=Curve(args, venv, start))
    print(
        json.dumps(
            {"done": True, "wall": round(time.perf_counter() - start, 1), "args": vars(args)}
        ),
        flush=True,
    )


if __name__ == "__main__":
    main()
