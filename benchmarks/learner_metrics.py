"""Held-out metrics of every trained model of a dataset, per algorithm (mean +- std over seeds).

    python benchmarks/learner_metrics.py --server URL --dataset spaceship-charge-bench

Prints a markdown table (pasted into docs/learner.md as is) and writes
benchmarks/results/learner-<dataset>.json.
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

from client.api import PandrClient
from shared.choices import ALGORITHMS

METRICS = ("env_id_accuracy", "policy_id_accuracy", "club_mi", "value_r2")
ORDER = ALGORITHMS  # the paper's eight, then ours


def summarise(models: list[dict]) -> dict[str, dict]:
    by_algorithm: dict[str, list[dict]] = {}
    for model in models:
        by_algorithm.setdefault(model["algorithm"], []).append(model)
    summary = {}
    for algorithm in sorted(by_algorithm, key=lambda a: ORDER.index(a) if a in ORDER else 99):
        rows = by_algorithm[algorithm]
        entry: dict = {"seeds": sorted(m["seed"] for m in rows), "models": [m["id"] for m in rows]}
        for metric in METRICS:
            values = [m["metrics"][metric] for m in rows if m["metrics"].get(metric) is not None]
            entry[metric] = {
                "mean": statistics.fmean(values),
                "std": statistics.pstdev(values) if len(values) > 1 else 0.0,
            }
        summary[algorithm] = entry
    return summary


def markdown(summary: dict[str, dict]) -> str:
    lines = [
        "| algorithm | seeds | " + " | ".join(METRICS) + " |",
        "|---" * (len(METRICS) + 2) + "|",
    ]
    for algorithm, entry in summary.items():
        cells = [f"{entry[m]['mean']:.3f} +- {entry[m]['std']:.3f}" for m in METRICS]
        lines.append(f"| {algorithm} | {len(entry['seeds'])} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--server", required=True)
    parser.add_argument("--dataset", required=True)
    parser.add_argument("--out-dir", default="benchmarks/results")
    args = parser.parse_args()
    with PandrClient(args.server) as api:
        models = api.list_models(dataset=args.dataset)
    summary = summarise(models)
    out = Path(args.out_dir) / f"learner-{args.dataset}.json"
    out.write_text(json.dumps({"dataset": args.dataset, "algorithms": summary}, indent=2))
    print(markdown(summary))


if __name__ == "__main__":
    main()
