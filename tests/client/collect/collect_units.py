"""Unit functions for the executor tests (importable by spawned worker processes)."""

from __future__ import annotations

import os
import time
from pathlib import Path


def square(x: int) -> int:
    return x * x


def fail_on_negative(x: int) -> int:
    if x < 0:
        raise ValueError(f"negative input {x}")
    return x


def die_once(marker: str) -> str:
    """Kill its own worker process on the first call, as an OOM kill would; succeed after."""
    path = Path(marker)
    if not path.exists():
        path.write_text("died")
        os._exit(9)
    return "recovered"


def fail_once(marker: str) -> str:
    path = Path(marker)
    if not path.exists():
        path.write_text("failed")
        raise RuntimeError("first attempt fails")
    return "second attempt"


def sleep_then(x: float) -> float:
    time.sleep(x)
    return x


def record_pid_then_sleep(path: str) -> None:
    """Write the worker's pid, then work for a minute (a unit that outlives its driver)."""
    Path(path).write_text(str(os.getpid()))
    time.sleep(60)
