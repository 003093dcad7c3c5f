"""Does the choice of an acting rule on held-out train variants carry to other held-out
train variants? Leave one validation block out of the choice.

`client tune` (client/tuning.py) scores every setting of its grid on three blocks of train
variants and chooses over all their cases. Here, for each block in turn, a selection rule
chooses on the other two blocks' cases only, and the chosen setting is scored on the left-out
block against pick-only (the V-ranked collector). Only tuning rows already measured are
read, a paper benchmark's JSON (its pandr-c tuning) or `client tune --json`'s output: no
server, no rollouts, no test variant.

Rules: the one-standard-error rule `client tune` uses (`tuning.choose`), the plain best
mean, and pick-only itself (zero gain by definition).

    python benchmarks/selection_rules.py [benchmarks/results/<domain>.json | tune.json ...]

Writes benchmarks/results/selection-rules.json and prints one row per domain and rule.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable, Sequence
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any

import numpy as np

from client.tuning import PICK_ONLY, AdaptSettings, choose, score_rows

RESULTS = Path(__file__).resolve().parent / "results"
DOMAINS = ("spaceship-charge", "swimmer-fluid", "ant-wind", "halfcheetah-mass")
ALGORITHM = "pandr-c"

Rule = Callable[[Sequence[dict[str, Any]], Sequence[AdaptSettings]], AdaptSettings]


def best_mean(rows: Sequence[dict[str, Any]], grid: Sequence[AdaptSettings]) -> AdaptSettings:
    return grid[int(np.argmax([row["mean_return"] for row in rows]))]


def pick_only(rows: Sequence[dict[str, Any]], grid: Sequence[AdaptSettings]) -> AdaptSettings:
    return PICK_ONLY


RULES: dict[str, Rule] = {"one-se": choose, "best-mean": best_mean, "pick-only": pick_only}


def settings_of(row: dict[str, Any]) -> AdaptSettings:
    return AdaptSettings(**{f.name: row[f.name] for f in fields(AdaptSettings) if f.name in row})


def tuning_of(results: dict[str, Any]) -> dict[str, Any] | None:
    """The tuning rows of a paper benchmark's JSON, or a `client tune --json` result itself."""
    if "scores" in results and "folds" in results:
        return results
    return results.get("tuning", {}).get(ALGORITHM)


def fold_cases(tuning: dict[str, Any]) -> list[np.ndarray]:
    """Case indices per validation block: rows hold the blocks' cases block-major, each
    block's variants x probes."""
    sizes = [len(fold["variants"]) for fold in tuning["folds"]]
    cases = len(tuning["scores"][0]["returns"])
    probes, rest = divmod(cases, sum(sizes))
    if rest:
        raise SystemExit(f"{cases} cases do not split into blocks of {sizes} variants")
    ends = np.cumsum([size * probes for size in sizes])
    return [np.arange(end - size * probes, end) for size, end in zip(sizes, ends, strict=True)]


def leave_one_block_out(tuning: dict[str, Any], rule: Rule) -> dict[str, Any]:
    grid = [settings_of(row) for row in tuning["scores"]]
    returns = np.asarray([row["returns"] for row in tuning["scores"]], dtype=np.float64)
    pick = grid.index(PICK_ONLY)
    blocks = fold_cases(tuning)
    gains: list[np.ndarray] = []
    chosen: list[int] = []
    for k, held_out in enumerate(blocks):
        rest = np.concatenate([b for j, b in enumerate(blocks) if j != k])
        index = grid.index(rule(score_rows(grid, returns[:, rest].tolist()), grid))
        chosen.append(index)
        gains.append(returns[index, held_out] - returns[pick, held_out])
    every = np.concatenate(gains)
    return {
        "chosen": [asdict(grid[i]) for i in chosen],
        "gain_mean": float(every.mean()),
        "gain_se": float(every.std(ddof=1) / np.sqrt(every.size)),
        "gain_per_block": [float(g.mean()) for g in gains],
        "blocks": [fold["variants"] for fold in tuning["folds"]],
        "cases": int(every.size),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "results", nargs="*", type=Path, default=[RESULTS / f"{d}.json" for d in DOMAINS]
    )
    parser.add_argument("--output", type=Path, default=RESULTS / "selection-rules.json")
    args = parser.parse_args()
    report: dict[str, Any] = {}
    print("| domain | rule | held-out gain over pick-only (+- se) | per block |")
    print("|---|---|---|---|")
    for path in args.results:
        results = json.loads(path.read_text())
        tuning = tuning_of(results)
        if tuning is None:
            continue
        label = path.stem if tuning is results else results["domain"]
        rules = {name: leave_one_block_out(tuning, rule) for name, rule in RULES.items()}
        report[label] = {"source": path.name, "rules": rules}
        for name, row in rules.items():
            blocks = ", ".join(f"{g:.4g}" for g in row["gain_per_block"])
            print(
                f"| {label} | {name} | {row['gain_mean']:.4g} +- {row['gain_se']:.2g} | {blocks} |"
            )
    args.output.write_text(json.dumps(report, indent=1) + "\n")


if __name__ == "__main__":
    main()
