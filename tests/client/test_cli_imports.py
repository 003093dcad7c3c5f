"""The light client: `client domains`, `client run` and the resource commands import none of
torch, FastAPI, SQLAlchemy or stable-baselines3 (the base install has none of them), nor
Minari and what it brings ([minari] extra, loaded by `client export|import --format minari`)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

pytestmark = pytest.mark.slow

HEAVY = (
    "torch",
    "fastapi",
    "sqlalchemy",
    "stable_baselines3",
    "alembic",
    "matplotlib",
    "ray",
    "minari",
    "h5py",
    "jax",
)

# Runs in a fresh interpreter: imports the CLI, runs commands in-process, reports sys.modules.
PROBE = """
import importlib, json, sys
from typer.testing import CliRunner
from client.cli import app
commands, extra, heavy = json.loads(sys.argv[1])
codes = {" ".join(args): CliRunner().invoke(app, args).exit_code for args in commands}
for module in extra:
    importlib.import_module(module)
print(json.dumps({"codes": codes, "heavy": [name for name in heavy if name in sys.modules]}))
"""


def probe(
    commands: list[list[str]], extra: tuple[str, ...] = (), heavy: tuple[str, ...] = HEAVY
) -> dict:
    argument = json.dumps([commands, list(extra), list(heavy)])
    done = subprocess.run(
        [sys.executable, "-c", PROBE, argument], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_help_and_domains_import_nothing_heavy() -> None:
    answer = probe(
        [
            ["--help"],
            ["domains"],
            ["domains", "--json"],
            ["run", "--help"],
            ["train", "--help"],
            ["collect", "--help"],
            ["jobs", "--help"],
            ["export", "--help"],
            ["import", "--help"],
        ]
    )
    assert set(answer["codes"].values()) == {0}, answer
    assert answer["heavy"] == []


def test_listing_domains_builds_no_env() -> None:
    # The catalogue is plain data: Gymnasium and MuJoCo load on the first make_env.
    answer = probe([["--help"], ["domains"], ["domains", "--json"]], heavy=("gymnasium", "mujoco"))
    assert set(answer["codes"].values()) == {0}, answer
    assert answer["heavy"] == []


@pytest.mark.parametrize(
    "command",
    [
        ["run", "--domain", "spaceship-charge", "--variant", "3"],
        ["datasets"],
        ["models"],
        ["jobs"],
        ["adaptations"],
        ["export", "--dataset", "d", "--format", "pandr", "--out", "/nonexistent/pandr-export"],
    ],
)
def test_server_commands_import_nothing_heavy(command: list[str]) -> None:
    # Port 9 (discard) refuses the connection: the command runs up to its first request.
    answer = probe(
        [[*command, "--server", "http://127.0.0.1:9"]],
        extra=(
            "client.adaptation",
            "client.sdk",
            "client.api",
            "shared.decoder",
            "shared.value",
            "shared.policy",
            "shared.codec",
            "shared.training_schemas",
        ),
    )
    assert list(answer["codes"].values()) == [3], answer
    assert answer["heavy"] == []


def test_the_collection_driver_imports_no_torch() -> None:
    """`client collect` schedules, uploads and reports; its workers, forked from a
    forkserver of their own, import the training stack (client/collect/units.py)."""
    answer = probe(
        [
            [
                "collect",
                "--domain",
                "spaceship-charge",
                "--preset",
                "smoke",
                "--server",
                "http://127.0.0.1:9",
            ]
        ],
        extra=("client.collect.runner", "client.collect.units", "client.collect.executors"),
        heavy=("torch", "stable_baselines3", "fastapi", "sqlalchemy", "ray"),
    )
    assert list(answer["codes"].values()) == [3], answer
    assert answer["heavy"] == []
