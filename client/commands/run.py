"""`client run`: adapt to a (new) variant with a trained model and act with the result."""

from __future__ import annotations

import json
from typing import TYPE_CHECKING

import typer

from client.errors import Rejected, UsageError, cli_errors
from client.settings import choices, connect, json_option, server_option, token_option
from shared.choices import ACTS, ADAPT_INITS, SELECTIONS
from shared.domains import DOMAINS

if TYPE_CHECKING:  # choices() builds these Enums at run time; the checker sees Enums
    from enum import Enum as Act
    from enum import Enum as Domain
    from enum import Enum as Init
    from enum import Enum as Selection

    from client.adaptation import RunReport
else:
    Domain = choices("Domain", list(DOMAINS))
    Selection = choices("Selection", SELECTIONS)
    Init = choices("Init", ADAPT_INITS)
    Act = choices("Act", ACTS)
REPORT_KEYS = (
    "domain",
    "variant",
    "params",
    "model",
    "probe_return",
    "adapted_return",
    "selection",
    "extra_episodes",
    "adaptation",
    "predicted_value",
    "probe_policy",
    "probe_returns",
    "adapted_returns",
    "nearest",
    "chosen_step",
    "acted_with",
    "acting_policy",
    "ranked_policy",
    "predicted_std",
    "gain_confident",
    "incumbent",
    "baselines",
    "switch_shares",
    "mixture",
    "verification",
)


def _parse_params(pairs: list[str]) -> dict[str, float]:
    params: dict[str, float] = {}
    for pair in pairs:
        name, sep, value = pair.partition("=")
        if not sep:
            raise UsageError(f"--param: {pair!r}: expected NAME=VALUE")
        try:
            params[name.strip()] = float(value)
        except ValueError:
            raise UsageError(f"--param: {name}: {value!r} is not a number") from None
    return params


@cli_errors("run")
def run_command(
    domain: Domain = typer.Option(..., help="The domain."),
    variant: int | None = typer.Option(None, help="A variant id of the domain's grid."),
    param: list[str] = typer.Option(
        [],
        "--param",
        help="NAME=VALUE physical parameter (repeatable), for a variant off the grid.",
    ),
    model: int | None = typer.Option(None, help="Model id (default: newest for the domain)."),
    select: Selection = typer.Option(
        "predicted",
        help="predicted (zero-shot: best by V) "
        "or online (roll out the recorded candidates, keep "
        "the best).",
    ),
    episodes: int = typer.Option(5, min=1, help="Evaluation episodes."),
    steps: int | None = typer.Option(
        None, min=0, help="Gradient-ascent steps (default: the model's)."
    ),
    starts: int = typer.Option(16, min=1, help="Gradient-ascent starting points."),
    record_every: int = typer.Option(10, min=1, help="Record a candidate every N GA steps."),
    init: Init = typer.Option(
        "policies",
        help="GA starting points: policies (the training collectors' z_pi) or random.",
    ),
    seed: int = typer.Option(0, min=0, help="Seed of the probe, the starts and the episodes."),
    baselines: bool = typer.Option(
        False,
        help="Also roll out every training collector: the blind and the perfect pick among them.",
    ),
    act: Act | None = typer.Option(
        None,
        help="decoded (the adapted z_pi through the "
        "decoder), switching (at every state the best by V of "
        "the V-ranked collectors), mixture (ascent over the weights of the V-ranked "
        "collectors, acting with their weighted mean action) or probe; default: the "
        "model's tuned rule.",
    ),
    pool: int | None = typer.Option(
        None, min=1, help="Collectors switched or mixed among (default: the model's)."
    ),
    keep_incumbent: bool = typer.Option(
        True,
        "--keep-incumbent/--always-switch",
        help="Keep the probe collector unless the model predicts switching to beat it with "
        "confidence (the incumbent rule), or always act with what the model picks.",
    ),
    verify: int = typer.Option(
        0,
        min=0,
        max=100,
        help="Check by rollouts: where the model would switch away from the probe collector, "
        "roll out both for this many episodes and switch only if the choice measured higher "
        "(2 x N extra episodes; 0: no check).",
    ),
    server: str = server_option(),
    token: str | None = token_option(),
    as_json: bool = json_option("the report"),
) -> None:
    """Probe the variant for 50 steps, infer z_e, adapt z_pi, act with the decoded policy (or
    with the V-ranked collector's own policy where the gain is not predicted with confidence),
    or, for models tuned to switch, with the best by V at every state of the V-ranked
    collectors' own policies, or, for models tuned to mix, with the weighted mean action of
    the collectors the mixture ascent chose."""
    from client.adaptation import RunOptions, run
    from shared.domains import variant_params

    domain_name = domain.value
    if variant is not None and param:
        raise UsageError("--param: give --variant or --param, not both")
    params = _parse_params(param)
    try:
        variant_params(domain_name, variant, **params)
    except ValueError as error:
        raise UsageError(f"--variant/--param: {error}") from None
    options = RunOptions(
        episodes=episodes,
        select=select.value,
        ga_steps=steps,
        starts=starts,
        record_every=record_every,
        init=init.value,
        seed=seed,
        baselines=baselines,
        act=None if act is None else act.value,
        pool=pool,
        keep_incumbent=keep_incumbent,
        verify_episodes=verify,
    )
    with connect(server, token) as api:
        try:
            report = run(api, domain_name, variant, params, model, options)
        except (ValueError, LookupError) as error:
            raise Rejected(str(error)) from error
    if as_json:
        typer.echo(json.dumps({k: report.to_json()[k] for k in REPORT_KEYS}))
        return
    _print_table(report, domain_name, variant)


def _print_table(report: RunReport, domain: str, variant: int | None) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"{domain} variant {variant if variant is not None else report.params}")
    for column in (
        "model",
        "probe collector",
        "probe return",
        "adapted return",
        "selection",
        "acted with",
        "extra episodes",
    ):
        table.add_column(column)
    acted = (
        report.acted_with if report.acting_policy is None else f"collector {report.acting_policy}"
    )
    table.add_row(
        str(report.model),
        str(report.probe_policy),
        f"{report.probe_return:.3f}",
        f"{report.adapted_return:.3f}",
        report.selection,
        acted,
        str(report.extra_episodes),
    )
    Console().print(table)
