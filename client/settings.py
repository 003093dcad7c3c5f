"""The options every command shares: server URL, token, --json, and choice lists.

Light on purpose: `client --help` and `client domains` import this, never httpx or torch.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from enum import Enum
from typing import TYPE_CHECKING, Any

import typer

from client.errors import UsageError

if TYPE_CHECKING:
    from client.api import PandrClient

DEFAULT_SERVER = "http://127.0.0.1:8000"


def default_server() -> str:
    return os.environ.get("PANDR_SERVER", DEFAULT_SERVER)


def server_option() -> Any:
    return typer.Option(
        DEFAULT_SERVER, "--server", envvar="PANDR_SERVER", help="The pandr server's base URL."
    )


def token_option() -> Any:
    return typer.Option(
        None,
        "--token",
        envvar="PANDR_TOKEN",
        show_default=False,
        help="Bearer token for the server (the server's PANDR_TOKEN).",
    )


def json_option(what: str = "the result") -> Any:
    return typer.Option(False, "--json", help=f"Print {what} as JSON instead of a table.")


def choices(name: str, values: Sequence[str]) -> type[Enum]:
    """A str Enum of `values`, so that Typer lists them in --help and checks them first."""
    return Enum(name, {value: value for value in values}, type=str)  # type: ignore[return-value]


def connect(server: str, token: str | None) -> PandrClient:
    """The HTTP client, imported here so that commands that do not talk stay light."""
    from client.api import PandrClient

    return PandrClient(server, token=token or None)


def parse_json_object(text: str, option: str) -> dict[str, Any]:
    try:
        value = json.loads(text)
    except json.JSONDecodeError as error:
        raise UsageError(
            f"{option}: not valid JSON ({error.msg} at line {error.lineno}, column {error.colno})"
        ) from None
    if not isinstance(value, dict):
        raise UsageError(f"{option}: expected a JSON object, got {type(value).__name__}")
    return value


def echo_json(value: Any) -> None:
    typer.echo(json.dumps(value, indent=2))
