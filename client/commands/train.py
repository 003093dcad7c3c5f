"""`client train`: submit a training job, follow it with a progress bar, print the model.

Ctrl-C stops following, not the job: the command that follows it again is printed, or
with --cancel-on-interrupt the job is cancelled first.
"""

from __future__ import annotations

import sys
import time
from typing import TYPE_CHECKING, Any

import typer

from client.errors import EXIT_INTERRUPTED, Failed, Rejected, cli_errors
from client.settings import (
    choices,
    connect,
    echo_json,
    json_option,
    parse_json_object,
    server_option,
    token_option,
)
from shared.choices import ALGORITHMS, TRAIN_PRESETS, TUNING_GRIDS
from shared.domains import DOMAINS

if TYPE_CHECKING:
    from client.api import PandrClient

FINAL_STATES = {"succeeded", "failed", "cancelled", "interrupted"}
if TYPE_CHECKING:  # choices() builds these Enums at run time; the checker sees Enums
    from enum import Enum as Algorithm
    from enum import Enum as Domain
    from enum import Enum as Preset
    from enum import Enum as TuningGrid
else:
    Domain = choices("Domain", list(DOMAINS))
    Algorithm = choices("Algorithm", ALGORITHMS)
    Preset = choices("Preset", TRAIN_PRESETS)
    TuningGrid = choices("TuningGrid", TUNING_GRIDS)  # client tune --grid


@cli_errors("train")
def train(
    domain: Domain = typer.Option(..., help="The domain the dataset belongs to."),
    dataset: str = typer.Option(..., help="The dataset to train on."),
    algo: Algorithm = typer.Option(
        "pandr-c",
        "--algo",
        help="The algorithm; pandr-c (conservative PAnDR) measured best (docs/results.md).",
    ),
    seed: int = typer.Option(0, min=0, help="Training seed."),
    preset: Preset = typer.Option("bench", help="Training preset."),
    config: str = typer.Option("{}", help="JSON object of training-config overrides."),
    cancel_on_interrupt: bool = typer.Option(
        False, "--cancel-on-interrupt", help="Ctrl-C cancels the job (default: it runs on)."
    ),
    server: str = server_option(),
    token: str | None = token_option(),
    as_json: bool = json_option("the model resource"),
) -> None:
    """Train a model on a stored dataset as a server job and print its id."""
    overrides = parse_json_object(config, "--config")
    with connect(server, token) as api:
        info = api.get_dataset(dataset)
        if info["domain"] != domain.value:
            raise Rejected(
                f"--domain: dataset {dataset!r} belongs to {info['domain']!r}, not {domain.value!r}"
            )
        job = api.submit_job(
            dataset=dataset, algorithm=algo.value, seed=seed, preset=preset.value, config=overrides
        )
        job = follow_or_leave(
            api, job["id"], server, quiet=as_json, cancel_on_interrupt=cancel_on_interrupt
        )
        if job["state"] != "succeeded":
            raise Failed(f"job {job['id']} {job['state']}: {job.get('error') or ''}".rstrip())
        model = api.get_model(job["model"])
    if as_json:
        echo_json(model)
        return
    from rich.console import Console

    metrics = ", ".join(
        f"{k}={v:.3f}" for k, v in model["metrics"].items() if isinstance(v, int | float)
    )
    Console().print(f"model [bold]{model['id']}[/bold] ({algo.value}, seed {seed}): {metrics}")


def follow_or_leave(
    api: PandrClient, job_id: int, server: str, quiet: bool, cancel_on_interrupt: bool
) -> dict[str, Any]:
    """follow_job; on Ctrl-C, cancel the job or say how to follow it, exit 130."""
    try:
        return follow_job(api, job_id, quiet=quiet)
    except KeyboardInterrupt:
        if cancel_on_interrupt:
            state = api.cancel_job(job_id)["state"]
            done = "cancelled" if state == "cancelled" else "asked to stop (its worker obeys)"
            print(f"interrupted: job {job_id} {done}", file=sys.stderr)
        else:
            print(
                f"interrupted: job {job_id} runs on; follow it with "
                f"`client jobs {job_id} --follow --server {server}`"
                f" or cancel it with `client jobs {job_id} --cancel --server {server}`",
                file=sys.stderr,
            )
        raise SystemExit(EXIT_INTERRUPTED) from None


def follow_job(
    api: PandrClient, job_id: int, quiet: bool = False, poll_s: float = 0.5
) -> dict[str, Any]:
    """Poll `GET /jobs/{id}` until the job ends, drawing its progress."""
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    columns = (
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.percentage:>3.0f}%"),
        TextColumn("{task.fields[losses]}"),
        TimeElapsedColumn(),
    )
    with Progress(*columns, disable=quiet, transient=False, console=Console(stderr=True)) as bar:
        task = bar.add_task(f"job {job_id}", total=1.0, losses="")
        while True:
            job = api.get_job(job_id)
            progress = job.get("progress") or {}
            stage_losses = (job.get("losses") or {}).get(progress.get("stage", ""), {})
            losses = " ".join(
                f"{k}={v:.3g}"
                for k, v in list(stage_losses.items())[:4]
                if isinstance(v, int | float)
            )
            bar.update(
                task,
                completed=float(progress.get("fraction", 0.0)),
                description=f"job {job_id} {progress.get('stage', job['state'])}",
                losses=losses,
            )
            if job["state"] in FINAL_STATES:
                return job
            time.sleep(poll_s)
