"""The `client` command line: one Typer app, one module per command under client/commands.

Importing this module stays light (no httpx, numpy beyond what shared.domains needs, no
torch): each command imports what it needs when it runs (tests/client/test_cli_imports.py).
"""

from __future__ import annotations

import importlib
import logging
import sys
from importlib.metadata import PackageNotFoundError, version
from typing import Any

import typer
from typer.core import TyperGroup

from client.commands import collect, domains, exchange, resources, run, train, tune
from client.errors import EXIT_INTERRUPTED, EXIT_USAGE, exit_code_help, set_debug

# Typer >= 0.17 carries its own copy of click: take the exception classes it raises.
click = importlib.import_module(typer.BadParameter.__module__)


class OneLineErrors(TyperGroup):
    """Usage errors as one line (`client run: --domain: 'nope' is not one of ...`), not a
    box; Ctrl-C as exit 130."""

    def main(
        self,
        args: Any = None,
        prog_name: str | None = None,
        complete_var: str | None = None,
        standalone_mode: bool = True,
        windows_expand_args: bool = True,
        **extra: Any,
    ) -> Any:
        passed = {"windows_expand_args": windows_expand_args, **extra}
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, False, **passed)
        try:
            code = super().main(args, prog_name, complete_var, False, **passed)
        except click.NoArgsIsHelpError as error:
            error.show()
            sys.exit(error.exit_code)
        except click.UsageError as error:
            where = error.ctx.command_path if error.ctx else "client"
            hint = f" (see '{where} --help')"
            message = error.format_message().replace("Value error, ", "")
            typer.echo(f"{where}: {message}{hint}", err=True)
            sys.exit(EXIT_USAGE)
        except click.ClickException as error:
            error.show()
            sys.exit(error.exit_code)
        except (typer.Abort, KeyboardInterrupt):
            typer.echo("interrupted", err=True)
            sys.exit(EXIT_INTERRUPTED)
        sys.exit(code or 0)


app = typer.Typer(
    cls=OneLineErrors,
    no_args_is_help=True,
    add_completion=False,
    help="pandr client: drive the environments, talk to a pandr server over "
    "HTTP.\n\nEvery command that talks to the server takes --server "
    "(PANDR_SERVER) and --token (PANDR_TOKEN).",
    epilog=exit_code_help(),
)


def _version(value: bool) -> None:
    if value:
        try:
            typer.echo(f"pandr {version('pandr')}")
        except PackageNotFoundError:
            typer.echo("pandr (not installed)")
        raise typer.Exit()


@app.callback()
def main(
    debug: bool = typer.Option(
        False,
        "--debug",
        envvar="PANDR_DEBUG",
        help="Show the traceback of a failure (also PANDR_DEBUG=1).",
    ),
    _: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version and exit."
    ),
) -> None:
    """pandr client."""
    set_debug(debug)
    if not debug:
        # stamina logs each retry as a WARNING; the CLI stays one line per failure.
        logging.getLogger("stamina").addHandler(logging.NullHandler())
        logging.getLogger("stamina").propagate = False


app.command("domains")(domains.domains)
app.command("collect")(collect.collect)
app.command("train")(train.train)
app.command("run")(run.run_command)
app.command("tune")(tune.tune)
app.command("datasets")(resources.datasets)
app.command("models")(resources.models)
app.command("jobs")(resources.jobs)
app.command("adaptations")(resources.adaptations)
app.command("export")(exchange.export)
app.command("import")(exchange.import_dataset)


if __name__ == "__main__":
    app()
