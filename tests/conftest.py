"""Shared fixtures: real `server serve` processes on free loopback ports.

- `live_server` (session): one server for the whole run; tests share it, so give
  datasets unique names (`unique_name`).
- `server_factory` (function): `server_factory(env={...})` starts a fresh server with
  its own data dir; all are stopped when the test ends.
- `smoke_dataset`, `smoke_models` (session): a smoke collection of spaceship-charge on
  `live_server` and one smoke model each of pandr, pdvf and pandr-c (seed 0), shared by every test
  that asks (helpers in tests/integration/conftest.py).

LiveServer (benchmarks/live_server.py, shared with the benchmarks) has `.url`, `.data_dir`,
`.env`, `.client()`, `.stop()`, `.kill()` (SIGKILL), `.start()`, `.restart()` (same port and
data dir) and `.log()`.
"""

from __future__ import annotations

import re
import uuid
from collections.abc import Iterator, Mapping
from pathlib import Path

import pytest

from benchmarks.live_server import LiveServer
from tests.integration.conftest import DOMAIN, SMOKE_DATASET, run_client, wait_for_job


class ServerFactory:
    def __init__(self, root: Path) -> None:
        self.root = root
        self.servers: list[LiveServer] = []

    def __call__(self, env: Mapping[str, str] | None = None, start: bool = True) -> LiveServer:
        data_dir = self.root / f"server-{len(self.servers)}"
        server = LiveServer(data_dir, env)
        self.servers.append(server)
        return server.start() if start else server

    def stop_all(self) -> None:
        for server in self.servers:
            server.stop()


@pytest.fixture(scope="session")
def live_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    factory = ServerFactory(tmp_path_factory.mktemp("live-server"))
    try:
        yield factory()
    finally:
        factory.stop_all()


@pytest.fixture
def server_factory(tmp_path: Path) -> Iterator[ServerFactory]:
    factory = ServerFactory(tmp_path)
    try:
        yield factory
    finally:
        factory.stop_all()


@pytest.fixture
def unique_name(request: pytest.FixtureRequest):
    """unique_name("prefix") -> a dataset name no other test uses."""
    def make(prefix: str = "ds") -> str:
        test = re.sub(r"[^A-Za-z0-9._-]+", "-", request.node.name)[:40]
        return f"{prefix}-{test}-{uuid.uuid4().hex[:8]}"
    return make


@pytest.fixture(scope="session")
def smoke_dataset(live_server) -> str:
    done = run_client("collect", "--domain", DOMAIN, "--preset", "smoke", "--dataset",
                      SMOKE_DATASET, "--server", live_server.url, "--quiet")
    assert done.returncode == 0, done.stdout + done.stderr
    return SMOKE_DATASET


@pytest.fixture(scope="session")
def smoke_models(live_server, smoke_dataset) -> dict[str, dict]:
    """One finished smoke model per algorithm name in ("pandr", "pdvf", "pandr-c"), by job."""
    client = live_server.client()
    jobs = {algo: client.submit_job(smoke_dataset, algo, seed=0, preset="smoke")
            for algo in ("pandr", "pdvf", "pandr-c")}
    return {algo: wait_for_job(client, job["id"]) for algo, job in jobs.items()}
