"""The collectors' quality gate: a pure function of their returns on their own variants.

A collector fails when its improvement over a random policy on its own variant (return
minus the random policy's, same episode seeds) is under `fraction` of the median
improvement of the domain's other collectors. The runner retrains a failing collector once
with the next derived seed and keeps the better of the two.
"""

from __future__ import annotations

import statistics
from collections.abc import Mapping

GATE_FRACTION = 0.5


def failing_collectors(
    improvements: Mapping[int, float], fraction: float = GATE_FRACTION
) -> list[int]:
    """Variants whose improvement is under `fraction` x the median of the others'.

    A collector is judged only against at least one other, and only where the others'
    median improvement is positive (else there is no yardstick to fall short of).
    """
    return [
        variant
        for variant, improvement in sorted(improvements.items())
        if (threshold := gate_threshold(improvements, variant, fraction)) is not None
        and improvement < threshold
    ]


def gate_threshold(
    improvements: Mapping[int, float], variant: int, fraction: float = GATE_FRACTION
) -> float | None:
    """The improvement `variant` had to reach (None where it is not judged)."""
    others = [value for other, value in improvements.items() if other != variant]
    if not others or statistics.median(others) <= 0:
        return None
    return fraction * statistics.median(others)
