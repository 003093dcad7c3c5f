"""The light client: `client domains`, `client run` and the resource commands import none of
torch, FastAPI, SQLAlchemy or stable-baselines3 (the base install has none of them), nor
Minari and what it brings ([minari] extra, loaded by `client export|import --format minari`)."""

from __future__ import annotations

import json
import subprocess

import pytest

from client.api import RETRY_ATTEMPTS
from tests.forked import run_forked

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

# Each case as if in an interpreter of its own (tests/forked.py) that has imported the CLI:
# the commands in process (the client's retries without their backoff sleeps: stamina's
# test mode, the client's attempt count), then the extra imports; it prints the heavy
# modules then in sys.modules, as a line of JSON.
PRELUDE = "from typer.testing import CliRunner\nfrom client.cli import app\n"
CASE = """
import importlib, json, sys
import stamina
from typer.testing import CliRunner
from client.cli import app
commands, extra, heavy = {case!r}
stamina.set_testing(True, attempts={attempts}, cap=True)
codes = {{" ".join(args): CliRunner().invoke(app, args).exit_code for args in commands}}
for module in extra:
    importlib.import_module(module)
print(json.dumps({{"codes": codes, "heavy": [name for name in heavy if name in sys.modules]}}))
"""

SERVER_COMMANDS = [
    ["run", "--domain", "spaceship-charge", "--variant", "3"],
    ["datasets"],
    ["models"],
    ["jobs"],
    ["adaptations"],
    ["export", "--dataset", "d", "--format", "pandr", "--out", "/nonexistent/pandr-export"],
]
SERVER_EXTRA = (
    "client.adaptation",
    "client.sdk",
    "client.api",
    "shared.decoder",
    "shared.value",
    "shared.policy",
    "shared.codec",
    "shared.training_schemas",
)
DOWN = ["--server", "http://127.0.0.1:9"]

# name -> (commands, modules imported after them, modules that must not be loaded)
CASES: dict[str, tuple[list[list[str]], tuple[str, ...], tuple[str, ...]]] = {
    "help": (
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
        ],
        (),
        HEAVY,
    ),
    # The catalogue is plain data: Gymnasium and MuJoCo load on the first make_env.
    "domains": ([["--help"], ["domains"], ["domains", "--json"]], (), ("gymnasium", "mujoco")),
    **{
        " ".join(command): ([[*command, *DOWN]], SERVER_EXTRA, HEAVY) for command in SERVER_COMMANDS
    },
    "collect": (
        [["collect", "--domain", "spaceship-charge", "--preset", "smoke", *DOWN]],
        ("client.collect.runner", "client.collect.units", "client.collect.executors"),
        ("torch", "stable_baselines3", "fastapi", "sqlalchemy", "ray"),
    ),
}


@pytest.fixture(scope="module")
def probed() -> dict[str, subprocess.CompletedProcess[str]]:
    """Every case's answer, from one interpreter (a forked child per case)."""
    return run_forked(
        PRELUDE,
        {
            name: (CASE.format(case=list(case), attempts=RETRY_ATTEMPTS), {})
            for name, case in CASES.items()
        },
    )


def probe(probed: dict[str, subprocess.CompletedProcess[str]], name: str) -> dict:
    done = probed[name]
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_help_and_domains_import_nothing_heavy(probed) -> None:
    answer = probe(probed, "help")
    assert set(answer["codes"].values()) == {0}, answer
    assert answer["heavy"] == []


def test_listing_domains_builds_no_env(probed) -> None:
    answer = probe(probed, "domains")
    assert set(answer["codes"].values()) == {0}, answer
    assert answer["heavy"] == []


@pytest.mark.parametrize("command", SERVER_COMMANDS)
def test_server_commands_import_nothing_heavy(probed, command: list[str]) -> None:
    # Port 9 (discard) refuses the connection: the command runs up to its first request.
    answer = probe(probed, " ".join(command))
    assert list(answer["codes"].values()) == [3], answer
    assert answer["heavy"] == []


def test_the_collection_driver_imports_no_torch(probed) -> None:
    """`client collect` schedules, uploads and reports; its workers, forked from a
    forkserver of their own, import the training stack (client/collect/units.py)."""
    answer = probe(probed, "collect")
    assert list(answer["codes"].values()) == [3], answer
    assert answer["heavy"] == []
