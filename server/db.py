"""The database engine (SQLite pragmas, explicit BEGIN; or Postgres), sessions, the session
dependency.

Two backends: SQLite (the embedded default, one server process) and Postgres through
psycopg 3 (several server processes on one database: docs/operations.md, "The store").

pysqlite's own transaction handling is switched off and SQLAlchemy emits BEGIN itself
(the SQLAlchemy SQLite docs' recipe), which makes DDL transactional and lets writers
start with BEGIN IMMEDIATE: a writer then waits on the busy timeout for the write lock
up front instead of failing with "database is locked" when a read transaction tries
to upgrade.
"""

from __future__ import annotations

import sqlite3
import time
from collections.abc import Iterator
from typing import Any

import pydantic_core
from fastapi import Request
from sqlalchemy import Engine, create_engine, event
from sqlalchemy.orm import Session, sessionmaker

BUSY_TIMEOUT_S = 30.0
BEGIN_MODE_OPTION = "pandr_begin_mode"
_BEGIN_MODES = ("DEFERRED", "IMMEDIATE", "EXCLUSIVE")
_POSTGRES_SCHEMES = ("postgresql://", "postgres://")
PG_POOL_SIZE = 8
PG_MAX_OVERFLOW = 16


def json_text(value: Any) -> str:
    """The JSON columns' encoder: pydantic-core's, about 8x json.dumps on the float lists
    those columns hold (candidates, embeddings, losses). json.loads reads back the same
    values, NaN and Infinity included (written as Python's json writes them)."""
    return pydantic_core.to_json(value).decode()


def json_text_strict(value: Any) -> str:
    """Postgres' encoder: its `json` type refuses NaN and Infinity (they are not JSON), so
    they are written as null. They reach JSON columns only from training (an undefined
    metric or a diverged loss); requests with them are refused before any write."""
    return pydantic_core.to_json(value, inf_nan_mode="null").decode()


def normalise_url(url: str) -> str:
    """`postgresql://` and `postgres://` mean psycopg 3 (SQLAlchemy's default would be
    psycopg2, which pandr does not install); other URLs pass unchanged."""
    for scheme in _POSTGRES_SCHEMES:
        if url.startswith(scheme):
            return "postgresql+psycopg://" + url[len(scheme) :]
    return url


def is_postgres(engine: Engine) -> bool:
    return engine.dialect.name == "postgresql"


def make_engine(url: str, *, foreign_keys: bool = True) -> Engine:
    """An engine for `url`; SQLite gets WAL, a busy timeout, synchronous=NORMAL and FKs.

    Migrations pass foreign_keys=False: batch mode rebuilds tables, and dropping a
    referenced table with foreign keys on would cascade into its children.
    """
    url = normalise_url(url)
    if not url.startswith("sqlite"):
        return create_engine(
            url,
            pool_pre_ping=True,
            json_serializer=json_text_strict,
            pool_size=PG_POOL_SIZE,
            max_overflow=PG_MAX_OVERFLOW,
        )
    engine = create_engine(
        url,
        json_serializer=json_text,
        connect_args={"check_same_thread": False, "timeout": BUSY_TIMEOUT_S},
        pool_size=8,
        max_overflow=32,
    )
    _install_sqlite_hooks(engine, foreign_keys)
    return engine


def _install_sqlite_hooks(engine: Engine, foreign_keys: bool) -> None:
    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_connection, _record) -> None:
        dbapi_connection.isolation_level = None  # SQLAlchemy emits BEGIN (see _on_begin)
        cursor = dbapi_connection.cursor()
        _use_wal(cursor)
        cursor.execute(f"PRAGMA busy_timeout={int(BUSY_TIMEOUT_S * 1000)}")
        cursor.execute("PRAGMA synchronous=NORMAL")
        cursor.execute(f"PRAGMA foreign_keys={'ON' if foreign_keys else 'OFF'}")
        cursor.close()

    @event.listens_for(engine, "begin")
    def _on_begin(connection) -> None:
        mode = connection.get_execution_options().get(BEGIN_MODE_OPTION, "DEFERRED")
        if mode not in _BEGIN_MODES:
            raise ValueError(f"{BEGIN_MODE_OPTION}: {mode!r} is not one of {_BEGIN_MODES}")
        connection.exec_driver_sql(f"BEGIN {mode}")


def _use_wal(cursor: sqlite3.Cursor) -> None:
    """Switch the file to WAL (it stays so), retrying "database is locked" until
    BUSY_TIMEOUT_S: the switch reads, then needs the write lock, and where another
    connection holds that lock in rollback-journal mode (a fresh file that several
    processes open at once) SQLite answers at once instead of waiting on the busy
    timeout, as waiting could deadlock."""
    deadline = time.monotonic() + BUSY_TIMEOUT_S
    while True:
        try:
            cursor.execute("PRAGMA journal_mode=WAL")
            return
        except sqlite3.OperationalError as error:
            if "locked" not in str(error) or time.monotonic() > deadline:
                raise
            time.sleep(0.02)


def make_sessionmaker(engine: Engine) -> sessionmaker[Session]:
    return sessionmaker(engine, expire_on_commit=False)


def begin_write(session: Session) -> None:
    """Start the session's transaction as a writer (BEGIN IMMEDIATE on SQLite; on Postgres,
    whose writers lock rows, not the database, a plain transaction).

    Call it before the first statement: a transaction that has already read cannot
    be turned into an immediate one.
    """
    if session.in_transaction():
        raise RuntimeError("begin_write: the session already has a transaction open")
    session.connection(execution_options={BEGIN_MODE_OPTION: "IMMEDIATE"})


def get_session(request: Request) -> Iterator[Session]:
    """FastAPI dependency: one session per request, closed (rolled back) afterwards."""
    with request.app.state.sessionmaker() as session:
        yield session
