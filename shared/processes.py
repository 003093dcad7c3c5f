"""What a worker process that both sides fork from a multiprocessing forkserver does first
(the server's training jobs, server/services/jobs.py; the collection's pool,
client/collect/executors.py)."""

from __future__ import annotations

import multiprocessing.forkserver
import os
from pathlib import Path

NAME_LIMIT = 15  # bytes the kernel keeps of a process name (TASK_COMM_LEN - 1)


def become_forked_worker(name: str) -> None:
    """Name this process and let go of the forkserver it was forked from.

    A forked child keeps the forkserver's command line, so `ps -o comm`, `top` and
    /proc/PID/comm show `name` instead (Linux; elsewhere the name is left). Every forked
    child also inherits the write end of the forkserver's "alive" pipe: held, it keeps the
    forkserver, this process's parent, alive after its own parent (a server, a collection
    driver) died, for as long as this child runs, and the child never sees its parent
    change. A worker forks nothing, so it closes it."""
    try:
        Path("/proc/self/comm").write_text(name[:NAME_LIMIT])
    except OSError:
        pass
    alive = getattr(multiprocessing.forkserver._forkserver, "_forkserver_alive_fd", None)
    if alive is not None:
        os.close(alive)
