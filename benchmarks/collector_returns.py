"""Markdown tables of every collector's return on its own variant against a random policy's,
read from the collectors' stats on a server (what `client collect` measured and uploaded).

    python benchmarks/collector_returns.py --server URL --dataset spaceship-charge-bench
"""

from __future__ import annotations

import argparse
import statistics

from client.api import PandrClient
from shared.domains import get_domain


def table(api: PandrClient, dataset: str) -> str:
    info = api.get_dataset(dataset)
    spec = get_domain(info["domain"])
    prefix = f"{dataset}/collector-v"
    rows = sorted((p for p in api.list_policies(info["domain"])
                   if (p.get("name") or "").startswith(prefix)), key=lambda p: p["variant"])
    first = rows[0]["stats"] if rows else {}
    lines = [f"**{spec.name}** (`{dataset}`: {info['episodes']:,} episodes, "
             f"{info['transitions']:,} transitions; {first.get('training_steps', 0):,} PPO steps "
             "per collector)", "",
             "| variant | split | params | collector return | random return | train wall s |",
             "|---|---|---|---|---|---|"]
    for policy in rows:
        stats, variant = policy["stats"], spec.variant(policy["variant"])
        params = ", ".join(f"{k}={v:g}" for k, v in variant.params.items())
        lines.append(f"| {variant.id} | {variant.split} | {params} | "
                     f"{stats['return_mean']:.4g} +- {stats['return_std']:.3g} | "
                     f"{stats['random_return_mean']:.3g} +- {stats['random_return_std']:.3g} | "
                     f"{stats['train_wall_s']:.0f} |")
    own = [p["stats"]["return_mean"] for p in rows]
    rand = [p["stats"]["random_return_mean"] for p in rows]
    lines += ["", f"Mean over collectors: {statistics.fmean(own):.4g} against random "
              f"{statistics.fmean(rand):.3g}.", ""]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--server", required=True)
    parser.add_argument("--dataset", action="append", required=True)
    args = parser.parse_args()
    with PandrClient(args.server) as api:
        print("\n".join(table(api, name) for name in args.dataset))


if __name__ == "__main__":
    main()
