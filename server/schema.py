"""Apply and check the Alembic migrations in migrations/ from code (no alembic.ini)."""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass
from pathlib import Path

from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import Engine

from server.db import BEGIN_MODE_OPTION, make_engine


class SchemaTooNewError(RuntimeError):
    """The database was migrated by newer code than this."""


@dataclass(frozen=True)
class SchemaStatus:
    current: str | None
    head: str

    @property
    def at_head(self) -> bool:
        return self.current == self.head


def script_location() -> Path:
    """migrations/ next to the packages (a checkout), else the installed `migrations`."""
    beside = Path(__file__).resolve().parents[1] / "migrations"
    if (beside / "env.py").is_file():
        return beside
    spec = importlib.util.find_spec("migrations")
    if spec is not None and spec.origin is not None:
        installed = Path(spec.origin).parent
        if (installed / "env.py").is_file():
            return installed
    raise FileNotFoundError("migrations: cannot find the Alembic scripts (migrations/env.py)")


def alembic_config(database_url: str) -> Config:
    config = Config()
    config.set_main_option("script_location", str(script_location()))
    config.attributes["database_url"] = database_url
    return config


def script_directory() -> ScriptDirectory:
    return ScriptDirectory(str(script_location()))


def head_revision(scripts: ScriptDirectory | None = None) -> str:
    head = (scripts or script_directory()).get_current_head()
    if head is None:
        raise RuntimeError("migrations: the script directory holds no revision")
    return head


def schema_status(engine: Engine, scripts: ScriptDirectory | None = None) -> SchemaStatus:
    """The database's revision against the code's head; raises if the database is newer."""
    scripts = scripts or script_directory()
    with engine.connect() as connection:
        current = MigrationContext.configure(connection).get_current_revision()
    head = head_revision(scripts)
    if current is not None and current not in {r.revision for r in scripts.walk_revisions()}:
        url = engine.url.render_as_string(hide_password=True)
        raise SchemaTooNewError(
            f"the database {url} has schema revision {current!r}, which this server does "
            f"not know (its newest is {head!r}): it was migrated by a newer pandr. "
            "Upgrade pandr, or point PANDR_DATA_DIR / PANDR_DATABASE_URL at another database."
        )
    return SchemaStatus(current=current, head=head)


def upgrade(database_url: str, revision: str = "head") -> SchemaStatus:
    """Check, then migrate up to `revision`; refuses a database newer than the code."""
    return _run(database_url, lambda config: command.upgrade(config, revision))


def downgrade(database_url: str, revision: str) -> SchemaStatus:
    return _run(database_url, lambda config: command.downgrade(config, revision))


def _run(database_url: str, action) -> SchemaStatus:
    engine = make_engine(database_url, foreign_keys=False)
    try:
        schema_status(engine)
        config = alembic_config(database_url)
        with engine.connect() as connection:
            config.attributes["connection"] = connection.execution_options(
                **{BEGIN_MODE_OPTION: "IMMEDIATE"}
            )
            action(config)
        return schema_status(engine)
    finally:
        engine.dispose()
