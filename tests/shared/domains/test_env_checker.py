"""Gymnasium's env checker on every grid variant of every domain, and one off-grid value each."""

from __future__ import annotations

import gc
import re
import warnings

import pytest
from domain_helpers import OFF_GRID
from gymnasium.utils.env_checker import check_env

from shared.domains import DOMAINS, make_env

# Warnings the checker is allowed to raise, and why:
EXPECTED_WARNINGS = (
    # MuJoCo v5 envs declare unbounded observation boxes (as Gymnasium ships them).
    re.compile(r"Box observation space (minimum|maximum) value is -?infinity"),
    # The spaceship keeps the reference's [-3, 3]^2 thrust box.
    re.compile(r"For Box action spaces, we recommend using a symmetric and normalized space"),
)

GRID_CASES = [
    pytest.param(name, v.id, {}, id=f"{name}-{v.id}")
    for name, spec in DOMAINS.items()
    for v in spec.variants
]
OFF_GRID_CASES = [
    pytest.param(name, None, params, id=f"{name}-off-grid") for name, params in OFF_GRID.items()
]


def _is_foreign_socket(w: warnings.WarningMessage) -> bool:
    """An unclosed-socket warning: the envs open no socket, so it is another test's garbage
    finalised by a collection that happened to run inside this one (seen once in CI)."""
    return issubclass(w.category, ResourceWarning) and "unclosed <socket" in str(w.message)


@pytest.fixture(scope="module")
def no_foreign_garbage() -> None:
    """Earlier modules' garbage finalised once, before the first recording (a full
    collection per test cost most of this module's time in a long-lived xdist worker)."""
    gc.collect()


@pytest.mark.parametrize(("domain_name", "variant", "params"), GRID_CASES + OFF_GRID_CASES)
@pytest.mark.usefixtures("no_foreign_garbage")
def test_env_passes_gymnasium_checker(
    domain_name: str, variant: int | None, params: dict[str, float]
) -> None:
    env = make_env(domain_name, variant, **params)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, skip_render_check=True)
    unexpected = [
        str(w.message)
        for w in caught
        if not any(p.search(str(w.message)) for p in EXPECTED_WARNINGS)
        and not _is_foreign_socket(w)
    ]
    assert unexpected == []
    env.close()


def test_grid_cases_cover_every_variant() -> None:
    assert len(GRID_CASES) == sum(len(spec.variants) for spec in DOMAINS.values()) == 73
