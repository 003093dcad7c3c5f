"""A real `server serve` process on a free loopback port: the one harness that the
benchmarks (paper, serve, load, ingest) and the tests (tests/conftest.py) start servers with.

    with LiveServer(data_dir) as server:       # start, wait for /ready ... stop
        client = server.client()

A LiveServer has `.url`, `.data_dir`, `.env`, `.pid`, `.client()`, `.start()`, `.stop()`
(SIGTERM, then SIGKILL if it lingers), `.kill()` (SIGKILL, as a crash), `.restart()` (same
port and data dir) and `.log()`.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

import httpx

from client.api import PandrClient, http_client

REPO_ROOT = Path(__file__).resolve().parents[1]
HOST = "127.0.0.1"
SMOKE_DOMAIN = "spaceship-charge"
READY_TIMEOUT_S = 60.0
STOP_TIMEOUT_S = 15.0
# Settings a server must not inherit from the caller's shell: another database, a token,
# a Ray cluster.
CLEARED_ENV = ("PANDR_DATABASE_URL", "PANDR_TOKEN", "PANDR_MAX_BODY_BYTES", "PANDR_RAY_ADDRESS")


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind((HOST, 0))
        return sock.getsockname()[1]


def server_env(data_dir: Path, overrides: Mapping[str, str]) -> dict[str, str]:
    env = {key: value for key, value in os.environ.items() if key not in CLEARED_ENV}
    env.update({"PANDR_DATA_DIR": str(data_dir), "PYTHONUNBUFFERED": "1"})
    env.update(overrides)
    return env


class LiveServer:
    def __init__(
        self,
        data_dir: Path,
        env: Mapping[str, str] | None = None,
        port: int | None = None,
        args: Sequence[str] = (),
        log_path: Path | None = None,
    ) -> None:
        """`env`: variables over the cleaned environment; `args`: extra `server serve`
        options (e.g. --no-access-log); `log_path`: the server's stdout and stderr
        (default `<data_dir>-server.log` beside the data dir)."""
        self.data_dir = data_dir
        self.port = port or free_port()
        self.env = server_env(data_dir, env or {})
        self.args = list(args)
        self.log_path = log_path or data_dir.parent / f"{data_dir.name}-server.log"
        self.process: subprocess.Popen[bytes] | None = None
        self._clients: list[PandrClient] = []

    @property
    def url(self) -> str:
        return f"http://{HOST}:{self.port}"

    @property
    def pid(self) -> int | None:
        return None if self.process is None else self.process.pid

    def client(self, **kwargs) -> PandrClient:
        """A client of this server; `close_clients` closes every one handed out (they
        outlive restarts, so stop and kill leave them open)."""
        client = PandrClient(self.url, **kwargs)
        self._clients.append(client)
        return client

    def close_clients(self) -> None:
        for client in self._clients:
            client.close()
        self._clients.clear()

    def command(self) -> list[str]:
        return [
            sys.executable,
            "-m",
            "server.cli",
            "serve",
            "--host",
            HOST,
            "--port",
            str(self.port),
            *self.args,
        ]

    def start(self, timeout_s: float = READY_TIMEOUT_S) -> LiveServer:
        if self.process is not None and self.process.poll() is None:
            raise RuntimeError(f"server on {self.url} is already running")
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        log = open(self.log_path, "ab")  # noqa: SIM115 - the child process owns it
        try:
            self.process = subprocess.Popen(
                self.command(),
                cwd=REPO_ROOT,
                env=self.env,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        finally:
            log.close()
        self._wait_ready(timeout_s)
        return self

    def _wait_ready(self, timeout_s: float) -> None:
        assert self.process is not None
        deadline = time.monotonic() + timeout_s
        with http_client(timeout=2.0) as http:
            while time.monotonic() < deadline:
                if self.process.poll() is not None:
                    raise RuntimeError(
                        f"server exited with {self.process.returncode}:\n{self.log()}"
                    )
                try:
                    if http.get(f"{self.url}/ready").status_code == 200:
                        return
                except httpx.TransportError:
                    pass
                time.sleep(0.05)
        self.stop()
        raise TimeoutError(f"server on {self.url} not ready in {timeout_s} s:\n{self.log()}")

    def stop(self, timeout_s: float = STOP_TIMEOUT_S) -> None:
        """SIGTERM (uvicorn shuts down cleanly), SIGKILL if it lingers past `timeout_s`."""
        if self.process is None or self.process.poll() is not None:
            return
        self.process.send_signal(signal.SIGTERM)
        try:
            self.process.wait(timeout_s)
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

    def __enter__(self) -> LiveServer:
        return self.start() if self.process is None or self.process.poll() is not None else self

    def __exit__(self, *exc: object) -> None:
        self.stop()
        self.close_clients()


def collect_args(url: str, dataset: str, domain: str, preset: str, *extra: str) -> list[str]:
    """The arguments of `client collect --quiet` of `domain` at `preset` into `dataset` on
    the server at `url`, with `extra` options."""
    return [
        "collect",
        "--domain",
        domain,
        "--preset",
        preset,
        "--dataset",
        dataset,
        "--server",
        url,
        "--quiet",
        *extra,
    ]


def collect_command(url: str, dataset: str, domain: str, preset: str, *extra: str) -> list[str]:
    """`collect_args` as a command line for this interpreter."""
    return [sys.executable, "-m", "client.cli", *collect_args(url, dataset, domain, preset, *extra)]


def smoke_model(url: str, dataset: str, token: str | None = None, timeout_s: float = 900.0) -> int:
    """Collect the spaceship-charge smoke dataset into `dataset` (`client collect`) and
    train a pandr smoke model on it; returns the model id (the benchmarks' own server)."""
    command = collect_command(url, dataset, SMOKE_DOMAIN, "smoke")
    env = {**os.environ, **({"PANDR_TOKEN": token} if token else {})}
    subprocess.run(command, cwd=REPO_ROOT, check=True, env=env)
    with PandrClient(url, token=token) as client:
        job = client.submit_job(dataset, "pandr", preset="smoke")
        deadline = time.monotonic() + timeout_s
        while job["state"] in ("queued", "running"):
            if time.monotonic() > deadline:
                raise TimeoutError(f"job {job['id']} still {job['state']} after {timeout_s} s")
            time.sleep(0.5)
            job = client.get_job(job["id"])
    if job["state"] != "succeeded":
        raise RuntimeError(f"job {job['id']} {job['state']}: {job.get('error')}")
    return int(job["model"])
