"""The local executor: real spawned worker processes, retries, failures, a killed worker."""

from __future__ import annotations

import multiprocessing
import os
import subprocess
import sys
import time
from pathlib import Path

import collect_units
import pytest

from client.collect.executors import LocalExecutor, make_executor

pytestmark = pytest.mark.slow

REPO_ROOT = Path(__file__).resolve().parents[3]


@pytest.fixture(scope="module")
def executor():
    with LocalExecutor(workers=2) as pool:
        yield pool


def test_runs_every_unit_once(executor: LocalExecutor) -> None:
    outcomes = list(executor.run(collect_units.square, range(7)))
    assert sorted(o.result for o in outcomes) == [x * x for x in range(7)]
    assert all(o.ok and o.attempts == 1 and o.errors == [] for o in outcomes)


def test_ordered_outcomes_come_in_the_jobs_order_whoever_finishes_first(
    executor: LocalExecutor,
) -> None:
    jobs = [0.6, 0.0, 0.3, 0.0, 0.0]
    finished = [o.result for o in executor.run(collect_units.sleep_then, jobs)]
    assert finished != jobs  # the slow first unit finishes after the quick ones
    assert [o.result for o in executor.run(collect_units.sleep_then, jobs, ordered=True)] == jobs
    outcomes = list(executor.run(collect_units.fail_on_negative, [-1, 2, 3], ordered=True))
    assert [o.job for o in outcomes] == [-1, 2, 3]  # a retried failure keeps its place
    assert not outcomes[0].ok and outcomes[0].attempts == 2


def test_a_failing_unit_is_retried_once_then_reported_and_others_carry_on(
    executor: LocalExecutor,
) -> None:
    outcomes = {o.job: o for o in executor.run(collect_units.fail_on_negative, [1, -2, 3, 4])}
    assert [outcomes[x].result for x in (1, 3, 4)] == [1, 3, 4]
    failed = outcomes[-2]
    assert not failed.ok and failed.result is None and failed.attempts == 2
    assert failed.error == "ValueError: negative input -2" == failed.errors[0]


def test_a_unit_failing_once_succeeds_on_its_retry(executor: LocalExecutor, tmp_path: Path) -> None:
    (outcome,) = executor.run(collect_units.fail_once, [str(tmp_path / "marker")])
    assert outcome.ok and outcome.result == "second attempt" and outcome.attempts == 2
    assert "first attempt fails" in outcome.errors[0]


def test_a_killed_worker_costs_one_retry(tmp_path: Path) -> None:
    with LocalExecutor(workers=2) as pool:
        jobs = [str(tmp_path / "marker")]
        outcomes = list(pool.run(collect_units.die_once, jobs))
        assert [o.result for o in outcomes] == ["recovered"]
        assert outcomes[0].attempts == 2 and "BrokenProcessPool" in outcomes[0].errors[0]
        # The pool was rebuilt: later units run normally.
        assert sorted(o.result for o in pool.run(collect_units.square, [2, 3])) == [4, 9]


def test_cancel_stops_running_units_at_once() -> None:
    pool = LocalExecutor(workers=2)
    outcomes = pool.run(collect_units.sleep_then, [0.0, 60.0, 60.0, 60.0])
    assert next(outcomes).result == 0.0
    start = time.monotonic()
    pool.cancel()
    assert time.monotonic() - start < 10


def test_cancel_also_stops_a_worker_the_pool_has_not_registered_yet() -> None:
    # Ctrl-C can land between a worker's start and its entry in the pool's table; the exit
    # of the interpreter would then wait on that worker for ever.
    pool = LocalExecutor(workers=1)
    stray = multiprocessing.get_context("spawn").Process(target=time.sleep, args=(60,))
    stray.start()
    pool.cancel()
    pool.close()
    assert not stray.is_alive()


def test_make_executor_checks_its_arguments() -> None:
    with pytest.raises(ValueError, match="executor"):
        make_executor("threads")
    with pytest.raises(ValueError, match="ray-address"):
        make_executor("local", ray_address="10.0.0.1:6379")
    with pytest.raises(ValueError, match="workers"):
        LocalExecutor(workers=0)


DRIVER = """
import sys, time
sys.path.insert(0, {units!r})
import collect_units
from client.collect.executors import LocalExecutor
pool = LocalExecutor(workers=1)
for outcome in pool.run(collect_units.record_pid_then_sleep, [{marker!r}]):
    pass
"""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    stat = Path(f"/proc/{pid}/stat")
    return not stat.exists() or stat.read_text().split()[2] != "Z"  # a zombie has exited


def test_workers_exit_when_the_driver_is_killed(tmp_path: Path) -> None:
    marker = tmp_path / "worker.pid"
    script = DRIVER.format(units=str(Path(collect_units.__file__).parent), marker=str(marker))
    driver = subprocess.Popen([sys.executable, "-c", script], cwd=REPO_ROOT)
    try:
        deadline = time.monotonic() + 60
        while not marker.exists() or not marker.read_text():
            assert time.monotonic() < deadline, "the worker never started its unit"
            time.sleep(0.1)
        worker = int(marker.read_text())
        driver.kill()
        driver.wait()
        deadline = time.monotonic() + 10
        while _alive(worker) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not _alive(worker), "the worker outlived its killed driver"
    finally:
        driver.kill()
