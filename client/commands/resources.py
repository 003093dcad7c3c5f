"""`client datasets|models|jobs|adaptations`: the server's resources as tables or JSON."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer

from client.errors import Failed, Rejected, UsageError, cli_errors
from client.settings import (
    choices,
    connect,
    echo_json,
    json_option,
    server_option,
    token_option,
)
from shared.choices import ALGORITHMS

JOB_STATES = ("queued", "running", "succeeded", "failed", "cancelled", "interrupted")
"""shared.training_schemas.JobState (tests/client/test_cli.py checks)."""
if TYPE_CHECKING:  # choices() builds these Enums at run time; the checker sees Enums
    from enum import Enum as Algorithm
    from enum import Enum as JobState
else:
    JobState = choices("JobState", JOB_STATES)
    Algorithm = choices("Algorithm", ALGORITHMS)
Column = tuple[str, Callable[[dict[str, Any]], Any]]


def _value_of(key: str) -> Callable[[dict[str, Any]], Any]:
    return lambda row: row.get(key)


def _columns(*keys: str) -> tuple[Column, ...]:
    """A column per key, named by it, showing the row's value under it."""
    return tuple((key, _value_of(key)) for key in keys)


def print_table(title: str, columns: Sequence[Column], rows: Sequence[dict[str, Any]]) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title)
    for name, _ in columns:
        table.add_column(name)
    for row in rows:
        table.add_row(*(_cell(get(row)) for _, get in columns))
    Console().print(table)


def print_fields(title: str, resource: dict[str, Any]) -> None:
    """One resource as a two-column table (field, value)."""
    print_table(
        title,
        (("field", lambda r: r["field"]), ("value", lambda r: r["value"])),
        [{"field": key, "value": value} for key, value in resource.items()],
    )


def _cell(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, dict):
        return ", ".join(f"{k}={_cell(v)}" for k, v in value.items())
    if isinstance(value, list):
        return ", ".join(_cell(v) for v in value[:8]) + (" ..." if len(value) > 8 else "")
    return str(value)


def _when(row: dict[str, Any], key: str = "created") -> str:
    return (row.get(key) or "-")[:19].replace("T", " ")


DATASET_COLUMNS = (*_columns("name", "domain", "episodes", "transitions"), ("created", _when))
MODEL_COLUMNS = (
    *_columns("id", "domain", "dataset", "algorithm", "seed", "job"),
    ("created", _when),
)


@cli_errors("datasets")
def datasets(
    name: str | None = typer.Argument(
        None, help="A dataset: its summary per (variant, collector) pair."
    ),
    server: str = server_option(),
    token: str | None = token_option(),
    as_json: bool = json_option(),
) -> None:
    """List the datasets, or show one with its per-pair summary."""
    with connect(server, token) as api:
        if name is not None:
            result: Any = {**api.get_dataset(name), "summary": api.dataset_summary(name)}
        else:
            result = api.list_datasets()
    if as_json:
        echo_json(result)
    elif name is None:
        print_table("datasets", DATASET_COLUMNS, result)
    else:
        pairs = result.pop("summary")["pairs"]
        print_fields(f"dataset {name}", result)
        if pairs:
            print_table(
                f"{name}: episodes per (variant, policy)",
                _columns(*pairs[0]),
                pairs,
            )


@cli_errors("models")
def models(
    model_id: int | None = typer.Argument(None, help="A model id: its config and metrics."),
    domain: str | None = typer.Option(None, help="Only this domain's models."),
    dataset: str | None = typer.Option(None, help="Only models trained on this dataset."),
    algo: Algorithm | None = typer.Option(None, help="Only this algorithm."),
    server: str = server_option(),
    token: str | None = token_option(),
    as_json: bool = json_option(),
) -> None:
    """List the trained models (newest last), or show one."""
    with connect(server, token) as api:
        if model_id is None:
            result: Any = api.list_models(domain, dataset, algo.value if algo else None)
        else:
            result = api.get_model(model_id)
    if as_json:
        echo_json(result)
    elif model_id is None:
        print_table("models", MODEL_COLUMNS, result)
    else:
        print_fields(f"model {model_id}", {k: v for k, v in result.items() if k != "config"})


JOB_COLUMNS: tuple[Column, ...] = (
    *_columns("id", "state", "dataset", "algorithm", "seed", "preset"),
    ("progress", lambda r: f"{100 * float((r.get('progress') or {}).get('fraction', 0)):.0f}%"),
    *_columns("model"),
    ("created", _when),
)


@cli_errors("jobs")
def jobs(
    job_id: int | None = typer.Argument(None, help="A job id."),
    follow: bool = typer.Option(False, "--follow", help="Follow the job until it ends."),
    cancel: bool = typer.Option(False, "--cancel", help="Cancel the job."),
    state: JobState | None = typer.Option(None, help="Only jobs in this state."),
    plot: Path | None = typer.Option(
        None,
        "--plot",
        metavar="FILE",
        dir_okay=False,
        help="Write a PNG of the job's losses per stage "
        "(after --follow, the final ones; needs the [plots] "
        "extra).",
    ),
    server: str = server_option(),
    token: str | None = token_option(),
    as_json: bool = json_option(),
) -> None:
    """List the training jobs, show one, follow it (--follow) or cancel it (--cancel)."""
    if (follow or cancel or plot) and job_id is None:
        raise UsageError("JOB_ID: --follow, --cancel and --plot need a job id")
    if follow and cancel:
        raise UsageError("--cancel: give --follow or --cancel, not both")
    if plot is not None:
        if cancel:
            raise UsageError("--plot: give --plot or --cancel, not both")
        from client.plots import require_matplotlib

        require_matplotlib("client jobs --plot")
    with connect(server, token) as api:
        if job_id is None:
            result: Any = api.list_jobs(state.value if state else None)
        elif cancel:
            result = api.cancel_job(job_id)
        elif follow:
            from client.commands.train import follow_or_leave

            result = follow_or_leave(api, job_id, server, quiet=as_json, cancel_on_interrupt=False)
        else:
            result = api.get_job(job_id)
    if plot is not None:
        from client.plots import plot_job_history

        try:
            drawn = plot_job_history(result, plot)
        except ValueError as error:
            raise Rejected(f"--plot: {error}") from None
        typer.echo(f"wrote {plot} ({', '.join(drawn)})", err=True)
    if as_json:
        echo_json(result)
    elif job_id is None:
        print_table("jobs", JOB_COLUMNS, result)
    else:
        print_fields(
            f"job {job_id}",
            {k: v for k, v in result.items() if k not in ("config", "losses", "history")},
        )
    if follow and result["state"] != "succeeded":
        raise Failed(f"job {job_id} {result['state']}: {result.get('error') or ''}".rstrip())


@cli_errors("adaptations")
def adaptations(
    model: int | None = typer.Option(None, "--model", help="Only this model's adaptations."),
    server: str = server_option(),
    token: str | None = token_option(),
    as_json: bool = json_option(),
) -> None:
    """List the adaptations (z_e -> z_pi) the server answered, with recorded outcomes."""
    with connect(server, token) as api:
        result = api.list_adaptations(model)
    if as_json:
        echo_json(result)
        return
    print_table(
        "adaptations",
        (
            *_columns("id", "model"),
            ("predicted value", lambda r: r["predicted_value"]),
            ("candidates", lambda r: len(r.get("candidates") or [])),
            *_columns("selection"),
            ("return mean", lambda r: r["return_mean"]),
            ("created", _when),
        ),
        result,
    )
