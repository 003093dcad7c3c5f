"""The Postgres cases without Postgres: a one-line skip locally, a failure in CI."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.postgres import postgres_required

REPO_ROOT = Path(__file__).resolve().parents[2]
ONE_POSTGRES_CASE = "tests/server/test_store_backends.py::test_upgrade_downgrade_upgrade[postgres]"


def run_without_postgres(**extra: str) -> subprocess.CompletedProcess[str]:
    env = {
        key: value
        for key, value in os.environ.items()
        if key not in ("CI", "PANDR_REQUIRE_POSTGRES")
    }
    env.update(PANDR_PG_BIN="/nonexistent/postgres/bin", PYTHONPATH=str(REPO_ROOT), **extra)
    return subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-rs", "-p", "no:cacheprovider", ONE_POSTGRES_CASE],
        cwd=REPO_ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )


@pytest.mark.slow
@pytest.mark.parametrize("required", [None, "PANDR_REQUIRE_POSTGRES"])
def test_missing_postgres_skips_locally_and_fails_where_required(required: str | None) -> None:
    done = run_without_postgres(**({required: "1"} if required else {}))
    output = done.stdout + done.stderr
    if required is None:
        assert done.returncode == 0, output
        assert "1 skipped" in output and "no Postgres here: no Postgres server binaries" in output
    else:
        assert done.returncode == 1, output
        assert "1 error" in output and "Postgres is required here" in output


@pytest.mark.parametrize(
    ("env", "required"),
    [
        ({}, False),
        ({"PANDR_REQUIRE_POSTGRES": "0"}, False),
        ({"PANDR_REQUIRE_POSTGRES": "1"}, True),
        ({"CI": "true"}, True),
        ({"CI": "1", "PANDR_REQUIRE_POSTGRES": "0"}, True),
    ],
)
def test_ci_requires_postgres(
    monkeypatch: pytest.MonkeyPatch, env: dict[str, str], required: bool
) -> None:
    for key in ("CI", "PANDR_REQUIRE_POSTGRES"):
        monkeypatch.delenv(key, raising=False)
    for key, value in env.items():
        monkeypatch.setenv(key, value)
    assert postgres_required() is required
