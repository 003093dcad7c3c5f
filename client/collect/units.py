"""One collector's training as a unit of the collection: the records that cross between the
driver and a worker (plain data, no torch), and `train_collector`, the entry the executors
run, which imports the training stack (torch, stable-baselines3, client/collect/training.py)
only where it runs. So the driver of `client collect` never imports torch: it schedules,
uploads and reports, and its workers (forked from a forkserver that has imported the
training stack once, client/collect/executors.py) train.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from client.collect.oracle import StartCandidate
from client.collect.presets import PPOSettings
from client.collect.seeds import COLLECTOR, derive_seed


@dataclass(frozen=True)
class CollectorJob:
    domain: str
    variant: int
    seed: int
    ppo_steps: int
    eval_episodes: int
    preset: str
    settings: PPOSettings | None = None
    # PPO snapshots kept along the training, besides the final actor.
    snapshots: int = 0
    # 0: the first training; 1: the quality gate's retraining, with the next derived seed.
    attempt: int = 0
    # An oracle's: the train collectors it may start from (empty: PPO from scratch).
    starts: tuple[StartCandidate, ...] = ()

    @property
    def key(self) -> tuple[int, int]:
        return (self.variant, self.attempt)

    def label(self) -> str:
        kind = "oracle" if self.starts else "collector"
        return f"{kind} v{self.variant}" + (f" (retrain {self.attempt})" if self.attempt else "")

    @property
    def ppo_seed(self) -> int:
        # Attempt 0 keeps the derivation collectors were always trained with.
        parts = (self.variant,) if self.attempt == 0 else (self.variant, self.attempt)
        return derive_seed(self.seed, COLLECTOR, *parts)


@dataclass
class Snapshot:
    """A PPO snapshot of a collector's training: an actor of its own."""

    index: int  # 1..snapshots, in training order
    weights: bytes
    architecture: dict[str, Any]
    stats: dict[str, Any]


@dataclass
class CollectorResult:
    domain: str
    variant: int
    weights: bytes
    architecture: dict[str, Any]
    stats: dict[str, Any]
    snapshots: list[Snapshot] = field(default_factory=list)

    @property
    def steps(self) -> int:
        return int(self.stats["training_steps"])

    @property
    def improvement(self) -> float:
        """Own-variant return minus the random policy's (what the quality gate compares)."""
        return float(self.stats["return_mean"] - self.stats["random_return_mean"])


def train_collector(job: CollectorJob) -> CollectorResult:
    """Train the job's collector here (client/collect/training.py)."""
    from client.collect.training import train_and_evaluate

    return train_and_evaluate(job)
