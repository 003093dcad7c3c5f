"""Shared fixtures: real `server serve` processes on free loopback ports.

- `live_server` (session): one server for the whole run; tests share it, so give
  datasets unique names (`unique_name`).
- `server_factory` (function): `server_factory(env={...})` starts a fresh server with
  its own data dir; all are stopped when the test ends.
- `smoke_dataset`, `smoke_models` (session): a smoke collection of spaceship-charge on
  `live_server` and one smoke model each of pandr, pdvf and pandr-c (seed 0), shared by every test
  that asks (helpers in tests/integration/conftest.py).

A LiveServer has `.url`, `.data_dir`, `.env`, `.client()`, `.stop()`, `.kill()` (SIGKILL),
`.start()`, `.restart()` (same port and data dir) and `.log()`.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator, Mapping
from pathlib import Path

import httpx
import pytest

from client.api import PandrClient
from tests.integration.conftest import DOMAIN, SMOKE_DATASET, run_client, wait_for_job

REPO_ROOT = Path(__file__).resolve().parents[1]
HOST = "127.0.0.1"
READY_TIMEOUT_S = 60.0
STOP_TIMEOUT_S = 15.0
_CLEARED_ENV = ("PANDR_DATABASE_URL", "PANDR_TOKEN", "PANDR_MAX_BODY_BYTES")


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind((HOST, 0))
        return sock.getsockname()[1]


class LiveServer:
    def __init__(self, data_dir: Path, env: Mapping[str, str] | None = None,
                 port: int | None = None) -> None:
        self.data_dir = data_dir
        self.port = port or free_port()
        self.env = _server_env(data_dir, env or {})
        self.log_path = data_dir.parent / f"{data_dir.name}-server.log"
        self.process: subprocess.Popen[bytes] | None = None

    @property
    def url(self) -> str:
        return f"http://{HOST}:{self.port}"

    def client(self, **kwargs) -> PandrClient:
        return PandrClient(self.url, **kwargs)

    def command(self) -> list[str]:
        return [sys.executable, "-m", "server.cli", "serve", "--host", HOST,
                "--port", str(self.port)]

    def start(self, timeout_s: float = READY_TIMEOUT_S) -> LiveServer:
        if self.process is not None and self.process.poll() is None:
            raise RuntimeError(f"server on {self.url} is already running")
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        log = open(self.log_path, "ab")  # noqa: SIM115 - the child process owns it
        try:
            self.process = subprocess.Popen(self.command(), cwd=REPO_ROOT, env=self.env,
                                            stdout=log, stderr=subprocess.STDOUT,
                                            start_new_session=True)
        finally:
            log.close()
        self._wait_ready(timeout_s)
        return self

    def _wait_ready(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(f"server exited with {self.process.returncode}:\n{self.log()}")
            try:
                if httpx.get(f"{self.url}/ready", timeout=2.0).status_code == 200:
                    return
            except httpx.TransportError:
                pass
            time.sleep(0.05)
        self.stop()
        raise TimeoutError(f"server on {self.url} not ready in {timeout_s} s:\n{self.log()}")

    def stop(self) -> None:
        """SIGTERM (uvicorn shuts down cleanly), SIGKILL if it lingers."""
        if self.process is None or self.process.poll() is not None:
            return
        self.process.send_signal(signal.SIGTERM)
        try:
            self.process.wait(STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self.kill()

    def kill(self) -> None:
        """SIGKILL, as a crash would."""
        if self.process is None or self.process.poll() is not None:
            return
        self.process.kill()
        self.process.wait(STOP_TIMEOUT_S)

    def restart(self, hard: bool = False) -> LiveServer:
        if hard:
            self.kill()
        else:
            self.stop()
        return self.start()

    def log(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""


def _server_env(data_dir: Path, overrides: Mapping[str, str]) -> dict[str, str]:
    env = {key: value for key, value in os.environ.items() if key not in _CLEARED_ENV}
    env.update({"PANDR_DATA_DIR": str(data_dir), "PYTHONUNBUFFERED": "1"})
    env.update(overrides)
    return env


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
