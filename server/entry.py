"""The `server` console script: without the [server] extra it says so in one line (exit 6,
as the client's missing-extra code), instead of an ImportError's traceback."""

from __future__ import annotations

import importlib.util
import sys
from typing import NoReturn

# What `pip install 'pandr[server]'` adds and server.cli needs before any command runs.
SERVER_PACKAGES = (
    "fastapi",
    "uvicorn",
    "sqlalchemy",
    "alembic",
    "pydantic_settings",
    "torch",
    "psycopg",
    "prometheus_client",
)
EXIT_MISSING_EXTRA = 6


def main() -> None:
    # torch loads with the first model, not at start-up, so it is looked for (not
    # imported) first; `serve` imports the app (FastAPI) only when it runs, so the whole
    # call is guarded, not just this import.
    for package in SERVER_PACKAGES:
        if not _installed(package):
            _missing_extra(package)
    try:
        from server.cli import app

        app()
    except ModuleNotFoundError as error:
        package = (error.name or "").partition(".")[0]
        if package not in SERVER_PACKAGES:
            raise
        _missing_extra(package)


def _installed(package: str) -> bool:
    if package in sys.modules:  # None there: an import that failed, or was blocked
        return sys.modules[package] is not None
    return importlib.util.find_spec(package) is not None


def _missing_extra(package: str) -> NoReturn:
    print(
        f"server: needs the [server] extra ({package} is not installed): "
        "pip install 'pandr[server]'",
        file=sys.stderr,
    )
    raise SystemExit(EXIT_MISSING_EXTRA) from None
