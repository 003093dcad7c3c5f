"""Collector training speed: PPO env steps/s against the raw env step rate, per domain.

For each domain, in the same run: one collector's training with the domain's PPO settings
(client/collect/presets.py), counting env steps over the time `PPO.learn` takes (gradient
updates included), against the raw rate of one env from `make_env` under random actions
(sampled beforehand, reset at episode ends). This machine is shared and its load swings
within seconds, so the two are interleaved: one PPO update's rollout and training, then a
slice of raw steps, and so on; each rate is total steps over total time of its slices. The
target is training >= 50% of raw.

Run: `python benchmarks/collect.py [--domains a,b] [--steps N] [--set key=value ...]`.
Prints a table and writes benchmarks/results/collect.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import time
from pathlib import Path
from typing import Any

import torch

from client.collect.presets import PPO_SETTINGS, PPOSettings
from client.collect.training import build_ppo, learn, make_training_env
from shared.domains import DOMAINS, make_env

RESULTS = Path(__file__).resolve().parent / "results" / "collect.json"
TARGET = 0.5
DEFAULT_STEPS = {
    "spaceship-charge": 500_000,
    "swimmer-fluid": 100_000,
    "halfcheetah-mass": 100_000,
    "ant-wind": 50_000,
}


class RawStepper:
    """One env stepped with pre-sampled random actions, timed slice by slice."""

    def __init__(self, domain: str, seed: int = 0) -> None:
        self.env = make_env(domain, 1)
        self.env.action_space.seed(seed)
        self.actions = [self.env.action_space.sample() for _ in range(10_000)]
        self.env.reset(seed=seed)
        self.steps = 0
        self.seconds = 0.0

    def run(self, steps: int) -> None:
        env, actions = self.env, self.actions
        start = time.perf_counter()
        for i in range(steps):
            _, _, terminated, truncated, _ = env.step(actions[(self.steps + i) % len(actions)])
            if terminated or truncated:
                env.reset()
        self.seconds += time.perf_counter() - start
        self.steps += steps

    @property
    def rate(self) -> float:
        return self.steps / self.seconds


def measure(domain: str, steps: int, settings: PPOSettings, raw_fraction: float) -> dict[str, Any]:
    """Interleave PPO updates and raw slices of `raw_fraction` of an update's env steps."""
    raw = RawStepper(domain)
    env = make_training_env(domain, 1, settings, seed=0)
    model = build_ppo(env, settings, seed=0)
    per_update = settings.n_envs * settings.n_steps
    raw_slice = max(1, int(per_update * raw_fraction))
    train_seconds = 0.0
    updates = 0
    while model.num_timesteps < steps:
        start = time.perf_counter()
        learn(model, settings, per_update, first=updates == 0)
        train_seconds += time.perf_counter() - start
        updates += 1
        raw.run(raw_slice)
    env.close()
    train_rate = model.num_timesteps / train_seconds
    return {
        "domain": domain,
        "raw_steps_per_s": raw.rate,
        "raw_steps": raw.steps,
        "train_steps_per_s": train_rate,
        "train_steps": int(model.num_timesteps),
        "train_wall_s": train_seconds,
        "updates": updates,
        "ratio": train_rate / raw.rate,
        "meets_target": train_rate / raw.rate >= TARGET,
        "ppo": settings.to_json(),
    }


def parse_overrides(pairs: list[str]) -> dict[str, Any]:
    overrides: dict[str, Any] = {}
    for pair in pairs:
        key, _, value = pair.partition("=")
        overrides[key] = json.loads(value)
    return overrides


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--domains", default=",".join(DOMAINS))
    parser.add_argument(
        "--steps",
        type=int,
        default=None,
        help="PPO steps per domain (default: a per-domain figure)",
    )
    parser.add_argument(
        "--raw-fraction",
        type=float,
        default=0.25,
        help="raw env steps per slice, as a fraction of one update's",
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=JSON",
        help="override a PPO setting, e.g. n_envs=64",
    )
    parser.add_argument("--output", type=Path, default=RESULTS)
    args = parser.parse_args()
    torch.set_num_threads(1)
    overrides = parse_overrides(args.overrides)
    rows = []
    for domain in args.domains.split(","):
        settings = dataclasses.replace(PPO_SETTINGS[domain], **overrides)
        steps = args.steps or DEFAULT_STEPS[domain]
        rows.append(measure(domain, steps, settings, args.raw_fraction))
        print_row(rows[-1])
    report = {
        "machine": platform.node(),
        "python": platform.python_version(),
        "torch_threads": torch.get_num_threads(),
        "target_ratio": TARGET,
        "measured_at": time.strftime("%Y-%m-%d %H:%M:%S"),
        "domains": rows,
    }
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {args.output}")


def print_row(row: dict[str, Any]) -> None:
    if not hasattr(print_row, "header"):
        print(f"{'domain':<18} {'raw steps/s':>12} {'train steps/s':>14} {'ratio':>7}  target")
        print_row.header = True  # type: ignore[attr-defined]
    flag = "ok" if row["meets_target"] else "below"
    print(
        f"{row['domain']:<18} {row['raw_steps_per_s']:>12,.0f} "
        f"{row['train_steps_per_s']:>14,.0f} {row['ratio']:>7.0%}  {flag}",
        flush=True,
    )


if __name__ == "__main__":
    main()
