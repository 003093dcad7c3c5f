"""Names the server accepts, kept here so the client can offer them as choices without
importing the server (and torch), and the request schemas can list them (OpenAPI `enum`).
Standard library only.

tests/shared/test_choices.py holds each tuple equal to the table that defines it:
shared/domains/catalogue.py (DOMAINS), server/learning/algorithms.py (ALGORITHMS),
server/learning/presets.py (PRESETS, MIXTURE_EMBEDDINGS), shared/training_schemas.py (AdaptIn.init,
OutcomeIn.selection), client/adaptation.py (ACTS), client/tuning.py (TUNING_GRIDS). A new
algorithm goes into both this tuple and the server's table, or that test fails.
"""

from __future__ import annotations

DOMAINS: tuple[str, ...] = ("spaceship-charge", "ant-wind", "swimmer-fluid", "halfcheetah-mass")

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
    "pandr-ce",
    "pandr-cm",
)
WORLD_MODEL_ALGORITHMS: tuple[str, ...] = ("pandr-cm",)  # those that can act "rollout"
TRAIN_PRESETS: tuple[str, ...] = ("smoke", "quick", "bench", "paper")
ADAPT_INITS: tuple[str, ...] = ("random", "policies")
SELECTIONS: tuple[str, ...] = ("predicted", "online")
ACTS: tuple[str, ...] = ("decoded", "switching", "probe", "mixture", "nearest", "rollout")
SERVER_ACTS: tuple[str, ...] = (
    "decoded",
    "mixture",
    "nearest",
    "rollout",
)  # the acting rules /adapt answers for
MIXTURE_EMBEDDINGS: tuple[str, ...] = ("interpolated", "encoded")  # /adapt mixture_embedding
TUNING_GRIDS: tuple[str, ...] = ("full", "small")  # `client tune --grid`
