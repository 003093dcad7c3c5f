"""Statements run straight on a pooled DBAPI connection: the adaptation service's hot path.

SQLAlchemy still compiles each statement (once, for the engine's dialect) and the
columns' own types still encode and decode the values (JSON, UTCDateTime), so a row
written here reads back through the ORM exactly as if the ORM had written it. What is
skipped is the per-call machinery: connection and transaction objects, the execution
context, result objects and events. SQLite's own part of the Adaptation write is about
20 us; measured inside the server, right after a gradient ascent has pushed the Python
code out of the CPU caches, the service's time around the ascent (model lookup, write,
answer) was 1.2-1.5 ms at p50 through an ORM session or a Core connection and 0.6-0.7 ms
this way (docs/api.md, "Serving latency").
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from typing import Any, cast

from sqlalchemy import Column, Engine
from sqlalchemy.engine.interfaces import DBAPIConnection, Dialect
from sqlalchemy.exc import DBAPIError
from sqlalchemy.sql.compiler import SQLCompiler
from sqlalchemy.sql.expression import ClauseElement


class DirectStatement:
    """`statement` compiled for `dialect`, binding each parameter through the type of the
    column it fills (`bind_types`) and decoding each result column by its type."""

    def __init__(
        self,
        statement: ClauseElement,
        dialect: Dialect,
        bind_types: Mapping[str, Column],
        results: Sequence[Column] = (),
        column_keys: Sequence[str] | None = None,
    ) -> None:
        # a statement (not a DDL element) compiles to an SQLCompiler
        compiled = cast(SQLCompiler, statement.compile(dialect=dialect, column_keys=column_keys))
        self.sql = compiled.string
        self.dialect = dialect
        self.names = list(compiled.positiontup or []) if compiled.positional else None
        # dialect_impl: the dialect's own variant of each type (psycopg's JSON, say, binds
        # through the engine's serializer, where the generic type would bind nothing)
        self._binders = {
            name: column.type.dialect_impl(dialect).bind_processor(dialect)
            for name, column in bind_types.items()
        }
        self._decoders = [
            column.type.dialect_impl(dialect).result_processor(dialect, None) for column in results
        ]

    def _parameters(self, values: Mapping[str, Any]) -> Sequence[Any] | dict[str, Any]:
        bound = {
            name: (binder(values[name]) if binder else values[name])
            for name, binder in self._binders.items()
        }
        return [bound[name] for name in self.names] if self.names is not None else bound

    def rows(self, connection: DBAPIConnection, values: Mapping[str, Any]) -> list[tuple]:
        """Execute on `connection` (no commit) and return the decoded rows."""
        parameters = self._parameters(values)
        cursor = connection.cursor()
        try:
            with _driver_errors(self.dialect, self.sql, parameters):
                cursor.execute(self.sql, parameters)
                fetched = cursor.fetchall() if cursor.description else []
        finally:
            cursor.close()
        return [
            tuple(
                decode(value) if decode else value
                for decode, value in zip(self._decoders, row, strict=True)
            )
            for row in fetched
        ]


@contextmanager
def pooled_connection(engine: Engine) -> Iterator[DBAPIConnection]:
    """A DBAPI connection from the engine's pool (its connect hooks applied: SQLite
    pragmas, autocommit mode), given back on exit with any open transaction rolled back."""
    connection = engine.raw_connection()
    try:
        yield connection
    finally:
        connection.close()


@contextmanager
def write_transaction(connection: DBAPIConnection, dialect: Dialect) -> Iterator[None]:
    """A write transaction around the block, committed at its end, rolled back if it
    raises. On SQLite, whose connections the engine runs in autocommit mode
    (server/db.py), it starts with BEGIN IMMEDIATE, so the writer waits for the lock up
    front; other drivers open a transaction on the first statement."""
    if dialect.name == "sqlite":
        with _driver_errors(dialect, "BEGIN IMMEDIATE"):
            connection.cursor().execute("BEGIN IMMEDIATE")
    try:
        yield
    except BaseException:
        connection.rollback()
        raise
    with _driver_errors(dialect, "COMMIT"):
        connection.commit()


@contextmanager
def _driver_errors(dialect: Dialect, sql: str, parameters: Any = ()) -> Iterator[None]:
    """Re-raise the driver's errors as SQLAlchemy's (OperationalError for a locked
    database, ...), which the API's error handlers answer."""
    try:
        yield
    except dialect.loaded_dbapi.Error as error:
        raise DBAPIError.instance(sql, parameters, error, dialect.loaded_dbapi.Error) from error
