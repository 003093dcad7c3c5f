"""Alembic environment: run by server.schema (and by `alembic` with alembic.ini).

Notes for writing migrations here:
- SQLite alters tables in batch mode (`with op.batch_alter_table(...)`), which copies
  the table; `render_as_batch=True` makes autogenerate write that form.
- Foreign keys are OFF while migrating (server.db.make_engine(foreign_keys=False)), so
  a batch copy of a referenced table does not cascade into its children;
  `PRAGMA foreign_key_check` runs before the commit instead.
- Postgres runs the same scripts (batch mode becomes plain ALTER TABLE there); DDL is
  transactional on both, and on Postgres an advisory lock serialises servers that
  migrate at the same time.
"""

from __future__ import annotations

from alembic import context
from sqlalchemy import text

from server.db import BEGIN_MODE_OPTION, make_engine
from server.store.tables import Base

config = context.config
MIGRATION_LOCK_KEY = 0x70616E6472  # "pandr"
target_metadata = Base.metadata


def database_url() -> str:
    url = config.attributes.get("database_url") or config.get_main_option("sqlalchemy.url")
    if url:
        return url
    from server.settings import Settings

    return Settings().resolved_database_url


def run_migrations_offline() -> None:
    context.configure(
        url=database_url(),
        target_metadata=target_metadata,
        literal_binds=True,
        render_as_batch=True,
    )
    with context.begin_transaction():
        context.run_migrations()


def run_migrations_online() -> None:
    connection = config.attributes.get("connection")
    if connection is not None:
        _migrate(connection)
        return
    engine = make_engine(database_url(), foreign_keys=False)
    try:
        with engine.connect() as connection:
            _migrate(connection.execution_options(**{BEGIN_MODE_OPTION: "IMMEDIATE"}))
    finally:
        engine.dispose()


def _migrate(connection) -> None:
    # transactional_ddl: server.db emits BEGIN itself, so SQLite DDL is transactional and
    # all pending migrations plus the foreign key check commit or roll back together.
    context.configure(
        connection=connection,
        target_metadata=target_metadata,
        render_as_batch=True,
        transactional_ddl=True,
        transaction_per_migration=False,
    )
    with context.begin_transaction():
        if connection.dialect.name == "postgresql":
            # replicas starting together: one migrates, the others wait here, then find
            # the schema at head (the lock ends with the transaction)
            connection.execute(
                text("SELECT pg_advisory_xact_lock(:key)"), {"key": MIGRATION_LOCK_KEY}
            )
        context.run_migrations()
        if connection.dialect.name == "sqlite":
            problems = connection.execute(text("PRAGMA foreign_key_check")).fetchall()
            if problems:
                raise RuntimeError(f"migration broke foreign keys: {problems[:5]}")


if context.is_offline_mode():
    run_migrations_offline()
else:
    run_migrations_online()
