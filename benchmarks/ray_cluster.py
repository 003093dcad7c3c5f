"""A throwaway Ray head on this machine, for tests and benchmarks (like benchmarks/postgres.py).

    with RayHead(cpus=2) as head:
        LiveServer(data_dir, {"PANDR_RAY_ADDRESS": head.address, **head.client_env()})

`ray start --head --block` in a session of its own, every port free on this machine
(nothing of another Ray here is touched), its files under a fresh short temp dir (Ray's
unix sockets live there), a token made for it (Ray 2.61 refuses to start a head without
one), no dashboard, an object store of 100 MB and workers at niceness 0 (Ray's default
15 starves them on a busy machine, docs/collection.md). `stop()` sends SIGTERM to that
command, which stops what it started, then SIGKILLs whatever of its session is left.
"""

from __future__ import annotations

import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

STARTED = "Ray runtime started"
STOP_TIMEOUT_S = 30.0


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def ray_command() -> str:
    beside = Path(sys.executable).with_name("ray")
    found = str(beside) if beside.exists() else shutil.which("ray")
    if found is None:
        raise FileNotFoundError("no `ray` command: pip install 'pandr[ray]'")
    return found


class RayHead:
    def __init__(self, cpus: int = 1) -> None:
        self.cpus = cpus
        self.port = free_port()
        self.token = secrets.token_hex(32)
        self.temp_dir = tempfile.mkdtemp(prefix="pandr-ray-", dir="/tmp")
        self.log_path = Path(self.temp_dir) / "head.log"
        self.process: subprocess.Popen[bytes] | None = None

    @property
    def address(self) -> str:
        return f"127.0.0.1:{self.port}"

    def client_env(self) -> dict[str, str]:
        """What a driver of this cluster needs in its environment."""
        return {"RAY_AUTH_TOKEN": self.token}

    def command(self) -> list[str]:
        ports = (
            "ray-client-server-port",
            "node-manager-port",
            "object-manager-port",
            "dashboard-agent-listen-port",
            "dashboard-agent-grpc-port",
            "runtime-env-agent-port",
            "metrics-export-port",
        )
        return [
            ray_command(),
            "start",
            "--head",
            "--block",
            f"--port={self.port}",
            *(f"--{name}={free_port()}" for name in ports),
            f"--num-cpus={self.cpus}",
            "--object-store-memory=100000000",
            "--include-dashboard=false",
            "--disable-usage-stats",
            f"--temp-dir={self.temp_dir}",
            '--system-config={"worker_niceness": 0}',
        ]

    def start(self, timeout_s: float = 180.0) -> RayHead:
        with open(self.log_path, "wb") as log:
            self.process = subprocess.Popen(
                self.command(),
                env={**os.environ, **self.client_env()},
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        deadline = time.monotonic() + timeout_s
        while STARTED not in self.log():
            if self.process.poll() is not None or time.monotonic() > deadline:
                self.stop()
                raise RuntimeError(f"the Ray head did not start:\n{self.log()}")
            time.sleep(0.2)
        return self

    def log(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""

    def stop(self) -> None:
        if self.process is not None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                pass
            for pid in session_members(self.process.pid):
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
            self.process.wait()
            self.process = None
        shutil.rmtree(self.temp_dir, ignore_errors=True)

    def __enter__(self) -> RayHead:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def session_members(sid: int) -> list[int]:
    """The live processes of session `sid` (from /proc: the Ray processes we started)."""
    members = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[3]) == sid and fields[0] not in ("Z", "X"):
            members.append(int(entry.name))
    return members
