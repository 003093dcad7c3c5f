"""The `client` command line: one Typer app, one module per command under client/commands."""

from __future__ import annotations

import typer

from client.commands import collect, domains, run, train, tune

app = typer.Typer(help="pandr client: drive the environments, talk to a pandr server over HTTP.",
                  no_args_is_help=True, add_completion=False)


@app.callback()
def main() -> None:
    """pandr client."""


app.command("domains")(domains.domains)
app.command("collect")(collect.collect)
app.command("train")(train.train)
app.command("run")(run.run_command)
app.command("tune")(tune.tune)
# Further commands (collect, train, run, bench) register here, one line each.


if __name__ == "__main__":
    app()
