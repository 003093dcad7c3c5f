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

tests/conftest.py installs it (`pytest_xdist_make_scheduler`) for `--dist load` and
`--dist worksteal`; other `--dist` modes keep xdist's own schedulers.
"""

from __future__ import annotations

import json
from pathlib import Path

from xdist.scheduler import LoadScopeScheduling

DURATIONS = Path(__file__).with_name("durations.json")
DEFAULT_S = 0.2  # per test, for a group without a measured time
BACKENDS = ("sqlite", "postgres")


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


class LongestGroupFirst(LoadScopeScheduling):
    """xdist's `loadscope` with `group_of` as the scope and the longest group first."""

    def __init__(self, config, log=None) -> None:
        super().__init__(config, log)
        self.seconds = measured_seconds()

    def _split_scope(self, nodeid: str) -> str:
        return group_of(nodeid)

    def _estimate(self, scope: str) -> float:
        return self.seconds.get(scope, DEFAULT_S * len(self.workqueue[scope]))

    def _assign_work_unit(self, node) -> None:
        longest = max(self.workqueue, key=self._estimate)
        self.workqueue.move_to_end(longest, last=False)
        super()._assign_work_unit(node)
