"""The `server` command line: `server serve` and `server migrate`."""

from __future__ import annotations

import typer
import uvicorn

from server.schema import SchemaTooNewError, upgrade
from server.settings import Settings

app = typer.Typer(
    help="pandr server: the offline experience store and training service.",
    no_args_is_help=True,
    add_completion=False,
)


@app.callback()
def main() -> None:
    """pandr server (settings from PANDR_* environment variables)."""


def _migrate_or_exit(settings: Settings) -> None:
    settings.ensure_dirs()
    try:
        status = upgrade(settings.resolved_database_url)
    except SchemaTooNewError as error:
        typer.echo(f"pandr server: refusing to start: {error}", err=True)
        raise typer.Exit(code=3) from None
    typer.echo(f"pandr server: database schema at {status.current} (head {status.head})", err=True)


@app.command()
def serve(
    host: str = typer.Option("127.0.0.1", help="Address to listen on."),
    port: int = typer.Option(8000, help="Port to listen on."),
    log_level: str = typer.Option("info", help="uvicorn log level."),
    access_log: bool = typer.Option(True, help="Log every request."),
    ray_address: str | None = typer.Option(
        None,
        help="Run training jobs as Ray tasks on this cluster (PANDR_RAY_ADDRESS; needs the "
        "[ray] extra). Default: local worker processes.",
    ),
) -> None:
    """Apply pending migrations, then serve the API."""
    from server.app import create_app
    from server.entry import EXIT_MISSING_EXTRA
    from server.services.jobs import RayNotInstalled

    settings = Settings()
    if ray_address:
        settings = settings.model_copy(update={"ray_address": ray_address})
    try:
        api = create_app(settings)
    except RayNotInstalled as error:
        typer.echo(f"server: {error}", err=True)
        raise typer.Exit(code=EXIT_MISSING_EXTRA) from None
    _migrate_or_exit(settings)
    uvicorn.run(api, host=host, port=port, log_level=log_level, access_log=access_log)


@app.command()
def migrate() -> None:
    """Apply pending migrations and exit."""
    _migrate_or_exit(Settings())


if __name__ == "__main__":
    app()
