"""Helpers shared by the store's test modules."""

from __future__ import annotations

import numpy as np
from sqlalchemy import inspect

from benchmarks.ingest import random_episode
from server.db import make_engine
from shared.domains import get_domain

DOMAIN = "halfcheetah-mass"
SPEC = get_domain(DOMAIN)


def tables(url: str) -> set[str]:
    """The table names of the database at `url`."""
    engine = make_engine(url)
    try:
        return set(inspect(engine).get_table_names())
    finally:
        engine.dispose()


def episode(
    rng: np.random.Generator,
    steps: int,
    variant: int | None = None,
    policy: int | None = None,
    terminated: bool = False,
) -> dict:
    """A random DOMAIN episode of `steps` steps."""
    return random_episode(rng, SPEC, steps, variant=variant, policy=policy, terminated=terminated)
