"""`client domains`: the domain catalogue as a table or as JSON."""

from __future__ import annotations

import json

import typer
from rich.console import Console
from rich.table import Table

from shared.domains import catalogue_json


def domains(
    as_json: bool = typer.Option(False, "--json", help="Print JSON instead of a table."),
) -> None:
    """List the domains: dimensions, episode length, train and test variants."""
    catalogue = catalogue_json()
    if as_json:
        typer.echo(json.dumps(catalogue, indent=2))
        return
    console = Console()
    summary = Table(title="pandr domains")
    for column in ("domain", "obs", "act", "episode", "train ids", "test ids"):
        summary.add_column(column)
    for d in catalogue:
        summary.add_row(
            d["name"],
            str(d["observation_dim"]),
            str(d["action_dim"]),
            str(d["episode_length"]),
            _ids(d["train_variants"]),
            _ids(d["test_variants"]),
        )
    console.print(summary)
    for d in catalogue:
        grid = Table(title=f"{d['name']} variants")
        grid.add_column("id")
        grid.add_column("split")
        grid.add_column("params")
        for v in d["variants"]:
            params = ", ".join(f"{k}={val:g}" for k, val in v["params"].items())
            grid.add_row(str(v["id"]), v["split"], params)
        console.print(grid)


def _ids(ids: list[int]) -> str:
    if ids == list(range(ids[0], ids[-1] + 1)):
        return f"{ids[0]}..{ids[-1]}"
    return ",".join(map(str, ids))
