"""Processes of a test's subprocesses, read from /proc (so that no psutil is needed)."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

from client.collect.executors import POOL_WORKER_NAME


def parent_pid(pid: int) -> int | None:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return int(stat.rsplit(")", 1)[1].split()[1])


def command_line(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def process_name(pid: int) -> str:
    """/proc/PID/comm: what shared.processes.become_forked_worker set, else the executable's."""
    try:
        return Path(f"/proc/{pid}/comm").read_text().strip()
    except OSError:
        return ""


def children_by_parent() -> dict[int, list[int]]:
    """One read of /proc: parent pid -> the pids of its children."""
    tree: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            tree.setdefault(parent_pid(int(entry.name)) or 0, []).append(int(entry.name))
    return tree


def below(pid: int, tree: dict[int, list[int]]) -> list[int]:
    """The processes below `pid` in `tree` (children, theirs, ...)."""
    found, stack = [], list(tree.get(pid, []))
    while stack:
        child = stack.pop()
        stack.extend(tree.get(child, []))
        found.append(child)
    return found


def descendants(pid: int, name: str) -> list[int]:
    """The processes below `pid` named `name` (process_name)."""
    return sorted(
        child for child in below(pid, children_by_parent()) if process_name(child) == name
    )


def is_gone(pid: int) -> bool:
    stat = Path(f"/proc/{pid}/stat")
    try:
        return stat.read_text().rsplit(")", 1)[1].split()[0] in ("Z", "X")
    except OSError:
        return True


def wait_until(condition, timeout_s: float, poll_s: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(poll_s)
    return False


def process_state(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return "X"


def kill_a_pool_worker(collector: subprocess.Popen) -> int:
    """SIGKILL one of the client's process-pool workers (not the forkserver they fork from,
    nor the resource tracker), one that is running (busy with a unit) if one shows up
    within a few seconds."""
    workers: list[int] = []

    def find(running_only: bool) -> bool:
        workers[:] = [
            pid
            for pid in descendants(collector.pid, POOL_WORKER_NAME)
            if not running_only or process_state(pid) == "R"
        ]
        return bool(workers) or collector.poll() is not None

    assert wait_until(lambda: find(False), 120), "the collector started no worker"
    wait_until(lambda: find(True), 10, poll_s=0.002)
    if not workers:
        find(False)
    assert workers, "the collection ended before a worker could be killed"
    os.kill(workers[-1], signal.SIGKILL)
    return workers[-1]
