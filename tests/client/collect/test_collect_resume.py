"""Finished collector trainings survive a stopped `client collect` on the client's disk, and
a rerun of the same plan resumes from them instead of training again."""

from __future__ import annotations

import dataclasses

import pytest

from client.collect.executors import LocalExecutor
from client.collect.presets import PPO_SETTINGS
from client.collect.resume import TrainedCollectors
from client.collect.runner import CollectProgress, CollectReport, _run_collector_jobs
from client.collect.units import CollectorJob, train_collector

pytestmark = pytest.mark.slow

TINY_SHIP = dataclasses.replace(
    PPO_SETTINGS["spaceship-charge"], n_envs=16, n_steps=32, batch_size=256
)
JOB = CollectorJob(
    "spaceship-charge",
    3,
    seed=1,
    ppo_steps=1000,
    eval_episodes=2,
    preset="smoke",
    settings=TINY_SHIP,
    snapshots=1,
)


def test_a_stored_training_loads_back_for_exactly_its_job(tmp_path) -> None:
    trained = TrainedCollectors(tmp_path / "run")
    result = train_collector(JOB)
    trained.save(JOB, result)
    back = trained.load(JOB)
    assert back is not None
    assert (back.weights, back.architecture, back.stats) == (
        result.weights,
        result.architecture,
        result.stats,
    )
    assert [(s.index, s.weights, s.stats) for s in back.snapshots] == [
        (s.index, s.weights, s.stats) for s in result.snapshots
    ]
    # another seed, step budget or attempt is another job: not resumed from this one
    assert trained.load(dataclasses.replace(JOB, seed=2)) is None
    assert trained.load(dataclasses.replace(JOB, ppo_steps=2000)) is None
    assert trained.load(dataclasses.replace(JOB, attempt=1)) is None
    trained.clear()
    assert trained.load(JOB) is None and not (tmp_path / "run").exists()


def test_a_half_written_training_is_not_resumed(tmp_path) -> None:
    trained = TrainedCollectors(tmp_path)
    trained.save(JOB, train_collector(JOB))
    (tmp_path / "v3-a0.actor").unlink()  # the weights went missing
    assert trained.load(JOB) is None


def test_the_runner_trains_only_what_no_stopped_run_finished(tmp_path) -> None:
    trained = TrainedCollectors(tmp_path)
    other = dataclasses.replace(JOB, variant=4, snapshots=0)
    kept = train_collector(JOB)
    trained.save(JOB, kept)
    report = CollectReport("resume")
    with LocalExecutor(workers=1) as pool, CollectProgress(enabled=False) as progress:
        results = _run_collector_jobs(pool, [JOB, other], progress, report, trained)
    assert report.collectors_resumed == [3]
    assert results[3].weights == kept.weights
    assert results[4].stats["variant"] == 4
    # the fresh one was stored the moment it finished
    assert trained.load(other) is not None
