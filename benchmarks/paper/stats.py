"""Interval estimates as RL readers expect them (Agarwal et al., NeurIPS 2021), with rliable.

Scores are per (seed x test variant) cell, normalised by the domain's (random, oracle)
means: (return - random) / (oracle - random), the `normalised` score of docs/results.md
taken per cell, so their mean is that score. Per algorithm and selection: the mean and the
interquartile mean (IQM: the mean of the middle 50% of the cells) with 95% stratified-
bootstrap confidence intervals (seeds resampled within each variant, rliable's
StratifiedBootstrap, percentile method); between two algorithms the probability of
improvement P(X > Y) (Mann-Whitney, averaged over variants) with its interval; and the
mean of paired differences between two selections of the same models (same seeds and
variants) with its interval.

rliable's StratifiedBootstrap draws from NumPy's global generator whatever `random_state`
it is given (rliable 1.2), so `seeded` sets and restores the global state around each call.
"""

from __future__ import annotations

import logging
import warnings
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from typing import Any

import numpy as np

from benchmarks.paper.scores import normalised

REPS = 2000  # rliable's bootstrap (arch) costs about 2.5 ms a resample here
CONFIDENCE = 0.95
SEED = 0
Interval = dict[str, float]


@contextmanager
def seeded(seed: int) -> Iterator[None]:
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(state)


@contextmanager
def _quiet() -> Iterator[None]:
    """rliable logs every key at INFO and arch warns on degenerate (one-seed) resamples."""
    logger = logging.getLogger()
    level = logger.level
    logger.setLevel(max(level, logging.WARNING))
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            yield
    finally:
        logger.setLevel(level)


def score_matrix(
    cells: Mapping[str, Mapping[str, float]], variants: Sequence[str], low: float, high: float
) -> np.ndarray | None:
    """{seed: {variant: return}} -> (seeds, variants) normalised scores; None if undefined."""
    rows = []
    for seed in sorted(cells, key=int):
        row = [normalised(float(cells[seed][v]), low, high) for v in variants]
        if any(x is None for x in row):
            return None
        rows.append(row)
    return np.asarray(rows, dtype=np.float64) if rows else None


def _interval(point: float, bounds: np.ndarray) -> Interval:
    low, high = (float(x) for x in np.ravel(bounds))
    return {"point": float(point), "low": low, "high": high}


def iqm(scores: np.ndarray) -> float:
    from rliable import metrics

    return float(metrics.aggregate_iqm(scores))


def aggregate_intervals(scores: np.ndarray, reps: int = REPS, seed: int = SEED) -> dict[str, Any]:
    """Mean and IQM of a (runs, tasks) score matrix with stratified-bootstrap 95% CIs."""
    from rliable import library, metrics

    def both(x: np.ndarray) -> np.ndarray:
        return np.array([metrics.aggregate_mean(x), metrics.aggregate_iqm(x)])

    with seeded(seed), _quiet():
        points, intervals = library.get_interval_estimates(
            {"x": scores}, both, reps=reps, confidence_interval_size=CONFIDENCE
        )
    point, bounds = points["x"], intervals["x"]
    return {
        "mean": _interval(point[0], bounds[:, 0]),
        "iqm": _interval(point[1], bounds[:, 1]),
        "runs": int(scores.shape[0]),
        "tasks": int(scores.shape[1]),
    }


def improvement(x: np.ndarray, y: np.ndarray) -> float:
    """P(X > Y) + P(X = Y) / 2 per task (x[:, m] against y[:, m]), averaged over tasks:
    rliable's metrics.probability_of_improvement (Mann-Whitney U / (n_x n_y)) without
    scipy's per-call cost, which made its bootstrap take minutes."""
    greater = (x[:, None, :] > y[None, :, :]).mean(axis=(0, 1))
    ties = (x[:, None, :] == y[None, :, :]).mean(axis=(0, 1))
    return float(np.mean(greater + 0.5 * ties))


def probability_of_improvement(
    x: np.ndarray, y: np.ndarray, reps: int = REPS, seed: int = SEED
) -> Interval:
    """P(X > Y) averaged over tasks, each side resampled independently within tasks
    (rliable's StratifiedIndependentBootstrap)."""
    from rliable import library

    with seeded(seed), _quiet():
        points, intervals = library.get_interval_estimates(
            {"x,y": (x, y)}, improvement, reps=reps, confidence_interval_size=CONFIDENCE
        )
    return _interval(points["x,y"], intervals["x,y"])


def paired_difference(x: np.ndarray, y: np.ndarray, reps: int = REPS, seed: int = SEED) -> Interval:
    """The mean of x - y over paired (run, task) cells, with its stratified-bootstrap CI."""
    if x.shape != y.shape:
        raise ValueError(f"paired_difference: {x.shape} against {y.shape}")
    return aggregate_intervals(x - y, reps, seed)["mean"]
