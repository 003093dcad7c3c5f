"""What only the tests add to the throwaway Postgres cluster (benchmarks/postgres.py,
shared with the benchmarks): whether a missing Postgres fails or skips
(`postgres_required`, `skip_or_fail`) and `check_integrity`.
"""

from __future__ import annotations

import os
from typing import NoReturn

import pytest

from benchmarks.postgres import PostgresCluster, PostgresUnavailable

REQUIRE_ENV = "PANDR_REQUIRE_POSTGRES"


def postgres_required() -> bool:
    """CI (`CI` set) or PANDR_REQUIRE_POSTGRES=1: a missing Postgres fails, not skips."""
    return os.environ.get(REQUIRE_ENV, "") not in ("", "0") or bool(os.environ.get("CI"))


def skip_or_fail(error: PostgresUnavailable) -> NoReturn:
    """No Postgres here: the test fails where it is required, else skips with the reason."""
    if postgres_required():
        pytest.fail(f"Postgres is required here (CI or {REQUIRE_ENV}=1): {error}")
    pytest.skip(f"no Postgres here: {error}")


def database_name(url: str) -> str:
    return url.rsplit("/", 1)[1]


def check_integrity(cluster: PostgresCluster, url: str) -> None:
    """amcheck's B-tree checks on every index (heap included), and no row whose foreign
    key points nowhere: Postgres' counterpart of `PRAGMA integrity_check` + foreign_key_check."""
    with cluster.admin(database_name(url)) as connection:
        connection.execute("CREATE EXTENSION IF NOT EXISTS amcheck")
        indexes = connection.execute(
            "SELECT c.oid::regclass::text FROM pg_index i JOIN pg_class c ON c.oid = i.indexrelid "
            "JOIN pg_am a ON a.oid = c.relam JOIN pg_namespace n ON n.oid = c.relnamespace "
            "WHERE a.amname = 'btree' AND n.nspname = 'public'"
        ).fetchall()
        for (index,) in indexes:
            connection.execute("SELECT bt_index_check(%s::regclass, true)", (index,))
        orphans = connection.execute(
            "SELECT (SELECT count(*) FROM episodes e LEFT JOIN datasets d ON d.id = e.dataset_id"
            " WHERE d.id IS NULL) + (SELECT count(*) FROM episodes e LEFT JOIN policies p"
            " ON p.id = e.policy_id WHERE e.policy_id IS NOT NULL AND p.id IS NULL)"
        ).fetchone()[0]
        assert indexes and orphans == 0, (indexes, orphans)
