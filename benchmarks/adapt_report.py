"""What `client run --baselines` gives on a domain's test variants, for some models: the
adapted return (at the model's own GA steps and at 0 steps) beside the probe collector,
the V-ranked collector's own policy, the blind and the perfect pick among the training
collectors. Reporting only: nothing here chooses anything.

    .venv/bin/python benchmarks/adapt_report.py --server URL --domain spaceship-charge \\
        --models 2,3 --probes 2 --out benchmarks/results/adapt-report-spaceship-charge.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from client.adaptation import RunOptions, run
from client.api import PandrClient
from shared.domains import get_domain

COLUMNS = ("adapted", "probe", "ranked", "blind", "perfect")


def rows_for(api: PandrClient, domain: str, model: int, probes: int, episodes: int) -> list[dict]:
    rows = []
    for variant in get_domain(domain).test_variants:
        for seed in range(probes):
            for steps in (0, None):
                report = run(
                    api,
                    domain,
                    variant,
                    {},
                    model,
                    # the model's pick against the fallback, so not the incumbent rule
                    RunOptions(
                        episodes=episodes,
                        seed=seed,
                        baselines=True,
                        ga_steps=steps,
                        keep_incumbent=False,
                    ),
                )
                baselines = report.baselines or {}
                rows.append(
                    {
                        "model": model,
                        "variant": variant,
                        "probe_seed": seed,
                        "ga_steps": "model's" if steps is None else steps,
                        "adapted": report.adapted_return,
                        "probe": report.probe_return,
                        "ranked": baselines["collectors"].get(str(report.ranked_policy)),
                        "blind": baselines["blind_mean"],
                        "perfect": baselines["perfect_pick"],
                        "acted_with": report.acted_with,
                        "chosen_step": report.chosen_step,
                        "gain_confident": report.gain_confident,
                    }
                )
    return rows


def summary(rows: list[dict]) -> list[dict]:
    out = []
    for model in sorted({r["model"] for r in rows}):
        for steps in (0, "model's"):
            chosen = [r for r in rows if r["model"] == model and r["ga_steps"] == steps]
            out.append(
                {
                    "model": model,
                    "ga_steps": steps,
                    **{k: float(np.mean([r[k] for r in chosen])) for k in COLUMNS},
                    "collector_share": float(
                        np.mean([r["acted_with"] == "collector" for r in chosen])
                    ),
                }
            )
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--server", required=True)
    parser.add_argument("--domain", required=True)
    parser.add_argument("--models", required=True, help="comma list of model ids")
    parser.add_argument("--probes", type=int, default=2)
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    with PandrClient(args.server) as api:
        rows = [
            row
            for model in args.models.split(",")
            for row in rows_for(api, args.domain, int(model), args.probes, args.episodes)
        ]
    table = summary(rows)
    print("| model | GA steps | " + " | ".join(COLUMNS) + " | collector acted |")
    print("|---" * (len(COLUMNS) + 3) + "|")
    for row in table:
        print(
            f"| {row['model']} | {row['ga_steps']} | "
            + " | ".join(f"{row[k]:.3f}" for k in COLUMNS)
            + f" | {row['collector_share']:.2f} |"
        )
    if args.out:
        args.out.write_text(
            json.dumps({"domain": args.domain, "summary": table, "rows": rows}, indent=1) + "\n"
        )


if __name__ == "__main__":
    main()
