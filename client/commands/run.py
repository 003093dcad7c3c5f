"""`client run`: adapt to a (new) variant with a trained model and act with the result."""

from __future__ import annotations

import json

import typer
from rich.console import Console
from rich.table import Table

from client.adaptation import RunOptions, run
from client.api import ApiError, PandrClient
from client.settings import server_option


def _parse_params(pairs: list[str]) -> dict[str, float]:
    params: dict[str, float] = {}
    for pair in pairs:
        name, sep, value = pair.partition("=")
        if not sep:
            raise typer.BadParameter(f"{pair!r}: expected NAME=VALUE", param_hint="--param")
        try:
            params[name.strip()] = float(value)
        except ValueError:
            raise typer.BadParameter(f"{name}: {value!r} is not a number",
                                     param_hint="--param") from None
    return params


def run_command(
    domain: str = typer.Option(..., help="The domain, e.g. swimmer-fluid."),
    variant: int | None = typer.Option(None, help="A variant id of the domain's grid."),
    param: list[str] = typer.Option([], "--param", help="NAME=VALUE physical parameter "
                                    "(repeatable), for a variant off the grid."),
    model: int | None = typer.Option(None, help="Model id (default: newest for the domain)."),
    select: str = typer.Option("predicted", help="predicted (zero-shot: best by V) or online "
                               "(roll out the recorded candidates, keep the best)."),
    episodes: int = typer.Option(5, min=1, help="Evaluation episodes."),
    steps: int | None = typer.Option(None, min=0, help="Gradient-ascent steps (default: the "
                                     "model's)."),
    starts: int = typer.Option(16, min=1, help="Gradient-ascent starting points."),
    record_every: int = typer.Option(10, min=1, help="Record a candidate every N GA steps."),
    init: str = typer.Option("policies", help="GA starting points: policies (the training "
                             "collectors' z_pi) or random."),
    seed: int = typer.Option(0, min=0, help="Seed of the probe, the starts and the episodes."),
    baselines: bool = typer.Option(False, help="Also roll out every training collector: the "
                                   "blind and the perfect pick among them."),
    server: str = server_option(),
    as_json: bool = typer.Option(False, "--json", help="Print the report as JSON."),
) -> None:
    """Probe the variant for 50 steps, infer z_e, adapt z_pi, act with the decoded policy."""
    if variant is not None and param:
        raise typer.BadParameter("give --variant or --param, not both", param_hint="--param")
    options = RunOptions(episodes=episodes, select=select, ga_steps=steps, starts=starts,
                         record_every=record_every, init=init, seed=seed,
                         baselines=baselines)
    with PandrClient(server) as api:
        try:
            report = run(api, domain, variant, _parse_params(param), model, options)
        except (ValueError, LookupError, ApiError) as error:
            typer.echo(f"run: {error}", err=True)
            raise typer.Exit(1) from error
    if as_json:
        keys = ("domain", "variant", "params", "model", "probe_return", "adapted_return",
                "selection", "extra_episodes", "adaptation", "predicted_value", "probe_policy",
                "probe_returns", "adapted_returns", "nearest", "chosen_step", "acted_with",
                "acting_policy", "ranked_policy", "predicted_std", "gain_confident", "baselines")
        typer.echo(json.dumps({k: report.to_json()[k] for k in keys}))
        return
    table = Table(title=f"{domain} variant {variant if variant is not None else report.params}")
    for column in ("model", "probe collector", "probe return", "adapted return", "selection",
                   "acted with", "extra episodes"):
        table.add_column(column)
    acted = report.acted_with if report.acting_policy is None else \
        f"collector {report.acting_policy}"
    table.add_row(str(report.model), str(report.probe_policy), f"{report.probe_return:.3f}",
                  f"{report.adapted_return:.3f}", report.selection, acted,
                  str(report.extra_episodes))
    Console().print(table)
