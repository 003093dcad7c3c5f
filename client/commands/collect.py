"""`client collect`: train the collectors of a domain and fill a dataset with their rollouts."""

from __future__ import annotations

import typer
from rich.console import Console
from rich.table import Table

from client.api import ApiError, PandrClient
from client.collect.executors import make_executor
from client.collect.presets import PRESETS, get_preset
from client.collect.runner import (
    CollectError,
    CollectionPlan,
    CollectProgress,
    CollectReport,
    collector_table,
)
from client.collect.runner import collect as run_collection
from client.settings import default_server
from shared.domains import get_domain

EXIT_FAILED = 1
EXIT_INTERRUPTED = 130


def collect(
    domain: str = typer.Option(..., "--domain", help="Domain, e.g. swimmer-fluid."),
    preset: str = typer.Option("quick", "--preset",
                               help=f"Scale of the collection: {', '.join(PRESETS)}."),
    dataset: str | None = typer.Option(None, "--dataset",
                                       help="Dataset name (default: <domain>-<preset>)."),
    server: str = typer.Option(default_server(), "--server", envvar="PANDR_SERVER",
                               help="The pandr server's base URL."),
    token: str | None = typer.Option(None, "--token", envvar="PANDR_TOKEN",
                                     help="Bearer token for the server."),
    executor: str = typer.Option("local", "--executor", help="local (process pool) or ray."),
    ray_address: str | None = typer.Option(None, "--ray-address",
                                           help="An existing Ray cluster (default: local Ray)."),
    workers: int = typer.Option(2, "--workers", min=1, help="Units run in parallel."),
    seed: int = typer.Option(0, "--seed", min=0, help="Fixes every collector and episode."),
    quiet: bool = typer.Option(False, "--quiet", help="No progress bars."),
) -> None:
    """Train one PPO collector per variant, then roll out every train collector in every
    train variant; a rerun skips what the server already holds."""
    console = Console(stderr=True)
    try:
        get_domain(domain)
        plan = CollectionPlan(domain, get_preset(preset), dataset or f"{domain}-{preset}", seed)
        pool = make_executor(executor, workers, ray_address)
    except (ValueError, RuntimeError) as error:
        raise typer.BadParameter(str(error)) from error
    with PandrClient(server, token=token) as client, pool:
        try:
            with CollectProgress(console, enabled=not quiet) as progress:
                report = run_collection(client, plan, pool, progress)
        except (CollectError, ApiError) as error:
            console.print(f"[red]collect: {error}[/red]")
            raise typer.Exit(EXIT_FAILED) from error
    print_report(console, plan, report)
    if report.interrupted:
        raise typer.Exit(EXIT_INTERRUPTED)
    if not report.ok:
        raise typer.Exit(EXIT_FAILED)


def print_report(console: Console, plan: CollectionPlan, report: CollectReport) -> None:
    table = Table(title=f"collect {plan.domain} -> dataset {plan.dataset!r} "
                        f"(preset {plan.preset.name}, seed {plan.seed})")
    table.add_column("stage")
    table.add_column("done", justify="right")
    table.add_column("skipped (already stored)", justify="right")
    table.add_column("env steps", justify="right")
    table.add_row("collectors", str(len(report.collectors_trained)),
                  str(len(report.collectors_skipped)), f"{report.collector_steps:,}")
    table.add_row("pairs", str(len(report.pairs_collected)), str(len(report.pairs_skipped)),
                  f"{report.rollout_steps:,}")
    console.print(table)
    console.print(collector_table(plan, report))
    console.print(f"wall time {report.wall_s:.1f} s")
    for line in report.retried:
        console.print(f"[yellow]retried: {line}[/yellow]")
    for variant, index, count in report.pairs_partial:
        console.print(f"[red]pair (variant {variant}, collector v{index}) holds {count} "
                      f"episodes, not {plan.preset.episodes_per_pair}: left as it is[/red]")
    for line in report.failures:
        console.print(f"[red]failed: {line}[/red]")
    if report.interrupted:
        console.print("[yellow]interrupted: nothing partial was posted; rerun to resume[/yellow]")
