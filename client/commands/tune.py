"""`client tune`: choose a conservative model's adaptation settings on held-out train
variants (leave-variants-out validation), then train the final model with them."""

from __future__ import annotations

from typing import Any

import typer

from client import settings
from client.commands.train import Algorithm, Domain, Preset, TuningGrid
from client.errors import Failed, Rejected, UsageError, cli_errors


@cli_errors("tune")
def tune(
    domain: Domain = typer.Option(..., help="The domain the dataset belongs to."),
    dataset: str = typer.Option(..., help="The dataset to train on."),
    algo: Algorithm = typer.Option("pandr-c", "--algo", help="A conservative algorithm."),
    seed: int = typer.Option(0, min=0, help="Training seed of the validation and final models."),
    preset: Preset = typer.Option("bench", help="Training preset."),
    episodes: int = typer.Option(3, min=1, help="Evaluation episodes per setting and probe."),
    probes: int = typer.Option(
        3, min=1, help="Probes per held-out variant (each its own probe collector and z_e)."
    ),
    folds: int = typer.Option(
        3, min=1, max=3, help="Validation models: each holds out one block of train variants."
    ),
    grid: TuningGrid = typer.Option(
        "full", help="Settings to score: full (every one), small (one per kind, for demos)."
    ),
    final: bool = typer.Option(True, help="Train the final model with the chosen settings."),
    config: str = typer.Option(
        "{}",
        help="JSON object of training-config overrides for the validation and final models "
        "(not the held-out variants or the adapt_* settings: tune sets those).",
    ),
    server: str = settings.server_option(),
    token: str | None = settings.token_option(),
    as_json: bool = settings.json_option("the tuning result"),
) -> None:
    """Hold out blocks of train variants (and their collectors), one validation model per
    block; adapt there with every setting of the grid, keep the most conservative within
    one standard error of the best by rollouts, and train the final model with it (its
    config records the choice in adapt_* and tuned_on). Test variants are never used."""
    from rich.console import Console

    from client.commands.train import follow_job
    from client.tuning import GRIDS, grid_for
    from client.tuning import tune as run_tuning

    extra = _extra_config(config)
    console = Console(stderr=True, quiet=as_json)
    with settings.connect(server, token) as api:
        info = api.get_dataset(dataset)
        if info["domain"] != domain.value:
            raise Rejected(
                f"--domain: dataset {dataset!r} belongs to {info['domain']!r}, not {domain.value!r}"
            )

        def trained(own: dict[str, Any]) -> dict[str, Any]:
            """The dataset's model with --config and tune's `own` keys (algorithm, seed and
            preset as given)."""
            return _trained(
                api,
                follow_job,
                as_json,
                dataset=dataset,
                algorithm=algo.value,
                seed=seed,
                preset=preset.value,
                config={**extra, **own},
            )

        def train(held_out: dict[str, Any]) -> dict[str, Any]:
            console.print(
                f"validation model: train variants {held_out['exclude_variants']} and their "
                f"collectors {held_out['exclude_policies']} held out"
            )
            return trained(held_out)

        result = run_tuning(
            api,
            domain.value,
            dataset,
            train,
            folds=folds,
            episodes=episodes,
            seed=seed,
            probes=probes,
            on_variant=lambda v: console.print(f"scored variant {v}"),
            grid=grid_for(GRIDS[grid.value], algo.value),
        )
        output = result.to_json()
        if final:
            chosen = {**result.chosen.overrides(), "tuned_on": result.validation_variants}
            output["final_model"] = trained(chosen)["id"]
    if as_json:
        settings.echo_json(output)
        return
    _print(result, output.get("final_model"))


def _extra_config(text: str) -> dict[str, Any]:
    """--config, refused where it names a key tune sets itself."""
    from client.tuning import PICK_ONLY

    overrides = settings.parse_json_object(text, "--config")
    own = {"exclude_variants", "exclude_policies", "tuned_on", *PICK_ONLY.overrides()}
    if taken := sorted(own & set(overrides)):
        raise UsageError(f"--config: {', '.join(taken)}: set by tune itself")
    return overrides


def _trained(api, follow_job, quiet: bool, **job: Any) -> dict[str, Any]:
    submitted = api.submit_job(**job)
    finished = follow_job(api, submitted["id"], quiet=quiet)
    if finished["state"] != "succeeded":
        raise Failed(
            f"job {finished['id']} {finished['state']}: {finished.get('error') or ''}".rstrip()
        )
    return api.get_model(finished["model"])


def _print(result: Any, final_model: int | None) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(
        title=f"{result.domain}: best settings on train variants {result.validation_variants}"
    )
    for column in ("act", "pool", "kappa", "radius", "steps", "lr", "mean return"):
        table.add_column(column)
    for row in sorted(result.scores, key=lambda r: -r["mean_return"])[:8]:
        pool = str(row["pool"]) if row["act"] in ("switching", "mixture") else ""
        encoded = row["act"] == "mixture" and row.get("embedding") == "encoded"
        table.add_row(
            row["act"] + (" (encoded)" if encoded else ""),
            pool,
            str(row["kappa"]),
            str(row["radius"]),
            str(row["steps"]),
            str(row["lr"]),
            f"{row['mean_return']:.3f}",
        )
    console = Console()
    console.print(table)
    console.print(
        f"chosen: {result.chosen} ({result.episodes} evaluation episodes)"
        + (f"; final model {final_model}" if final_model is not None else "")
    )
