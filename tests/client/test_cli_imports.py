"""The light client: `client domains`, `client run` and the resource commands import none of
torch, FastAPI, SQLAlchemy or stable-baselines3 (the base install has none of them), nor
Minari and what it brings ([minari] extra, loaded by `client export|import --format minari`)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from client.api import RETRY_ATTEMPTS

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

# Runs in a fresh interpreter: imports the CLI, then runs each case in a child forked from
# that state (so every case starts from a fresh interpreter's modules plus the CLI's, as
# if it had an interpreter of its own): the commands in-process (the client's retries
# without their backoff sleeps, stamina's test mode), then the extra imports, and reports
# the heavy modules in sys.modules. One line of JSON: a result or a traceback per case.
PROBE = """
import importlib, json, os, sys, traceback
from typer.testing import CliRunner
from client.cli import app

cases, attempts = json.loads(sys.argv[1])

def run_case(commands, extra, heavy):
    import stamina
    stamina.set_testing(True, attempts=attempts, cap=True)
    codes = {" ".join(args): CliRunner().invoke(app, args).exit_code for args in commands}
    for module in extra:
        importlib.import_module(module)
    return {"codes": codes, "heavy": [name for name in heavy if name in sys.modules]}

answers = {}
for name, case in cases.items():
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:
        os.close(read)
        try:
            answer, code = {"answer": run_case(*case)}, 0
        except BaseException:
            answer, code = {"error": traceback.format_exc()}, 1
        os.write(write, json.dumps(answer).encode())
        os._exit(code)
    os.close(write)
    with os.fdopen(read, "rb") as pipe:
        sent = pipe.read()
    _, status = os.waitpid(pid, 0)
    answers[name] = json.loads(sent) if sent else {"error": f"wait status {status}"}
print(json.dumps(answers))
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
def probed() -> dict[str, dict]:
    """Every case's answer, from one interpreter (a forked child per case)."""
    done = subprocess.run(
        [sys.executable, "-c", PROBE, json.dumps([CASES, RETRY_ATTEMPTS])],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    answers = json.loads(done.stdout.strip().splitlines()[-1])
    assert answers.keys() == CASES.keys(), answers
    return answers


def probe(probed: dict[str, dict], name: str) -> dict:
    assert "error" not in probed[name], probed[name]["error"]
    return probed[name]["answer"]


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
