"""benchmarks/ingest.py at tiny sizes: on Postgres, both paths' rows in the table and the
report (the script in a process of its own, as it is run); without Postgres binaries, its
rows skipped with a one-line note, not a crash (its `main` in this process: a process
would add only an interpreter's start and imports)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from benchmarks import ingest
from benchmarks.postgres import PostgresUnavailable, find_bindir
from tests.postgres import skip_or_fail

REPO = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.slow  # benchmark subprocesses (and a Postgres cluster)
TINY = ("--episodes", "6", "--steps", "20", "--batch", "3", "--repeats", "1")


def run_ingest(output: Path, *args: str, **env: str) -> subprocess.CompletedProcess[str]:
    command = [sys.executable, "benchmarks/ingest.py", *TINY, "--output", str(output), *args]
    return subprocess.run(
        command,
        cwd=REPO,
        env={**os.environ, **env},
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_ingest_benchmark_on_postgres(tmp_path: Path) -> None:
    try:
        find_bindir()
    except PostgresUnavailable as error:
        skip_or_fail(error)
    output = tmp_path / "ingest.json"
    done = run_ingest(output, "--backends", "postgres")
    assert done.returncode == 0, done.stderr
    table = [line.split()[:2] for line in done.stdout.splitlines()]
    assert ["postgres", "direct"] in table and ["postgres", "http"] in table
    report = json.loads(output.read_text())
    assert list(report["backends"]) == ["postgres"]
    assert "direct" not in report and report["postgres_over_sqlite"] is None  # no SQLite rows
    postgres = report["backends"]["postgres"]
    assert postgres["direct"]["episodes_per_s"] > 0 and postgres["http"]["episodes_per_s"] > 0
    assert postgres["ratio_http_over_direct"] == (
        postgres["http"]["episodes_per_s"] / postgres["direct"]["episodes_per_s"]
    )


def test_ingest_benchmark_without_postgres_notes_and_skips(
    tmp_path: Path, monkeypatch, capsys
) -> None:
    output = tmp_path / "ingest.json"
    monkeypatch.setenv("PANDR_PG_BIN", "/nonexistent/pg/bin")
    command = ["benchmarks/ingest.py", *TINY, "--output", str(output), "--backends", "postgres"]
    monkeypatch.setattr(sys, "argv", command)
    ingest.main()
    stderr = capsys.readouterr().err
    notes = [line for line in stderr.splitlines() if line.startswith("postgres: skipped")]
    assert len(notes) == 1 and "no Postgres server binaries" in notes[0]
    assert json.loads(output.read_text())["backends"] == {}
