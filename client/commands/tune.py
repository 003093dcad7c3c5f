"""`client tune`: choose a conservative model's adaptation settings on held-out train
variants (leave-variants-out validation), then train the final model with them."""

from __future__ import annotations

import json

import typer
from rich.console import Console
from rich.table import Table

from client.api import PandrClient
from client.commands.train import follow_job
from client.settings import server_option
from client.tuning import (
    GRID,
    TuningResult,
    choose,
    held_out_collectors,
    score_settings,
    validation_variants,
)


def tune(
    domain: str = typer.Option(..., help="The domain the dataset belongs to."),
    dataset: str = typer.Option(..., help="The dataset to train on."),
    algo: str = typer.Option("pandr-c", "--algo", help="A conservative algorithm."),
    seed: int = typer.Option(0, help="Training seed of the validation and final models."),
    preset: str = typer.Option("bench", help="Training preset."),
    episodes: int = typer.Option(3, min=1, help="Evaluation episodes per setting and variant."),
    final: bool = typer.Option(True, help="Train the final model with the chosen settings."),
    server: str = server_option(),
    as_json: bool = typer.Option(False, "--json", help="Print the result as JSON."),
) -> None:
    """Hold out some train variants, adapt there with every setting of the grid, keep the
    best by rollouts, and train the final model with it (its config records the choice)."""
    api = PandrClient(server)
    held = validation_variants(domain)
    console = Console(stderr=True, quiet=as_json)
    collectors = held_out_collectors(api, domain, dataset, held)
    console.print(f"validation variants (train, held out of training with their "
                  f"collectors {collectors}): {held}")
    job = api.submit_job(dataset=dataset, algorithm=algo, seed=seed, preset=preset,
                         config={"exclude_variants": held, "exclude_policies": collectors})
    job = follow_job(api, job["id"], quiet=as_json)
    if job["state"] != "succeeded":
        typer.echo(f"job {job['id']} {job['state']}: {job.get('error') or ''}", err=True)
        raise typer.Exit(1)
    model = api.get_model(job["model"])
    rows, spent = score_settings(api, model, held, GRID, episodes, seed,
                                 on_variant=lambda v: console.print(f"scored variant {v}"))
    result = TuningResult(domain=domain, validation_variants=held,
                          validation_model=model["id"], chosen=choose(rows, GRID),
                          scores=rows, episodes=spent)
    output = result.to_json()
    if final:
        overrides = {**result.chosen.overrides(), "tuned_on": held}
        job = api.submit_job(dataset=dataset, algorithm=algo, seed=seed, preset=preset,
                             config=overrides)
        job = follow_job(api, job["id"], quiet=as_json)
        if job["state"] != "succeeded":
            typer.echo(f"job {job['id']} {job['state']}: {job.get('error') or ''}", err=True)
            raise typer.Exit(1)
        output["final_model"] = job["model"]
    if as_json:
        typer.echo(json.dumps(output))
        return
    _print(rows, result, output.get("final_model"))


def _print(rows, result: TuningResult, final_model: int | None) -> None:
    table = Table(title=f"{result.domain}: best settings on variants {result.validation_variants}")
    for column in ("kappa", "radius", "steps", "lr", "mean return"):
        table.add_column(column)
    for row in sorted(rows, key=lambda r: -r["mean_return"])[:8]:
        table.add_row(str(row["kappa"]), str(row["radius"]), str(row["steps"]), str(row["lr"]),
                      f"{row['mean_return']:.3f}")
    console = Console()
    console.print(table)
    console.print(f"chosen: {result.chosen} ({result.episodes} evaluation episodes)"
                  + (f"; final model {final_model}" if final_model is not None else ""))
