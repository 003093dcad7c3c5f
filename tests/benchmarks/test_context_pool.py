"""benchmarks/context_pool.py: which pair the probe's nearest variants name, and what the
summary compares."""

from __future__ import annotations

import pytest

from benchmarks import context_pool


def test_the_pair_skips_variants_without_a_collector_and_weighs_by_inverse_distance() -> None:
    nearest = [
        {"variant": 12, "distance": 0.5},  # held out: no collector of the model's
        {"variant": 11, "distance": 1.0},
        {"variant": 0, "distance": 3.0},
        {"variant": 10, "distance": 4.0},
    ]
    pair, weight, near = context_pool.context_pair(nearest, {11: 111, 0: 100, 10: 110})
    assert pair == (111, 100)
    assert weight == 0.8  # (1 / 1) / (1 / 1 + 1 / 3) = 0.75, to 0.1
    assert [row["variant"] for row in near] == [11, 0]
    with pytest.raises(ValueError, match="fewer than two"):
        context_pool.context_pair(nearest[:2], {11: 111})


def test_summary_gives_each_pick_against_the_v_ranked_collector() -> None:
    picks = dict.fromkeys(context_pool.PICKS, 0.5)
    rows = [picks | {"v_ranked": 0.4, "context": 0.6}, picks | {"v_ranked": 0.6, "context": 0.6}]
    out = context_pool.summary(rows)
    assert out["cases"] == 2 and out["v_ranked"] == pytest.approx(0.5)
    assert out["context"] == pytest.approx(0.6)
    assert out["context-v_ranked"]["mean"] == pytest.approx(0.1)
    assert out["context-v_ranked"]["se"] == pytest.approx(0.1)
    assert "perfect-v_ranked" not in out and "probe-v_ranked" not in out
