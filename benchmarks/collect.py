"""Collector training speed: PPO env steps/s against the raw env step rate, per domain.

For each domain, in the same run: the raw rate of one env from `make_env` under random
actions (sampled beforehand, reset at episode ends), then one collector's training unit
with the domain's PPO settings (client/collect/presets.py), counting env steps over the
time `PPO.learn` takes (gradient updates included), then the raw rate again. The ratio is
training steps/s over the mean of the two raw rates; the target is >= 50%.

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

import numpy as np
import torch

from client.collect.presets import PPO_SETTINGS, PPOSettings
from client.collect.training import build_ppo, make_training_env
from shared.domains import DOMAINS, make_env

RESULTS = Path(__file__).resolve().parent / "results" / "collect.json"
TARGET = 0.5
DEFAULT_STEPS = {"spaceship-charge": 500_000, "swimmer-fluid": 100_000,
                 "halfcheetah-mass": 100_000, "ant-wind": 50_000}


def raw_steps_per_second(domain: str, steps: int, seed: int = 0) -> float:
    env = make_env(domain, 1)
    env.action_space.seed(seed)
    actions = [env.action_space.sample() for _ in range(steps)]
    env.reset(seed=seed)
    start = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    elapsed = time.perf_counter() - start
    env.close()
    return steps / elapsed


def training_steps_per_second(domain: str, settings: PPOSettings, steps: int) -> dict[str, Any]:
    env = make_training_env(domain, 1, settings, seed=0)
    model = build_ppo(env, settings, seed=0)
    start = time.perf_counter()
    model.learn(total_timesteps=steps)
    elapsed = time.perf_counter() - start
    env.close()
    return {"steps": int(model.num_timesteps), "wall_s": elapsed,
            "steps_per_s": model.num_timesteps / elapsed}


def measure(domain: str, steps: int, settings: PPOSettings, raw_steps: int) -> dict[str, Any]:
    raw_before = raw_steps_per_second(domain, raw_steps)
    training = training_steps_per_second(domain, settings, steps)
    raw_after = raw_steps_per_second(domain, raw_steps, seed=1)
    raw = float(np.mean([raw_before, raw_after]))
    return {
        "domain": domain,
        "raw_steps_per_s": raw,
        "raw_steps_per_s_before_after": [raw_before, raw_after],
        "train_steps_per_s": training["steps_per_s"],
        "train_steps": training["steps"],
        "train_wall_s": training["wall_s"],
        "ratio": training["steps_per_s"] / raw,
        "meets_target": training["steps_per_s"] / raw >= TARGET,
        "ppo": settings.to_json(),
    }


def parse_overrides(pairs: list[str]) -> dict[str, Any]:
    overrides: dict[str, Any] = {}
    for pair in pairs:
        key, _, value = pair.partition("=")
        overrides[key] = json.loads(value)
    return overrides


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--domains", default=",".join(DOMAINS))
    parser.add_argument("--steps", type=int, default=None,
                        help="PPO steps per domain (default: a per-domain figure)")
    parser.add_argument("--raw-steps", type=int, default=20_000)
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="KEY=JSON", help="override a PPO setting, e.g. n_envs=64")
    parser.add_argument("--output", type=Path, default=RESULTS)
    args = parser.parse_args()
    torch.set_num_threads(1)
    overrides = parse_overrides(args.overrides)
    rows = []
    for domain in args.domains.split(","):
        settings = dataclasses.replace(PPO_SETTINGS[domain], **overrides)
        steps = args.steps or DEFAULT_STEPS[domain]
        rows.append(measure(domain, steps, settings, args.raw_steps))
        print_row(rows[-1])
    report = {"machine": platform.node(), "python": platform.python_version(),
              "torch_threads": torch.get_num_threads(), "target_ratio": TARGET,
              "measured_at": time.strftime("%Y-%m-%d %H:%M:%S"), "domains": rows}
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {args.output}")


def print_row(row: dict[str, Any]) -> None:
    if not hasattr(print_row, "header"):
        print(f"{'domain':<18} {'raw steps/s':>12} {'train steps/s':>14} {'ratio':>7}  target")
        print_row.header = True  # type: ignore[attr-defined]
    flag = "ok" if row["meets_target"] else "below"
    print(f"{row['domain']:<18} {row['raw_steps_per_s']:>12,.0f} "
          f"{row['train_steps_per_s']:>14,.0f} {row['ratio']:>7.0%}  {flag}", flush=True)


if __name__ == "__main__":
    main()
