"""The Postgres cases without Postgres: a one-line skip locally, a failure in CI.

`skip_or_fail` on its own, and the wiring once end to end: a test that takes the real
`backend` fixture (tests/conftest.py, as a plugin) run by pytest in this process
(pytester), with PANDR_PG_BIN pointing nowhere, skips its [postgres] case with the reason,
or errors where Postgres is required.
"""

from __future__ import annotations

import pytest

from benchmarks.postgres import PostgresUnavailable, find_bindir
from tests.postgres import postgres_required, skip_or_fail

pytest_plugins = ["pytester"]

NOWHERE = "/nonexistent/postgres/bin"
ONE_POSTGRES_CASE = """
def test_on_each_backend(backend):
    assert backend.cluster is not None or backend.name == "sqlite"
"""


@pytest.fixture
def without_postgres(monkeypatch: pytest.MonkeyPatch) -> pytest.MonkeyPatch:
    """No Postgres binaries (PANDR_PG_BIN, and only it, is searched), neither CI nor
    PANDR_REQUIRE_POSTGRES set."""
    for key in ("CI", "PANDR_REQUIRE_POSTGRES"):
        monkeypatch.delenv(key, raising=False)
    monkeypatch.setenv("PANDR_PG_BIN", NOWHERE)
    return monkeypatch


def test_missing_binaries_are_postgres_unavailable(without_postgres) -> None:
    with pytest.raises(PostgresUnavailable, match="no Postgres server binaries"):
        find_bindir()


@pytest.mark.parametrize("required", [None, "PANDR_REQUIRE_POSTGRES", "CI"])
def test_skip_or_fail_skips_locally_and_fails_where_required(
    without_postgres, required: str | None
) -> None:
    if required:
        without_postgres.setenv(required, "1")
    error = PostgresUnavailable("no Postgres server binaries (initdb, pg_ctl)")
    expected = pytest.fail.Exception if required else pytest.skip.Exception
    message = "Postgres is required here" if required else "no Postgres here: no Postgres server"
    with pytest.raises(expected, match=message):
        skip_or_fail(error)


@pytest.mark.parametrize("required", [None, "PANDR_REQUIRE_POSTGRES"])
def test_missing_postgres_skips_locally_and_fails_where_required(
    without_postgres, pytester: pytest.Pytester, required: str | None
) -> None:
    if required:
        without_postgres.setenv(required, "1")
    # only pytest's own plugins and tests/conftest.py: none that the run would import anew
    without_postgres.setenv("PYTEST_DISABLE_PLUGIN_AUTOLOAD", "1")
    pytester.makepyfile(ONE_POSTGRES_CASE)
    result = pytester.runpytest_inprocess("-p", "tests.conftest", "-p", "no:cacheprovider", "-rs")
    output = result.stdout.str()
    if required is None:
        assert result.ret == 0, output
        result.assert_outcomes(passed=1, skipped=1)
        assert "no Postgres here: no Postgres server binaries" in output
    else:
        assert result.ret == 1, output
        result.assert_outcomes(passed=1, errors=1)
        assert "Postgres is required here" in output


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
