"""benchmarks/selection_rules.py: each block's choice is made without that block's cases
and scored on them against pick-only."""

from __future__ import annotations

from dataclasses import asdict

import pytest

from benchmarks import selection_rules
from client.tuning import PICK_ONLY, PROBE_ONLY, AdaptSettings, choose

ASCENT = AdaptSettings(kappa=0.0, radius=0.0, steps=20, lr=0.01, act="mixture", pool=2)


def row(setting: AdaptSettings, returns: list[float]) -> dict:
    return {**asdict(setting), "mean_return": sum(returns) / len(returns), "returns": returns}


def tuning(ascent: list[float]) -> dict:
    """Two blocks of one variant x two probes: four cases, block-major."""
    return {
        "folds": [{"variants": [12]}, {"variants": [0]}],
        "scores": [
            row(PROBE_ONLY, [0.0, 0.0, 0.0, 0.0]),
            row(PICK_ONLY, [1.0, 1.0, 1.0, 1.0]),
            row(ASCENT, ascent),
        ],
    }


def test_a_choice_that_pays_on_one_block_only_is_scored_on_the_other() -> None:
    # Ascent gains 1 on block 0 and loses 1 on block 1: chosen without block 1 (on block
    # 0's gain) it loses there, and without block 0 it is not chosen.
    result = selection_rules.leave_one_block_out(
        tuning([2.0, 2.0, 0.0, 0.0]), selection_rules.best_mean
    )
    assert result["gain_per_block"] == [0.0, -1.0]
    assert result["chosen"] == [asdict(PICK_ONLY), asdict(ASCENT)]
    assert result["gain_mean"] == pytest.approx(-0.5) and result["cases"] == 4


def test_a_choice_that_pays_everywhere_carries_over() -> None:
    result = selection_rules.leave_one_block_out(
        tuning([1.5, 1.5, 2.0, 2.0]), selection_rules.best_mean
    )
    assert result["gain_per_block"] == [0.5, 1.0]
    assert result["gain_mean"] == pytest.approx(0.75)


def test_cases_that_do_not_split_into_blocks_are_refused() -> None:
    broken = tuning([1.0, 1.0, 1.0])
    broken["scores"] = [r | {"returns": r["returns"][:3]} for r in broken["scores"]]
    with pytest.raises(SystemExit, match="do not split"):
        selection_rules.leave_one_block_out(broken, choose)


def test_rows_come_from_a_paper_benchmark_or_from_client_tune() -> None:
    rows = tuning([1.0, 1.0, 1.0, 1.0])
    assert selection_rules.tuning_of({"domain": "d", "tuning": {"pandr-c": rows}}) is rows
    tune_result = {"domain": "d", **rows, "chosen": asdict(PICK_ONLY)}
    assert selection_rules.tuning_of(tune_result) is tune_result
    assert selection_rules.tuning_of({"domain": "d", "tuning": {}}) is None
