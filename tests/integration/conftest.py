"""Helpers of the end-to-end tests. The session fixtures `smoke_dataset` and `smoke_models`
that use them live in tests/conftest.py, so tests outside tests/integration share them."""

from __future__ import annotations

import shutil
import sqlite3
import subprocess
import sys
import time
import traceback
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pytest
import safetensors.numpy
from typer.testing import CliRunner

from benchmarks.ingest import random_episode
from benchmarks.live_server import LiveServer
from client.api import PandrClient
from client.cli import app as cli_app
from shared.domains import get_domain

DOMAIN = "spaceship-charge"
SMOKE_DATASET = "e2e-spaceship-smoke"
FINAL_STATES = {"succeeded", "failed", "cancelled", "interrupted"}
INTEGRATION = Path(__file__).parent


def pytest_collection_modifyitems(items: list) -> None:
    """Every test here drives real server (or client) processes: `slow`, out of test-fast."""
    for item in items:
        if INTEGRATION in Path(item.fspath).parents:
            item.add_marker(pytest.mark.slow)


def run_client(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    """`python -m client.cli ARGS` in a process of its own: for what only a process shows
    (signals, a fresh interpreter's imports, several commands at once, worker pools)."""
    return subprocess.run(
        [sys.executable, "-m", "client.cli", *args], capture_output=True, text=True, timeout=timeout
    )


def invoke_client(
    *args: str, env: Mapping[str, str] | None = None
) -> subprocess.CompletedProcess[str]:
    """The same command in this process (Typer's CliRunner), answered as `run_client` does:
    its exit code, stdout and stderr, without an interpreter's start and imports per call.
    An exception the command did not handle is exit 1, its traceback in stderr."""
    result = CliRunner().invoke(cli_app, list(args), env=env)
    stderr = result.stderr
    if result.exception is not None and not isinstance(result.exception, SystemExit):
        stderr += "".join(traceback.format_exception(result.exception))
    return subprocess.CompletedProcess(list(args), result.exit_code, result.stdout, stderr)


def wait_for_job(client, job_id: int, timeout_s: float = 240) -> dict:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        job = client.get_job(job_id)
        if job["state"] in FINAL_STATES:
            return job
        time.sleep(0.3)
    raise AssertionError(f"job {job_id} did not finish in {timeout_s} s: {job}")


def copy_data_dir(source: Path, target: Path) -> None:
    """A consistent copy of a live server's data: SQLite's online backup and the files."""
    target.mkdir(parents=True)
    with (
        sqlite3.connect(source / "pandr.sqlite3") as src,
        sqlite3.connect(target / "pandr.sqlite3") as dst,
    ):
        src.backup(dst)
    shutil.copytree(source / "checkpoints", target / "checkpoints")


def post_tiny_dataset(client: PandrClient, name: str, episodes_per_pair: int = 3) -> str:
    """Dataset `name` of DOMAIN, synthetic (no collection): 2 train variants x a collector
    policy of each x `episodes_per_pair` seeds of 40 random steps. What a training job
    needs of a dataset where how it learns does not matter."""
    spec = get_domain(DOMAIN)
    rng = np.random.default_rng(0)
    weights = safetensors.numpy.save({"w": np.ones(2, np.float32)})
    variants = spec.train_variants[:2]
    client.create_dataset(name, DOMAIN)
    policies = [
        client.create_policy(DOMAIN, v, {"hidden": [4]}, weights, name=f"{name}/p{v}")
        for v in variants
    ]
    params = {v: spec.variant(v).params for v in variants}
    client.post_episodes(
        name,
        [
            random_episode(rng, spec, 40, variant=v, params=params[v], policy=p, seed=seed)
            for v in variants
            for p in policies
            for seed in range(episodes_per_pair)
        ],
    )
    return name


def job_files(server: LiveServer, job_id: int) -> list[str]:
    """Checkpoint files (final or temporary) of the job, `model-<job>-*` by name."""
    return sorted(
        p.name
        for p in (server.data_dir / "checkpoints").iterdir()
        if p.name.lstrip(".").startswith(f"model-{job_id}-")
    )
