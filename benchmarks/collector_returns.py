"""Markdown tables of every collector's return on its own variant against a random policy's,
read from the collectors' stats on a server (what `client collect` measured and uploaded):
the quality gate's retrainings, and the PPO snapshots (role "snapshot") apart.

    python benchmarks/collector_returns.py --server URL --dataset spaceship-charge-bench
"""

from __future__ import annotations

import argparse
import statistics
from typing import Any

from client.api import PandrClient
from client.collect.oracle import describe_start
from shared.domains import get_domain


def dataset_policies(api: PandrClient, dataset: str, domain: str) -> dict[str, list[dict]]:
    """The dataset's policies by role: "collector" (`<dataset>/collector-v<variant>`) and
    "snapshot" (`<dataset>/collector-v<variant>-s<k>`), by variant then snapshot."""
    prefix = f"{dataset}/collector-v"
    found: dict[str, list[dict]] = {"collector": [], "snapshot": []}
    for policy in api.list_policies(domain):
        rest = (policy.get("name") or "").removeprefix(prefix)
        if rest == policy.get("name"):
            continue
        role = "collector" if rest.isdigit() else (policy.get("stats") or {}).get("role")
        if role in found:
            found[role].append(policy)
    for rows in found.values():
        rows.sort(key=lambda p: (p["variant"], p["stats"].get("snapshot", 0)))
    return found


def _start(stats: dict[str, Any]) -> str:
    """An oracle's start (client/collect/oracle.py), where it had one."""
    return describe_start(stats["start"]) if stats.get("start") else ""


def _gate(stats: dict[str, Any]) -> str:
    gate = stats.get("gate")
    if not gate:
        return ""
    second = gate["retrain_return"]
    return (
        f"retrained (first {gate['first_return']:.4g}, retrain "
        f"{'failed' if second is None else f'{second:.4g}'}; kept {gate['kept_attempt']})"
    )


def table(api: PandrClient, dataset: str) -> str:
    info = api.get_dataset(dataset)
    spec = get_domain(info["domain"])
    policies = dataset_policies(api, dataset, info["domain"])
    rows = policies["collector"]
    first = rows[0]["stats"] if rows else {}
    lines = [
        f"**{spec.name}** (`{dataset}`: {info['episodes']:,} episodes, "
        f"{info['transitions']:,} transitions; {first.get('training_steps', 0):,} PPO steps "
        "per collector)",
        "",
        "| variant | split | params | collector return | random return | train wall s "
        "| gate / oracle start |",
        "|---|---|---|---|---|---|---|",
    ]
    for policy in rows:
        stats, variant = policy["stats"], spec.variant(policy["variant"])
        params = ", ".join(f"{k}={v:g}" for k, v in variant.params.items())
        lines.append(
            f"| {variant.id} | {variant.split} | {params} | "
            f"{stats['return_mean']:.4g} +- {stats['return_std']:.3g} | "
            f"{stats['random_return_mean']:.3g} +- {stats['random_return_std']:.3g} | "
            f"{stats['train_wall_s']:.0f} | {_gate(stats) or _start(stats)} |"
        )
    lines += ["", *_summary(spec, rows), ""]
    if policies["snapshot"]:
        lines += _snapshot_lines(policies["snapshot"])
    return "\n".join(lines)


def _summary(spec: Any, rows: list[dict]) -> list[str]:
    lines = []
    for split in ("train", "test"):
        own = [p["stats"]["return_mean"] for p in rows if spec.variant(p["variant"]).split == split]
        rand = [
            p["stats"]["random_return_mean"]
            for p in rows
            if spec.variant(p["variant"]).split == split
        ]
        if own:
            lines.append(
                f"{split} collectors: mean {statistics.fmean(own):.4g}, min "
                f"{min(own):.4g} against random {statistics.fmean(rand):.3g}."
            )
    return lines


def _snapshot_lines(snapshots: list[dict]) -> list[str]:
    by_index: dict[int, list[float]] = {}
    for policy in snapshots:
        by_index.setdefault(policy["stats"]["snapshot"], []).append(policy["stats"]["return_mean"])
    lines = [
        "| snapshot | PPO steps (first collector) | mean return on own variant | min |",
        "|---|---|---|---|",
    ]
    for index, returns in sorted(by_index.items()):
        steps = next(
            p["stats"]["training_steps"] for p in snapshots if p["stats"]["snapshot"] == index
        )
        lines.append(
            f"| s{index} | {steps:,} | {statistics.fmean(returns):.4g} | {min(returns):.4g} |"
        )
    return [*lines, ""]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--server", required=True)
    parser.add_argument("--dataset", action="append", required=True)
    args = parser.parse_args()
    with PandrClient(args.server) as api:
        print("\n".join(table(api, name) for name in args.dataset))


if __name__ == "__main__":
    main()
