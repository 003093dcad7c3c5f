"""`client tune --grid`: the small grid is a subset of the full one, one setting per acting
rule, most conservative first, so a demo's choice is one the full grid could make."""

from __future__ import annotations

from client.tuning import GRID, GRIDS, PICK_ONLY, PROBE_ONLY, SMALL_GRID
from shared.choices import ACTS, TUNING_GRIDS


def test_every_grid_name_has_its_grid() -> None:
    assert tuple(GRIDS) == TUNING_GRIDS
    assert GRIDS["full"] is GRID and GRIDS["small"] is SMALL_GRID


def test_the_small_grid_is_one_setting_per_act_from_the_full_grid() -> None:
    assert set(SMALL_GRID) <= set(GRID)
    assert SMALL_GRID[:2] == (PROBE_ONLY, PICK_ONLY)
    acts = [s.act for s in SMALL_GRID[2:]]
    assert sorted(acts) == sorted(set(ACTS) - {"probe"})
    order = [GRID.index(s) for s in SMALL_GRID]
    assert order == sorted(order), "the one-SE rule prefers the earlier: keep the full order"
