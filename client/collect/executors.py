"""Executors: run whole units (one collector's training, one pair's rollouts) in parallel.

`LocalExecutor` is a process pool on this machine; `RayExecutor` runs the same unit
functions as Ray tasks on a local Ray or an existing cluster. Both keep at most one
unit per worker in flight, retry a failed unit once, and report it if it fails again;
the other units carry on. Results come back to the driver, which alone talks to the
server, so a killed worker cannot leave anything on the server.
"""

from __future__ import annotations

import multiprocessing
import os
import secrets
import signal
import sys
import tempfile
import threading
import time
import traceback
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from typing import Any

from shared.processes import become_forked_worker

MAX_ATTEMPTS = 2  # the first try and one retry
# What the units import (torch, stable-baselines3, MuJoCo) and torch._dynamo, which
# torch.optim imports at an optimiser's first step. The pool's workers fork from a
# forkserver that has imported them once (a fresh pool, after a worker died, forks from
# the same one), instead of each importing them anew.
WORKER_PRELOAD = ["client.collect.training", "client.collect.rollout", "torch._dynamo"]
POOL_WORKER_NAME = "pandr-collect"  # what ps shows for a pool worker (shared.processes)
# One BLAS/torch thread per worker: the workers are the parallelism, and threads would
# also make floating-point sums depend on the machine's core count.
_SINGLE_THREAD_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


@dataclass
class UnitOutcome:
    """What became of one unit: its result (None if every attempt failed) and the errors."""

    job: Any
    result: Any = None
    errors: list[str] = field(default_factory=list)
    ok: bool = True

    @property
    def attempts(self) -> int:
        return len(self.errors) + (1 if self.ok else 0)

    @property
    def error(self) -> str | None:
        return None if self.ok else self.errors[-1]


class Executor(ABC):
    """Runs `fn(job)` for every job, at most `capacity` at a time, retrying failures once."""

    name = "executor"
    capacity: int = 1

    def run(
        self, fn: Callable[[Any], Any], jobs: Iterable[Any], ordered: bool = False
    ) -> Iterator[UnitOutcome]:
        """Yield one outcome per job, in order of completion, or with `ordered` in the
        jobs' order (an outcome waits for those before it; the units still run
        `capacity` at a time). Collection is ordered: what it stores, and so the ids the
        server gives, then come out the same whichever worker finishes first."""
        outcomes = self._outcomes(fn, list(jobs))
        if not ordered:
            yield from (outcome for _, outcome in outcomes)
            return
        done: dict[int, UnitOutcome] = {}
        following = 0
        for index, outcome in outcomes:
            done[index] = outcome
            while following in done:
                yield done.pop(following)
                following += 1

    def _outcomes(
        self, fn: Callable[[Any], Any], jobs: list[Any]
    ) -> Iterator[tuple[int, UnitOutcome]]:
        """(job index, outcome) per job, in order of completion, retrying failures once."""
        waiting = list(enumerate(jobs))
        waiting.reverse()
        in_flight: dict[Any, tuple[int, Any, list[str]]] = {}  # handle -> (index, job, errors)
        retries: list[tuple[int, Any, list[str]]] = []
        while waiting or retries or in_flight:
            while (retries or waiting) and len(in_flight) < self.capacity:
                index, job, errors = retries.pop() if retries else (*waiting.pop(), [])
                in_flight[self._submit(fn, job)] = (index, job, errors)
            for handle, result, error in self._wait_any(list(in_flight)):
                index, job, errors = in_flight.pop(handle)
                if error is None:
                    yield index, UnitOutcome(job, result=result, errors=errors)
                    continue
                errors = [*errors, error]
                if len(errors) < MAX_ATTEMPTS:
                    retries.append((index, job, errors))
                else:
                    yield index, UnitOutcome(job, errors=errors, ok=False)

    @abstractmethod
    def _submit(self, fn: Callable[[Any], Any], job: Any) -> Any: ...

    @abstractmethod
    def _wait_any(self, handles: list[Any]) -> list[tuple[Any, Any, str | None]]:
        """Block until at least one handle is done; (handle, result, error) for each done."""

    @abstractmethod
    def cancel(self) -> None:
        """Stop everything now (Ctrl-C): pending units are dropped, running ones killed."""

    @abstractmethod
    def close(self) -> None: ...

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, exc_type: object, *_exc: object) -> None:
        # On an error, running units are not waited for: their results would go nowhere.
        if exc_type is not None:
            self.cancel()
        self.close()


def _init_worker() -> None:
    # Ctrl-C reaches the whole process group; the driver alone decides what stops.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    become_forked_worker(POOL_WORKER_NAME)
    threading.Thread(target=_exit_with_driver, args=(os.getppid(),), daemon=True).start()
    import torch

    torch.set_num_threads(1)


def _exit_with_driver(parent_pid: int, every_s: float = 1.0) -> None:
    """A worker whose driver died (kill -9, OOM) would finish its unit for nobody: the
    pool only notices between units. Its parent is the forkserver, which exits with the
    driver: exit as soon as the worker is re-parented."""
    while os.getppid() == parent_pid:
        time.sleep(every_s)
    os._exit(1)


class LocalExecutor(Executor):
    """A pool of `workers` processes on this machine, forked from a forkserver."""

    name = "local"

    def __init__(self, workers: int = 2) -> None:
        if workers < 1:
            raise ValueError(f"workers: must be >= 1, got {workers}")
        for key, value in _SINGLE_THREAD_ENV.items():
            os.environ.setdefault(key, value)
        self.capacity = workers
        self._pool = self._new_pool()
        self._owner: dict[Future, ProcessPoolExecutor] = {}

    def _new_pool(self) -> ProcessPoolExecutor:
        context = multiprocessing.get_context("forkserver")
        context.set_forkserver_preload(WORKER_PRELOAD)
        return ProcessPoolExecutor(
            max_workers=self.capacity, mp_context=context, initializer=_init_worker
        )

    def _submit(self, fn: Callable[[Any], Any], job: Any) -> Future:
        try:
            future = self._pool.submit(fn, job)
        except BrokenProcessPool:
            # A worker died after the last wait saw its unit done: the units still in
            # flight fail with the old pool (and are retried); new ones go to a fresh pool.
            self._replace_pool()
            future = self._pool.submit(fn, job)
        self._owner[future] = self._pool
        return future

    def _replace_pool(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)
        self._pool = self._new_pool()

    def _wait_any(self, handles: list[Future]) -> list[tuple[Any, Any, str | None]]:
        done, _ = wait(handles, return_when=FIRST_COMPLETED)
        outcomes: list[tuple[Any, Any, str | None]] = []
        broken = False
        for future in done:
            owner = self._owner.pop(future)
            error = future.exception()
            if error is None:
                outcomes.append((future, future.result(), None))
                continue
            broken |= isinstance(error, BrokenProcessPool) and owner is self._pool
            outcomes.append((future, None, _describe(error)))
        if broken:
            # A worker died (killed, out of memory): every unit in flight failed with it.
            # A fresh pool runs the retries.
            self._replace_pool()
        return outcomes

    def cancel(self) -> None:
        # The pool has no public way to stop a running unit (terminate_workers() came in
        # Python 3.14): terminate its worker processes, which ignore SIGINT themselves.
        processes = list((getattr(self._pool, "_processes", None) or {}).values())
        self._pool.shutdown(wait=False, cancel_futures=True)
        # A Ctrl-C that lands while the pool spawns a worker leaves it started but not yet in
        # the pool's table; left alive, the interpreter's exit would wait on it for ever.
        processes += [p for p in multiprocessing.active_children() if p not in processes]
        for process in processes:
            process.terminate()
        for process in processes:
            process.join(timeout=5)

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


class RayExecutor(Executor):
    """The same units as Ray tasks (1 CPU each), on a local Ray or the cluster at `address`.

    A local Ray gets `workers` CPUs, no dashboard, its files under a fresh temp dir, and
    token authentication (Ray 2.60's default for a local cluster) with a token made for
    this run and kept in this process's environment, so nothing is written to ~/.ray.
    On a cluster, Ray's own token lookup applies (RAY_AUTH_TOKEN, ~/.ray/auth_token).
    """

    name = "ray"

    def __init__(self, workers: int = 2, address: str | None = None) -> None:
        if workers < 1:
            raise ValueError(f"workers: must be >= 1, got {workers}")
        self._temp_dir: tempfile.TemporaryDirectory[str] | None = None
        self._ray = _import_ray_for(address)
        env_vars = dict(_SINGLE_THREAD_ENV)
        if address is None:
            # Short path: Ray's unix sockets live under it.
            self._temp_dir = tempfile.TemporaryDirectory(prefix="pandr-ray-", dir="/tmp")
            # Ray nices its workers to 15 by default: on a machine busy with other work
            # they then got a tenth of a core each (training ran 15x slower than locally).
            self._ray.init(
                num_cpus=workers,
                include_dashboard=False,
                log_to_driver=False,
                _temp_dir=self._temp_dir.name,
                runtime_env={"env_vars": env_vars},
                _system_config={"worker_niceness": 0},
            )
            self.capacity = workers
        else:
            self._ray.init(address=address, log_to_driver=False, runtime_env={"env_vars": env_vars})
            cluster_cpus = int(self._ray.cluster_resources().get("CPU", workers))
            self.capacity = max(workers, cluster_cpus)
        self._remote: dict[Callable[[Any], Any], Any] = {}

    def _submit(self, fn: Callable[[Any], Any], job: Any) -> Any:
        if fn not in self._remote:
            self._remote[fn] = self._ray.remote(num_cpus=1, max_retries=0)(_ray_unit(fn))
        return self._remote[fn].remote(job)

    def _wait_any(self, handles: list[Any]) -> list[tuple[Any, Any, str | None]]:
        ready, _ = self._ray.wait(handles, num_returns=1)
        outcomes: list[tuple[Any, Any, str | None]] = []
        for ref in ready:
            try:
                outcomes.append((ref, self._ray.get(ref), None))
            except Exception as error:  # a task's exception, or its worker's death
                outcomes.append((ref, None, _describe(error)))
        return outcomes

    def cancel(self) -> None:
        self._ray.shutdown()
        self._cleanup()

    def close(self) -> None:
        if self._ray.is_initialized():
            self._ray.shutdown()
        self._cleanup()

    def _cleanup(self) -> None:
        if self._temp_dir is not None:
            self._temp_dir.cleanup()
            self._temp_dir = None


def _ray_unit(fn: Callable[[Any], Any]) -> Callable[[Any], Any]:
    def unit(job: Any) -> Any:
        _init_torch_threads()
        return fn(job)

    unit.__name__ = unit.__qualname__ = getattr(fn, "__name__", "unit")
    return unit


def _init_torch_threads() -> None:
    import torch

    torch.set_num_threads(1)


def _import_ray_for(address: str | None) -> Any:
    """Import ray, after choosing its auth mode (Ray reads it when first imported)."""
    if address is None and "RAY_AUTH_MODE" not in os.environ:
        os.environ["RAY_AUTH_MODE"] = "token"
        os.environ.setdefault("RAY_AUTH_TOKEN", secrets.token_hex(32))
        if "ray" in sys.modules:
            # re-read the auth mode already cached (ray/_raylet.pyi omits Config)
            from ray._raylet import Config  # type: ignore[attr-defined]

            Config.initialize("")
    try:
        import ray
    except ImportError as error:
        raise RuntimeError(
            "executor ray: ray is not installed (pip install 'pandr[ray]')"
        ) from error
    return ray


def _describe(error: BaseException) -> str:
    lines = traceback.format_exception_only(type(error), error)
    return "".join(lines).strip().splitlines()[-1][:500]


def make_executor(kind: str, workers: int = 2, ray_address: str | None = None) -> Executor:
    if kind == "local":
        if ray_address is not None:
            raise ValueError("ray-address: only with --executor ray")
        return LocalExecutor(workers)
    if kind == "ray":
        return RayExecutor(workers, ray_address)
    raise ValueError(f"executor: unknown {kind!r} (known: local, ray)")
