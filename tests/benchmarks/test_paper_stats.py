"""Unit tests of the ranking diagnostics, the equal-budget pick, the interval estimates and
the report's handling of older JSONs and new algorithms, on hand-computed cases."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest

from benchmarks.paper import report, results, scores, stats

RESULTS_DIR = Path(__file__).resolve().parents[2] / "benchmarks" / "results"


def test_spearman_by_hand() -> None:
    assert scores.spearman([1.0, 2.0, 3.0], [10.0, 20.0, 30.0]) == pytest.approx(1.0)
    assert scores.spearman([1.0, 2.0, 3.0], [3.0, 2.0, 1.0]) == pytest.approx(-1.0)
    # ranks (1, 2, 3, 4) against (2, 1, 4, 3): d^2 = 4, rho = 1 - 6 * 4 / (4 * 15) = 0.6
    assert scores.spearman([0.1, 0.2, 0.3, 0.4], [5.0, 1.0, 9.0, 7.0]) == pytest.approx(0.6)
    assert scores.spearman([1.0, 1.0, 1.0], [1.0, 2.0, 3.0]) is None  # V ranks nothing
    assert scores.spearman([1.0], [2.0]) is None
    with pytest.raises(ValueError):
        scores.spearman([1.0, 2.0], [1.0])


def test_exploitation_gap_is_in_units_of_oracle_minus_random() -> None:
    assert scores.exploitation_gap(80.0, 60.0, low=10.0, high=110.0) == pytest.approx(0.2)
    assert scores.exploitation_gap(50.0, 70.0, low=10.0, high=110.0) == pytest.approx(-0.2)
    assert scores.exploitation_gap(1.0, 0.0, low=5.0, high=5.0) is None


def test_ranked_and_budget_counts() -> None:
    assert scores.ranked({7: 0.5, 3: 0.9, 5: 0.5}) == [3, 5, 7]  # ties: the smaller id
    order = [3, 5, 7]
    assert scores.budget_counts(order, 7) == {3: 3, 5: 2, 7: 2}
    assert scores.budget_counts(order, 2) == {3: 1, 5: 1}  # fewer than N: V's top ones
    assert scores.budget_counts(order, 0) == {}
    assert sum(scores.budget_counts(list(range(15)), 101).values()) == 101
    with pytest.raises(ValueError):
        scores.budget_counts(order, -1)


def test_best_by_rollouts_uses_only_its_episodes() -> None:
    selection = {3: [1.0, 1.0, 9.0], 5: [2.0, 2.0], 7: [0.0]}
    order = [3, 5, 7]
    assert scores.best_by_rollouts(selection, {3: 2, 5: 2}, order) == 5  # 3's 9.0 unseen
    assert scores.best_by_rollouts(selection, {3: 3, 5: 2}, order) == 3
    assert scores.best_by_rollouts({3: [1.0], 5: [1.0]}, {3: 1, 5: 1}, [5, 3]) == 5  # V's tie
    with pytest.raises(ValueError):
        scores.best_by_rollouts(selection, {}, order)


def test_mean_of_defined_skips_undefined_cells() -> None:
    got = scores.mean_of_defined({0: {15: 0.5, 16: None}, 1: {15: 1.0, 16: 0.0}}, [15, 16])
    assert got["mean"] == pytest.approx(0.5) and got["n"] == 3 and got["undefined"] == 1
    assert got["per_variant"]["16"]["mean"] == 0.0 and got["per_variant"]["16"]["n"] == 1
    empty = scores.mean_of_defined({0: {15: None}}, [15])
    assert empty["mean"] is None and empty["undefined"] == 1


def test_score_matrix_normalises_each_cell() -> None:
    cells = {"1": {"15": 30.0, "16": 10.0}, "0": {"15": 20.0, "16": 40.0}}
    matrix = stats.score_matrix(cells, ["15", "16"], low=10.0, high=30.0)
    np.testing.assert_allclose(matrix, [[0.5, 1.5], [1.0, 0.0]])  # seeds in order 0, 1
    assert stats.score_matrix(cells, ["15", "16"], 5.0, 5.0) is None


@pytest.mark.slow  # rliable's bootstrap intervals
def test_iqm_and_intervals_by_hand() -> None:
    # 8 cells 0..7: the IQM is the mean of the middle four, 2..5 -> 3.5; the mean 3.5 too
    scores_ = np.arange(8, dtype=float).reshape(4, 2)
    assert stats.iqm(scores_) == pytest.approx(3.5)
    skewed = np.array([[0.0, 0.0], [1.0, 1.0], [1.0, 1.0], [100.0, 100.0]])
    assert stats.iqm(skewed) == pytest.approx(1.0)  # the outliers trimmed
    got = stats.aggregate_intervals(skewed, reps=500)
    assert got["mean"]["point"] == pytest.approx(25.5) and got["iqm"]["point"] == 1.0
    for metric in ("mean", "iqm"):
        assert got[metric]["low"] <= got[metric]["point"] <= got[metric]["high"]
    assert (got["runs"], got["tasks"]) == (4, 2)
    assert stats.aggregate_intervals(skewed, reps=500) == got  # seeded: reproducible
    constant = stats.aggregate_intervals(np.full((3, 2), 0.25), reps=200)
    assert constant["iqm"] == {"point": 0.25, "low": 0.25, "high": 0.25}


@pytest.mark.slow  # rliable's bootstrap intervals
def test_probability_of_improvement_by_hand() -> None:
    x = np.array([[2.0, 5.0], [3.0, 6.0]])
    y = np.array([[1.0, 5.5], [4.0, 7.0]])
    # task 0: pairs (2>1, 2<4, 3>1, 3<4) -> 1/2; task 1: (5<5.5, 5<7, 6>5.5, 6<7) -> 1/4
    got = stats.probability_of_improvement(x, y, reps=500)
    assert got["point"] == pytest.approx(0.375)
    assert 0.0 <= got["low"] <= got["point"] <= got["high"] <= 1.0
    assert stats.probability_of_improvement(x + 10, y, reps=100)["point"] == 1.0


def test_improvement_is_rliables_statistic() -> None:
    from rliable import metrics

    rng = np.random.default_rng(3)
    for runs_x, runs_y in ((7, 7), (7, 3), (1, 1)):
        x = np.round(rng.normal(size=(runs_x, 5)), 1)
        y = np.round(rng.normal(size=(runs_y, 5)), 1)  # rounded: ties occur
        y[0, 0] = x[0, 0]
        assert stats.improvement(x, y) == pytest.approx(
            metrics.probability_of_improvement(x, y), abs=1e-12
        )


def test_paired_difference_is_the_mean_of_differences() -> None:
    x = np.array([[1.0, 2.0], [3.0, 4.0]])
    got = stats.paired_difference(x, x - np.array([[0.5, 0.5], [0.5, 1.5]]), reps=300)
    assert got["point"] == pytest.approx(0.75)
    assert got["low"] <= 0.75 <= got["high"]
    with pytest.raises(ValueError):
        stats.paired_difference(x, x[:1])


def test_seeded_restores_the_global_generator() -> None:
    np.random.seed(5)
    expected = np.random.rand()
    np.random.seed(5)
    with stats.seeded(0):
        np.random.rand(10)
    assert np.random.rand() == expected


def _cells(value: float) -> dict:
    return {"0": {"15": value, "16": value + 1}, "1": {"15": value + 2, "16": value}}


def _entry(base: float) -> dict:
    """An algorithm entry with the fields a new run writes (2 seeds x 2 variants)."""

    def agg(value: float) -> dict:
        got = scores.aggregate(
            {int(s): {int(v): x for v, x in row.items()} for s, row in _cells(value).items()},
            [15, 16],
        )
        return got

    entry = {
        "seeds": [0, 1],
        "zero_shot": agg(base),
        "online": agg(base + 1),
        "baselines": {
            "v_ranked": agg(base - 2),
            "decoded_0": agg(base - 3),
            "equal_budget": agg(base),
        },
        "ranking": {
            "spearman": scores.mean_of_defined(
                {0: {15: 0.5, 16: 1.0}, 1: {15: None, 16: 0.0}}, [15, 16]
            ),
            "predicted": {k: _cells(base + 4) for k in ("zero_shot", "v_ranked")},
        },
    }
    entry["online"]["extra_episodes"] = 101.0
    entry["baselines"]["equal_budget"]["extra_episodes"] = 101.0
    return entry


def _fixed(value: float) -> dict:
    return {
        "mean": value,
        "std": 0.0,
        "per_variant": {"15": {"mean": value, "std": 0.0}, "16": {"mean": value, "std": 0.0}},
    }


@pytest.mark.slow  # rliable's bootstrap intervals
def test_add_scores_writes_gaps_and_intervals_for_every_algorithm() -> None:
    data = {
        "domain": "spaceship-charge",
        "test_variants": [15, 16],
        "algorithms": {"pandr": _entry(10.0), "pdvf": _entry(5.0), "pandr-c": _entry(8.0)},
        "baselines": {
            "oracle": _fixed(20.0),
            "random": _fixed(0.0),
            "train_collectors": {"mean": 10.0},
        },
    }
    results.add_scores(data, reps=200)
    gap = data["algorithms"]["pandr"]["ranking"]["exploitation_gap"]
    assert gap["zero_shot"]["mean"] == pytest.approx(4.0 / 20.0)  # predicted 4 above, /20
    assert gap["decoded_0"]["mean"] == pytest.approx((4.0 + 3.0) / 20.0)
    found = data["statistics"]
    assert set(found["algorithms"]) == {"pandr", "pdvf", "pandr-c"}
    diff = found["algorithms"]["pandr"]["differences"]["zero_shot-v_ranked"]
    assert diff["point"] == pytest.approx(2.0 / 20.0)
    assert set(found["probability_of_improvement"]) == {
        "pandr>pdvf",
        "pandr-c>pdvf",
        "pdvf>pandr",
        "pandr-c>pandr",
        "pandr>pandr-c",
        "pdvf>pandr-c",
    }
    assert found["probability_of_improvement"]["pandr>pdvf"]["zero_shot"]["point"] == 1.0
    data.update({k: v for k, v in _report_fields().items() if k != "baselines"})
    data["baselines"].update(_report_fields()["baselines"])
    text = "\n".join(
        [
            *report.statistics_lines(data),
            *report.ascent_table(data),
            *report.ranking_table(data),
            *report.headline_lines({data["domain"]: data}),
        ]
    )
    for name in ("pandr-c", "pdvf"):
        assert f"| {name} | zero-shot | 2 x 2 |" in text
        assert text.count(f"| {name} | ") == 2 + 5  # ascent, ranking, 5 interval rows
    assert "pandr-c > pdvf" in text and "pandr-c 8.8" in text  # (8 + 9 + 10 + 8) / 4
    assert "| not in this run" not in text and "| no results yet" in text  # other domains


def _report_fields() -> dict:
    base = {
        "oracle": {**_fixed(20.0), "policies": {}},
        "random": _fixed(0.0),
        "probe": _fixed(9.0),
        "train_collectors": {
            "mean": 10.0,
            "best": 15.0,
            "per_variant": {"15": {"mean": 10.0, "best": 15.0}, "16": {"mean": 10.0, "best": 15.0}},
        },
        "headroom": {
            "gap": 10.0,
            "gap_se": 1.0,
            "significant": True,
            "oracle": 20.0,
            "train_mean": 10.0,
            "random": 0.0,
            "share_of_oracle_minus_random": 0.5,
        },
    }
    return {
        "mode": "full",
        "dataset": "d",
        "baselines": base,
        "protocol": {
            "collect_preset": "bench",
            "train_preset": "bench",
            "episodes": 5,
            "online_episodes": 1,
        },
        "run": {
            "command": "c",
            "wall_s_total": 1.0,
            "invocations": 1,
            "collect_wall_s": None,
            "finished": "now",
            "cells_total": 1,
        },
    }


def test_weak_oracle_flags() -> None:
    data = _report_fields()
    assert report.weak_oracle(data) == "ok"
    data["baselines"]["oracle"]["mean"] = 12.0
    assert report.weak_oracle(data) == "weak: below the perfect pick"
    data["baselines"]["oracle"]["mean"] = 8.0
    data["baselines"]["oracle"]["per_variant"]["16"]["mean"] = 8.0
    assert report.weak_oracle(data) == (
        "weak: below the mean train collector; below the mean train collector on v16"
    )


RESULT_JSON = RESULTS_DIR / "spaceship-charge.json"
# what a JSON from before the interval estimates, the per-model baselines, the ranking
# diagnostics and the tuning lacked (ant-wind's of 2026-12-12 was one)
NEWER_TOP = ("statistics", "tuning")
NEWER_PER_ALGORITHM = ("acted", "baselines", "ranking")


def older_format(results: dict) -> dict:
    old = copy.deepcopy(results)
    for key in NEWER_TOP:
        old.pop(key, None)
    for entry in old["algorithms"].values():
        for key in NEWER_PER_ALGORITHM:
            entry.pop(key, None)
    old["algorithms"] = {k: v for k, v in old["algorithms"].items() if k != "pandr-c"}
    return old


@pytest.mark.skipif(not RESULT_JSON.is_file(), reason="no committed results")
@pytest.mark.slow  # writes the benchmark's whole results doc
def test_the_report_renders_an_older_json_and_a_new_algorithm(tmp_path: Path) -> None:
    old = older_format(json.loads(RESULT_JSON.read_text()))
    old["algorithms"]["pandr-c"] = copy.deepcopy(old["algorithms"]["pandr"])
    (tmp_path / RESULT_JSON.name).write_text(json.dumps(old))
    text = report.write_doc(tmp_path, tmp_path / "docs" / "results.md")
    headline = text.split("## Headline")[1].split("\n## ")[0]
    lead = report.fmt(
        old["algorithms"]["pandr"]["zero_shot"]["mean"], old["baselines"]["oracle"]["mean"]
    )
    assert "not in this run" in headline and f"pandr-c {lead}" in headline
    assert text.count("| pandr-c |") == 2  # the zero-shot and online tables
    assert report.OLDER_RUN in text
    assert "Interval estimates: not in this run" in text
