"""Rewrite tests/durations.json from a pytest run's `--durations=0` output.

    pytest -q -n 2 --durations=0 > run.txt; python scripts/test_durations.py run.txt

Seconds per test group (tests/scheduling.py: a module, split by store backend), setup +
call + teardown summed, rounded to 0.1 s; groups under 1 s are left out (the scheduler
counts those by their number of tests).
"""

from __future__ import annotations

import json
import re
import sys
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.scheduling import DURATIONS, group_of  # noqa: E402

LINE = re.compile(r"^([0-9.]+)s (?:setup|call|teardown)\s+(\S+)")


def main(output: Path) -> None:
    seconds: Counter[str] = Counter()
    for line in output.read_text().splitlines():
        match = LINE.match(line)
        if match:
            seconds[group_of(match.group(2))] += float(match.group(1))
    kept = {group: round(s, 1) for group, s in sorted(seconds.items()) if s >= 1.0}
    DURATIONS.write_text(json.dumps(kept, indent=1) + "\n")
    print(f"{DURATIONS}: {len(kept)} groups, {sum(kept.values()):.0f} s")


if __name__ == "__main__":
    main(Path(sys.argv[1]))
