"""Print the demo's table from `client run --baselines --verify N --json` lines: the probe
collector, the training collectors' blind and perfect pick, what the tuned rule chose
(before the check by rollouts) and the adapted return per test variant."""

from __future__ import annotations

import json
import sys

from rich.console import Console
from rich.table import Table

COLUMNS = ("probe", "blind pick", "perfect pick", "unchecked", "adapted")
ADAPTED = COLUMNS.index("adapted")


def _row(run: dict) -> list[float]:
    baselines = run.get("baselines") or {}
    check = run.get("verification") or {}
    return [
        run["probe_return"],
        baselines.get("blind_mean", float("nan")),
        baselines.get("perfect_pick", float("nan")),
        # no check ran: the rule's choice acted (or the probe collector was kept)
        check.get("unchecked_return", run["adapted_return"]),
        run["adapted_return"],
    ]


def _acted(run: dict) -> str:
    """What acted: a collector's own policy, the decoded z_pi, or several collectors."""
    if run.get("acted_with") == "probe":
        return f"probe (policy {run['probe_policy']})"
    if run.get("acting_policy") is not None:
        return f"policy {run['acting_policy']}"
    if run.get("acted_with") == "switching":
        return "switching " + "/".join(sorted(run.get("switch_shares") or {}, key=int))
    if run.get("acted_with") == "mixture":
        mixture = run.get("mixture") or {}
        members = zip(mixture.get("policies", []), mixture.get("weights", []), strict=True)
        return "mixture " + " ".join(f"{p}:{w:.2f}" for p, w in members)
    return str(run.get("acted_with", "decoded"))


def main(path: str, wall_s: str) -> None:
    runs = [json.loads(line) for line in open(path) if line.strip()]
    table = Table(
        title=f"pandr-c adaptation on {runs[0]['domain']} test variants (model {runs[0]['model']})"
    )
    for column in ("variant", *COLUMNS, "acted with", "extra episodes", "gain"):
        table.add_column(column)
    rows = [_row(run) for run in runs]
    for run, row in zip(runs, rows, strict=True):
        table.add_row(
            str(run["variant"]),
            *(f"{v:.3f}" for v in row),
            _acted(run),
            str(run.get("extra_episodes", 0)),
            f"{row[ADAPTED] - row[0]:+.3f}",
        )
    means = [sum(row[i] for row in rows) / len(rows) for i in range(len(COLUMNS))]
    gain = means[ADAPTED] - means[0]
    extra = sum(run.get("extra_episodes", 0) for run in runs) / len(runs)
    table.add_row("mean", *(f"{v:.3f}" for v in means), "", f"{extra:g}", f"{gain:+.3f}")
    # a log or pipe gets rich's default 80 columns, too narrow for nine
    console = Console(width=None if sys.stdout.isatty() else 150)
    console.print(table)
    console.print(
        "probe: the collector that probed, acting unadapted; blind pick: the mean "
        "training collector; perfect pick: the best of them on this variant; "
        "unchecked: what the tuned rule chose, zero extra episodes; adapted: what client "
        "run acted with after checking that choice against the probe collector by rollouts "
        "(extra episodes: the check's)"
    )
    console.print(
        f"mean gain over the probe collector: {gain:+.3f} "
        f"(unchecked: {means[ADAPTED - 1] - means[0]:+.3f}); wall time so far: {wall_s} s"
    )


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
