"""Names the server accepts, kept here so the client can offer them as choices without
importing the server (and torch). Standard library only.

tests/shared/test_choices.py holds each tuple equal to the table that defines it:
server/learning/algorithms.py (ALGORITHMS), server/learning/presets.py (PRESETS),
shared/training_schemas.py (AdaptIn.init, OutcomeIn.selection), client/adaptation.py
(ACTS). A new algorithm goes
into both this tuple and the server's table, or that test fails.
"""

from __future__ import annotations

ALGORITHMS: tuple[str, ...] = (
    "pandr",
    "pdvf",
    "pdvf-cer",
    "pdvf-naga",
    "pandr-no-mi",
    "pandr-qa",
    "pandr-no-min-mi",
    "pandr-no-max-mi",
    "pandr-c",
    "pandr-com",
)
TRAIN_PRESETS: tuple[str, ...] = ("smoke", "quick", "bench", "paper")
ADAPT_INITS: tuple[str, ...] = ("random", "policies")
SELECTIONS: tuple[str, ...] = ("predicted", "online")
ACTS: tuple[str, ...] = ("decoded", "switching", "probe")
