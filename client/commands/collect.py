"""`client collect`: train the collectors of a domain and fill a dataset with their rollouts.

Needs the [collect] extra (torch, stable-baselines3); imported when the command runs.
"""

from __future__ import annotations

import importlib.util
import json
from types import ModuleType
from typing import TYPE_CHECKING

import typer

from client.collect.presets import PRESETS, get_preset
from client.errors import (
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    Failed,
    MissingExtra,
    UsageError,
    cli_errors,
)
from client.settings import choices, connect, json_option, server_option, token_option
from shared.domains import DOMAINS

if TYPE_CHECKING:
    from rich.console import Console

    from client.collect.runner import CollectionPlan, CollectReport

EXECUTORS = ("local", "ray")
"""client.collect.executors.make_executor's kinds (tests/client/test_cli.py checks)."""
if TYPE_CHECKING:  # choices() builds these Enums at run time; the checker sees Enums
    from enum import Enum as CollectPreset
    from enum import Enum as Domain
    from enum import Enum as ExecutorKind
else:
    Domain = choices("Domain", list(DOMAINS))
    CollectPreset = choices("CollectPreset", list(PRESETS))
    ExecutorKind = choices("ExecutorKind", EXECUTORS)
_EXTRAS = {"torch": "collect", "stable_baselines3": "collect", "ray": "ray"}


def _import_runner() -> ModuleType:
    # The driver itself imports no torch (its workers do): look for the training stack
    # first, so that a missing extra is named before anything runs.
    for module in ("torch", "stable_baselines3"):
        if importlib.util.find_spec(module) is None:
            raise MissingExtra(_EXTRAS[module], "client collect", module)
    try:
        from client.collect import runner
    except ModuleNotFoundError as error:
        top = (error.name or "").split(".")[0]
        if top not in _EXTRAS:
            raise
        raise MissingExtra(_EXTRAS[top], "client collect", top) from error
    return runner


@cli_errors("collect")
def collect(
    domain: Domain = typer.Option(..., "--domain", help="The domain."),
    preset: CollectPreset = typer.Option("quick", "--preset", help="Scale of the collection."),
    dataset: str | None = typer.Option(
        None, "--dataset", help="Dataset name (default: <domain>-<preset>)."
    ),
    server: str = server_option(),
    token: str | None = token_option(),
    executor: ExecutorKind = typer.Option(
        "local",
        "--executor",
        help="local (process pool) or ray ([ray] extra).",
    ),
    ray_address: str | None = typer.Option(
        None, "--ray-address", help="An existing Ray cluster (default: local Ray)."
    ),
    workers: int = typer.Option(2, "--workers", min=1, help="Units run in parallel."),
    seed: int = typer.Option(0, "--seed", min=0, help="Fixes every collector and episode."),
    quiet: bool = typer.Option(False, "--quiet", help="No progress bars."),
    as_json: bool = json_option("the report"),
) -> None:
    """Train one PPO collector per variant, then roll out every train collector in every
    train variant; a rerun skips what the server already holds."""
    from rich.console import Console

    runner = _import_runner()
    from client.collect.executors import make_executor

    console = Console(stderr=True)
    if executor.value == "ray" and importlib.util.find_spec("ray") is None:
        raise MissingExtra("ray", "client collect --executor ray", "ray")
    try:
        plan = runner.CollectionPlan(
            domain.value,
            get_preset(preset.value),
            dataset or f"{domain.value}-{preset.value}",
            seed,
        )
        pool = make_executor(executor.value, workers, ray_address)
    except (ValueError, RuntimeError) as error:
        raise UsageError(str(error)) from error
    with connect(server, token) as client, pool:
        try:
            with runner.CollectProgress(console, enabled=not (quiet or as_json)) as progress:
                report = runner.collect(client, plan, pool, progress)
        except runner.CollectError as error:
            raise Failed(str(error)) from error
    if as_json:
        typer.echo(json.dumps(report_json(plan, report)))
    else:
        print_report(console, plan, report)
    if report.interrupted:
        raise typer.Exit(EXIT_INTERRUPTED)
    if not report.ok:
        raise typer.Exit(EXIT_FAILED)


def report_json(plan: CollectionPlan, report: CollectReport) -> dict:
    return {
        "domain": plan.domain,
        "dataset": plan.dataset,
        "preset": plan.preset.name,
        "seed": plan.seed,
        "ok": report.ok,
        "interrupted": report.interrupted,
        "collectors_trained": len(report.collectors_trained),
        "collectors_skipped": len(report.collectors_skipped),
        "collectors_resumed": sorted(report.collectors_resumed),
        "collector_steps": report.collector_steps,
        "pairs_collected": len(report.pairs_collected),
        "pairs_skipped": len(report.pairs_skipped),
        "rollout_steps": report.rollout_steps,
        "pairs_partial": [list(p) for p in report.pairs_partial],
        "retried": list(report.retried),
        "failures": list(report.failures),
        "wall_s": report.wall_s,
    }


def print_report(console: Console, plan: CollectionPlan, report: CollectReport) -> None:
    from rich.table import Table

    from client.collect.runner import collector_table

    table = Table(
        title=f"collect {plan.domain} -> dataset {plan.dataset!r} "
        f"(preset {plan.preset.name}, seed {plan.seed})"
    )
    table.add_column("stage")
    table.add_column("done", justify="right")
    table.add_column("skipped (already stored)", justify="right")
    table.add_column("env steps", justify="right")
    table.add_row(
        "collectors",
        str(len(report.collectors_trained)),
        str(len(report.collectors_skipped)),
        f"{report.collector_steps:,}",
    )
    table.add_row(
        "pairs",
        str(len(report.pairs_collected)),
        str(len(report.pairs_skipped)),
        f"{report.rollout_steps:,}",
    )
    console.print(table)
    console.print(collector_table(plan, report))
    console.print(f"wall time {report.wall_s:.1f} s")
    for line in report.retried:
        console.print(f"[yellow]retried: {line}[/yellow]")
    for variant, index, count in report.pairs_partial:
        console.print(
            f"[red]pair (variant {variant}, collector v{index}) holds {count} "
            f"episodes, not {plan.preset.episodes_per_pair}: left as it is[/red]"
        )
    for line in report.failures:
        console.print(f"[red]failed: {line}[/red]")
    if report.interrupted:
        console.print("[yellow]interrupted: nothing partial was posted; rerun to resume[/yellow]")
