"""benchmarks/cli.py, one run per case: every case exits 0 and the report holds wall time,
CPU time and peak RSS per case, the verdict against the 1 s target and the load average."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from benchmarks.cli import percentile

REPO = Path(__file__).resolve().parents[2]


def test_percentile_interpolates_between_ranks() -> None:
    assert percentile([3.0, 1.0, 2.0], 0.5) == 2.0
    assert percentile([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0], 0.9) == 9.1
    assert percentile([4.0], 0.9) == 4.0


@pytest.mark.slow
def test_cli_benchmark_reports_every_case(tmp_path: Path) -> None:
    output = tmp_path / "cli.json"
    done = subprocess.run(
        [sys.executable, "benchmarks/cli.py", "--runs", "1", "--output", str(output)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr
    assert "client domains --json: median" in done.stdout
    report = json.loads(output.read_text())
    assert {
        "measured",
        "command",
        "machine",
        "load_average_before",
        "load_average_after",
        "rows",
        "verdict",
    } <= set(report)
    groups = {(row["command"], row["group"]) for row in report["rows"]}
    assert {
        ("domains --json", "now"),
        ("domains --json", "gymnasium first"),
        ("--help", "now"),
        ("--help", "gymnasium first"),
        ("", "floor"),
    } <= groups
    for row in report["rows"]:
        assert row["runs"] == 1 and row["wall_s"]["median"] > 0
        assert row["peak_rss_mb"]["median"] > 5
    assert report["verdict"]["target_s"] == 1.0
