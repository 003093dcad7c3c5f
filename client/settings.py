"""Client-side settings from the environment: the server URL and the token."""

from __future__ import annotations

import os

import typer

DEFAULT_SERVER = "http://127.0.0.1:8000"


def default_server() -> str:
    return os.environ.get("PANDR_SERVER", DEFAULT_SERVER)


def server_option() -> str:
    return typer.Option(default_server(), "--server", envvar="PANDR_SERVER",
                        help="The pandr server's base URL.")
