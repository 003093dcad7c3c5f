"""`client train`: submit a training job, follow it with a progress bar, print the model."""

from __future__ import annotations

import json
import time

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from client.api import PandrClient
from client.settings import server_option

FINAL_STATES = {"succeeded", "failed", "cancelled", "interrupted"}


def train(
    domain: str = typer.Option(..., help="The domain the dataset belongs to."),
    dataset: str = typer.Option(..., help="The dataset to train on."),
    algo: str = typer.Option("pandr", "--algo", help="pandr, pdvf, pdvf-cer, pdvf-naga, "
                             "pandr-no-mi, pandr-qa, pandr-no-min-mi, pandr-no-max-mi"),
    seed: int = typer.Option(0, help="Training seed."),
    preset: str = typer.Option("bench", help="Training preset: smoke, bench or paper."),
    config: str = typer.Option("{}", help="JSON object of training-config overrides."),
    server: str = server_option(),
    as_json: bool = typer.Option(False, "--json", help="Print the model resource as JSON."),
) -> None:
    """Train a model on a stored dataset as a server job and print its id."""
    api = PandrClient(server)
    info = api.get_dataset(dataset)
    if info["domain"] != domain:
        raise typer.BadParameter(f"dataset {dataset!r} belongs to {info['domain']!r}, "
                                 f"not {domain!r}", param_hint="--domain")
    job = api.submit_job(dataset=dataset, algorithm=algo, seed=seed, preset=preset,
                         config=json.loads(config))
    job = follow_job(api, job["id"], quiet=as_json)
    if job["state"] != "succeeded":
        typer.echo(f"job {job['id']} {job['state']}: {job.get('error') or ''}", err=True)
        raise typer.Exit(1)
    model = api.get_model(job["model"])
    if as_json:
        typer.echo(json.dumps(model, indent=2))
    else:
        metrics = ", ".join(f"{k}={v:.3f}" for k, v in model["metrics"].items()
                            if isinstance(v, int | float))
        Console().print(f"model [bold]{model['id']}[/bold] ({algo}, seed {seed}): {metrics}")


def follow_job(api: PandrClient, job_id: int, quiet: bool = False, poll_s: float = 0.5) -> dict:
    """Poll `GET /jobs/{id}` until the job ends, drawing its progress."""
    columns = (TextColumn("{task.description}"), BarColumn(),
               TextColumn("{task.percentage:>3.0f}%"), TextColumn("{task.fields[losses]}"),
               TimeElapsedColumn())
    with Progress(*columns, disable=quiet, transient=False) as bar:
        task = bar.add_task(f"job {job_id}", total=1.0, losses="")
        while True:
            job = api.get_job(job_id)
            progress = job.get("progress") or {}
            stage_losses = (job.get("losses") or {}).get(progress.get("stage", ""), {})
            losses = " ".join(f"{k}={v:.3g}" for k, v in list(stage_losses.items())[:4])
            bar.update(task, completed=float(progress.get("fraction", 0.0)),
                       description=f"job {job_id} {progress.get('stage', job['state'])}",
                       losses=losses)
            if job["state"] in FINAL_STATES:
                return job
            time.sleep(poll_s)
