"""Print the demo's table of probe vs adapted returns from `client run --json` lines."""

from __future__ import annotations

import json
import sys

from rich.console import Console
from rich.table import Table


def main(path: str, wall_s: str) -> None:
    runs = [json.loads(line) for line in open(path) if line.strip()]
    table = Table(title=f"PAnDR adaptation on {runs[0]['domain']} test variants")
    for column in ("variant", "params", "probe collector return", "adapted return", "gain"):
        table.add_column(column)
    for run in runs:
        params = ", ".join(f"{k}={v:g}" for k, v in run["params"].items())
        gain = run["adapted_return"] - run["probe_return"]
        table.add_row(str(run["variant"]), params, f"{run['probe_return']:.3f}",
                      f"{run['adapted_return']:.3f}", f"{gain:+.3f}")
    mean_probe = sum(r["probe_return"] for r in runs) / len(runs)
    mean_adapted = sum(r["adapted_return"] for r in runs) / len(runs)
    table.add_row("mean", "", f"{mean_probe:.3f}", f"{mean_adapted:.3f}",
                  f"{mean_adapted - mean_probe:+.3f}")
    console = Console()
    console.print(table)
    console.print(f"demo wall time: {wall_s} s")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
