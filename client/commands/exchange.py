"""`client export` and `client import`: a dataset to files and back, as Minari datasets
([minari] extra) or in pandr's own format (docs/exchange.md).

The format modules are imported when the command runs, so `client --help` loads neither
Minari nor h5py.
"""

from __future__ import annotations

from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING

import typer

from client.errors import MissingExtra, cli_errors
from client.settings import choices, connect, echo_json, json_option, server_option, token_option

if TYPE_CHECKING:
    from client.exchange.transfer import Exported, Imported

FORMATS = ("minari", "pandr")
if TYPE_CHECKING:  # choices() builds the Enum at run time; the checker sees an Enum
    from enum import Enum as Format
else:
    Format = choices("ExchangeFormat", FORMATS)


def _format_module(name: str, command: str) -> ModuleType:
    """The format's module; MissingExtra where the [minari] extra is not installed."""
    if name == "pandr":
        from client.exchange import pandr_format

        return pandr_format
    try:
        import h5py  # noqa: F401  (Minari's HDF5 storage needs it; its absence shows late)

        from client.exchange import minari_format
    except ModuleNotFoundError as error:
        top = (error.name or "").split(".")[0]
        if top not in ("minari", "h5py"):
            raise
        raise MissingExtra("minari", f"{command} --format minari", top) from error
    return minari_format


@cli_errors("export")
def export(
    dataset: str = typer.Option(..., "--dataset", help="The stored dataset to export."),
    fmt: Format = typer.Option(..., "--format", help="minari or pandr."),
    out: Path = typer.Option(
        ..., help="A folder to create (or an empty one): the export, whole or nothing."
    ),
    server: str = server_option(),
    token: str | None = token_option(),
    as_json: bool = json_option("the report"),
) -> None:
    """Write a stored dataset to files: Minari datasets, one per (variant, collector
    policy) pair, or pandr's own batch file and manifest."""
    from client.exchange.transfer import check_out, fetch, write_atomically

    writer = _format_module(fmt.value, "client export")
    check_out(out)
    with connect(server, token) as api:
        exported = fetch(api, dataset)
    written = write_atomically(out, lambda folder: writer.write(folder, exported))
    report = export_report(exported, fmt.value, out, written)
    if as_json:
        echo_json(report)
        return
    from rich.console import Console

    Console().print(
        f"exported dataset [bold]{dataset}[/bold]: {report['episodes']} episodes, "
        f"{report['steps']} steps -> {out} ({len(written)} {_parts(fmt.value)})"
    )


@cli_errors("import")
def import_dataset(
    path: Path = typer.Argument(..., exists=True, help="What `client export` wrote, or Minari."),
    fmt: Format = typer.Option(..., "--format", help="minari or pandr."),
    dataset: str = typer.Option(
        ..., "--dataset", help="The dataset to store into (created with the files' domain)."
    ),
    server: str = server_option(),
    token: str | None = token_option(),
    as_json: bool = json_option("the report"),
) -> None:
    """Store files as episodes of a dataset. Everything is read and checked before the
    first request; rerunning the same import stores nothing twice."""
    from client.exchange.transfer import check, upload

    reader = _format_module(fmt.value, "client import")
    exported = reader.read(path)
    check(exported, "PATH")
    with connect(server, token) as api:
        imported = upload(api, dataset, exported)
    report = import_report(imported, exported, fmt.value, path)
    if as_json:
        echo_json(report)
        return
    _print_import(report)


def export_report(exported: Exported, fmt: str, out: Path, written: list[str]) -> dict:
    return {
        "dataset": exported.name,
        "domain": exported.domain,
        "format": fmt,
        "out": str(out),
        "episodes": len(exported.episodes),
        "steps": exported.steps,
        "written": written,
    }


def import_report(imported: Imported, exported: Exported, fmt: str, path: Path) -> dict:
    return {
        "dataset": imported.dataset,
        "domain": exported.domain,
        "format": fmt,
        "path": str(path),
        "created": imported.created,
        "episodes": len(imported.ids),
        "steps": exported.steps,
        "ids": imported.ids,
        "dropped_policies": imported.dropped_policies,
        "episodes_without_policy": imported.without_policy,
    }


def _print_import(report: dict) -> None:
    from rich.console import Console

    console = Console()
    state = "created" if report["created"] else "existing"
    console.print(
        f"imported {report['episodes']} episodes, {report['steps']} steps into {state} "
        f"dataset [bold]{report['dataset']}[/bold] ({report['domain']})"
    )
    if report["episodes_without_policy"]:
        dropped = report["dropped_policies"]
        why = f" (collector policies {dropped} are not on this server)" if dropped else ""
        console.print(
            f"[yellow]{report['episodes_without_policy']} episodes stored without a collector "
            f"policy{why}: training skips them[/yellow]"
        )


def _parts(fmt: str) -> str:
    return "Minari datasets" if fmt == "minari" else "files"
