"""Names for the worker processes both sides fork: a forked child keeps its parent's
command line (a forkserver's), so `ps -o comm`, `top` and /proc/PID/comm show this instead."""

from __future__ import annotations

from pathlib import Path

NAME_LIMIT = 15  # bytes the kernel keeps of a process name (TASK_COMM_LEN - 1)


def set_process_name(name: str) -> None:
    """Name this process (Linux; elsewhere, where /proc is absent, nothing changes)."""
    try:
        Path("/proc/self/comm").write_text(name[:NAME_LIMIT])
    except OSError:
        pass
