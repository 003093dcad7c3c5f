"""tests/scheduling.py: which group a worker gets next, and the smoke groups' file."""

from __future__ import annotations

from pathlib import Path

from tests.scheduling import group_of, next_group, read_smoke_groups, write_smoke_groups

SECONDS = {"a.py": 100.0, "b.py[sqlite]": 80.0, "c.py": 30.0, "d.py": 5.0}


def test_the_longest_group_goes_first() -> None:
    assert next_group(SECONDS, SECONDS.__getitem__, lambda scope: False) == "a.py"


def test_a_group_that_would_wait_goes_after_every_group_that_would_not() -> None:
    waiting = {"a.py", "b.py[sqlite]"}
    assert next_group(SECONDS, SECONDS.__getitem__, waiting.__contains__) == "c.py"
    every = set(SECONDS)
    assert next_group(SECONDS, SECONDS.__getitem__, every.__contains__) == "a.py"


def test_smoke_groups_round_trip_and_a_missing_file_names_none(tmp_path: Path) -> None:
    assert read_smoke_groups(tmp_path) == set()
    write_smoke_groups(tmp_path, ["b.py[sqlite]", "a.py", "a.py"])
    assert read_smoke_groups(tmp_path) == {"a.py", "b.py[sqlite]"}
    assert [p.name for p in tmp_path.iterdir()] == ["smoke-groups.json"]


def test_a_group_is_a_module_split_by_store_backend() -> None:
    assert group_of("tests/x.py::test_y") == "tests/x.py"
    assert group_of("tests/x.py::test_y[sqlite-[1, 2]]") == "tests/x.py[sqlite]"
    assert group_of("tests/x.py::test_y[postgres-kill]") == "tests/x.py[postgres]"
