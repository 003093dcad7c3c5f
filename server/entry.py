"""The `server` console script: without the [server] extra it says so in one line (exit 6,
as the client's missing-extra code), instead of an ImportError's traceback."""

from __future__ import annotations

import sys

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
    # `serve` imports the app (FastAPI, torch) only when it runs, so the whole call is
    # guarded, not just this import.
    try:
        from server.cli import app

        app()
    except ModuleNotFoundError as error:
        package = (error.name or "").partition(".")[0]
        if package not in SERVER_PACKAGES:
            raise
        print(
            f"server: needs the [server] extra ({package} is not installed): "
            "pip install 'pandr[server]'",
            file=sys.stderr,
        )
        raise SystemExit(EXIT_MISSING_EXTRA) from None
