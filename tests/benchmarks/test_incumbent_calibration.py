"""benchmarks/incumbent_calibration.py's summary: what the incumbent rule would have acted
with, and how often the realised gain lay within two spreads of the prediction."""

from __future__ import annotations

import pytest

from benchmarks.incumbent_calibration import summary


def row(predicted: float, std: float, confident: bool, realised: float) -> dict:
    return {
        "predicted_gain": predicted,
        "gain_std": std,
        "confident": confident,
        "realised_gain": realised,
    }


def test_summary_scores_the_rule_against_always_switching() -> None:
    rows = [row(10.0, 2.0, True, 9.0), row(5.0, 1.0, True, -4.0), row(1.0, 3.0, False, -2.0)]
    result = summary(rows)
    assert result["cases"] == 3
    assert result["predicted_gain"] == pytest.approx(16 / 3)
    assert result["realised_gain"] == result["always_switch_gain"] == pytest.approx(1.0)
    # the rule switched on the two confident cases and kept the probe (gain 0) on the third
    assert result["rule_gain"] == pytest.approx((9.0 - 4.0) / 3)
    # |9 - 10| <= 4 and |-2 - 1| <= 6 hold, |-4 - 5| <= 2 does not
    assert result["within_2_std"] == pytest.approx(2 / 3)
    assert result["confident_share"] == pytest.approx(2 / 3)
