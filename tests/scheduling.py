"""How `pytest -n N` (xdist) shares the tests among its workers: whole groups, longest first.

A group is a test module, split by store backend where its tests take the session's
`backend` parameter (`tests/x.py[sqlite]`, `tests/x.py[postgres]`). A worker gets whole
groups, so a module-scoped fixture (a server with its own collection, a Ray head, a built
virtual environment, a paper smoke run) is built by one worker only, once; xdist's own
`load` and `worksteal` split modules at any test, and a split module builds its fixtures on
both workers (the crash tests' kill -9 collection did, 45 s).

The groups are handed out longest first (LPT), by the seconds they took in a whole run
(tests/durations.json: setup + call + teardown summed per group, from `--durations=0`;
`python scripts/test_durations.py OUTPUT` rewrites it), so the long groups start at once and
the workers end together on short ones; a group not in the file counts DEFAULT_S per test.

The groups whose servers start on the session's smoke data (`live_server`) wait for it
until one worker has built it (tests/conftest.py, `_smoke_template`). While it
is not built and a worker already runs such a group, the others get the longest group that
does not wait; the workers name those groups in SMOKE_GROUPS (`write_smoke_groups`) as they
collect, before the controller schedules anything.

tests/conftest.py installs it (`pytest_xdist_make_scheduler`) for `--dist load` and
`--dist worksteal`; other `--dist` modes keep xdist's own schedulers.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterable
from pathlib import Path

from xdist.scheduler import LoadScopeScheduling

DURATIONS = Path(__file__).with_name("durations.json")
DEFAULT_S = 0.2  # per test, for a group without a measured time
BACKENDS = ("sqlite", "postgres")
SMOKE_GROUPS = "smoke-groups.json"  # in the run's base temp dir, beside smoke-template/
TEMPLATE_DONE = Path("smoke-template") / "done"


def group_of(nodeid: str) -> str:
    """`tests/x.py` or, for a test with a store backend parameter, `tests/x.py[sqlite]`."""
    module, _, name = nodeid.partition("::")
    params = name.partition("[")[2].removesuffix("]")  # ids may hold brackets: [sqlite-[1, 2]]
    backend = next((part for part in params.split("-") if part in BACKENDS), None)
    return f"{module}[{backend}]" if backend else module


def measured_seconds() -> dict[str, float]:
    try:
        return {str(k): float(v) for k, v in json.loads(DURATIONS.read_text()).items()}
    except (OSError, ValueError):
        return {}


def write_smoke_groups(root: Path, groups: Iterable[str]) -> None:
    """Name the groups that wait for the smoke template (atomically: every worker writes)."""
    path = root / SMOKE_GROUPS
    partial = path.with_name(f"{path.name}.{os.getpid()}")
    partial.write_text(json.dumps(sorted(set(groups))))
    partial.replace(path)


def read_smoke_groups(root: Path) -> set[str]:
    try:
        return set(json.loads((root / SMOKE_GROUPS).read_text()))
    except (OSError, ValueError):
        return set()


def next_group(
    scopes: Iterable[str], estimate: Callable[[str], float], waits: Callable[[str], bool]
) -> str:
    """The longest group that would not wait; the longest of all where every one would."""
    return max(scopes, key=lambda scope: (not waits(scope), estimate(scope)))


class LongestGroupFirst(LoadScopeScheduling):
    """xdist's `loadscope` with `group_of` as the scope and the longest group first, but
    no second group waiting for the smoke template while it is being built."""

    def __init__(self, config, log=None) -> None:
        super().__init__(config, log)
        self.seconds = measured_seconds()
        self.root = config._tmp_path_factory.getbasetemp()
        self.smoke_started = False
        self._smoke: set[str] | None = None  # read once the workers have collected

    @property
    def smoke_groups(self) -> set[str]:
        if self._smoke is None:
            self._smoke = read_smoke_groups(self.root)
        return self._smoke

    def _split_scope(self, nodeid: str) -> str:
        return group_of(nodeid)

    def _estimate(self, scope: str) -> float:
        return self.seconds.get(scope, DEFAULT_S * len(self.workqueue[scope]))

    def _assign_work_unit(self, node) -> None:
        building = self.smoke_started and not (self.root / TEMPLATE_DONE).exists()
        smoke = self.smoke_groups if building else set()
        chosen = next_group(self.workqueue, self._estimate, smoke.__contains__)
        self.smoke_started |= chosen in self.smoke_groups
        self.workqueue.move_to_end(chosen, last=False)
        super()._assign_work_unit(node)
