"""Migrations: up, down, up again; the models match them; a newer schema is refused."""

from __future__ import annotations

import os
import sqlite3
import threading
from pathlib import Path

import pytest
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from click.testing import Result
from typer.testing import CliRunner

from server.cli import app as server_app
from server.db import make_engine
from server.schema import (
    SchemaTooNewError,
    downgrade,
    head_revision,
    schema_status,
    upgrade,
)
from server.settings import DATABASE_FILENAME
from server.store.tables import Base
from tests.server.store_helpers import tables

STORE_TABLES = {"datasets", "policies", "episodes"}


def test_upgrade_downgrade_upgrade(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'store.sqlite3'}"
    assert upgrade(url).at_head
    assert STORE_TABLES <= tables(url)
    status = downgrade(url, "base")
    assert status.current is None
    assert tables(url) & STORE_TABLES == set()
    again = upgrade(url)
    assert again.current == head_revision() and again.at_head
    assert STORE_TABLES <= tables(url)


def test_models_match_the_migrations(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'store.sqlite3'}"
    upgrade(url)
    engine = make_engine(url)
    try:
        with engine.connect() as connection:
            differences = compare_metadata(MigrationContext.configure(connection), Base.metadata)
    finally:
        engine.dispose()
    assert differences == [], (
        "the ORM models and migrations/ disagree: add a migration "
        "(`.venv/bin/alembic revision --autogenerate -m ...` from the repo root, then review it)"
    )


def test_database_is_in_wal_mode_with_foreign_keys(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'store.sqlite3'}"
    upgrade(url)
    engine = make_engine(url)
    try:
        with engine.connect() as connection:
            assert connection.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
            assert connection.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
            assert connection.exec_driver_sql("PRAGMA busy_timeout").scalar() >= 1000
    finally:
        engine.dispose()


def test_the_switch_to_wal_waits_for_a_writer_in_rollback_mode(tmp_path: Path) -> None:
    """A fresh file another process is writing in rollback-journal mode (as when several
    servers start on it at once): SQLite refuses the switch at once, without its busy
    timeout (waiting could deadlock); the engine retries it until the writer is done."""
    path = tmp_path / "store.sqlite3"
    writer = sqlite3.connect(path, isolation_level=None, check_same_thread=False)
    writer.execute("CREATE TABLE t (x)")
    writer.execute("BEGIN IMMEDIATE")
    writer.execute("INSERT INTO t VALUES (1)")
    done = threading.Timer(0.3, writer.execute, ("COMMIT",))
    done.start()
    engine = make_engine(f"sqlite:///{path}")
    try:
        with engine.connect() as connection:
            assert connection.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
            assert connection.exec_driver_sql("SELECT count(*) FROM t").scalar() == 1
    finally:
        done.join()
        writer.close()
        engine.dispose()


def stamp_future_revision(path: Path) -> None:
    with sqlite3.connect(path) as connection:
        connection.execute("UPDATE alembic_version SET version_num = 'ffff_from_the_future'")


def test_newer_schema_is_refused_in_code(tmp_path: Path) -> None:
    path = tmp_path / "store.sqlite3"
    upgrade(f"sqlite:///{path}")
    stamp_future_revision(path)
    with pytest.raises(SchemaTooNewError, match="ffff_from_the_future.*newer pandr"):
        upgrade(f"sqlite:///{path}")
    engine = make_engine(f"sqlite:///{path}")
    try:
        with pytest.raises(SchemaTooNewError):
            schema_status(engine)
    finally:
        engine.dispose()


def server_command(*args: str, **env: str | None) -> Result:
    """`server ARGS` in this process with PANDR_* from `env` only (others unset)."""
    unset: dict[str, str | None] = {key: None for key in os.environ if key.startswith("PANDR_")}
    return CliRunner().invoke(server_app, list(args), env={**unset, **env})


@pytest.mark.parametrize("command", [["migrate"], ["serve", "--port", "1"]])
def test_server_commands_refuse_a_newer_schema(tmp_path: Path, command: list[str]) -> None:
    data_dir = tmp_path / "data"
    data_dir.mkdir()
    upgrade(f"sqlite:///{data_dir / DATABASE_FILENAME}")
    stamp_future_revision(data_dir / DATABASE_FILENAME)
    result = server_command(*command, PANDR_DATA_DIR=str(data_dir))
    assert result.exit_code == 3
    assert "refusing to start" in result.stderr
    assert "ffff_from_the_future" in result.stderr and "newer pandr" in result.stderr


def test_migrate_command_creates_the_schema(tmp_path: Path) -> None:
    data_dir = tmp_path / "fresh"
    result = server_command("migrate", PANDR_DATA_DIR=str(data_dir))
    assert result.exit_code == 0, result.stderr
    assert STORE_TABLES <= tables(f"sqlite:///{data_dir / DATABASE_FILENAME}")


def test_database_url_overrides_the_data_dir(tmp_path: Path) -> None:
    data_dir, elsewhere = tmp_path / "data", tmp_path / "elsewhere.sqlite3"
    result = server_command(
        "migrate", PANDR_DATA_DIR=str(data_dir), PANDR_DATABASE_URL=f"sqlite:///{elsewhere}"
    )
    assert result.exit_code == 0, result.stderr
    assert STORE_TABLES <= tables(f"sqlite:///{elsewhere}")
    assert not (data_dir / DATABASE_FILENAME).exists()
