"""Oracles that start from the train collectors: PPO fine-tuned on the test variant.

A test-variant collector is the benchmark's oracle ("PPO trained on the test environment").
Trained from scratch, PPO can settle on the first gait that pays and end below a train
collector that learned more elsewhere (swimmer-fluid: a current that helps makes drifting
pay at once), and then the oracle is no upper bound. With a preset's
`oracle_start="best-train"` each oracle instead:

1. scores every train collector on its test variant (its own evaluation seeds),
2. starts PPO from the best one (actor weights and observation statistics; a fresh critic),
3. fine-tunes it with the preset's steps, and
4. keeps the fine-tuned actor, or the start where fine-tuning ended below it.

So an oracle is never below the best train collector on its variant's evaluation episodes.
Loading a start into PPO (2.) is `training.warm_start`, beside its inverse `actor_from_sb3`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from shared.policy import Actor, actor_from_safetensors


@dataclass(frozen=True)
class StartCandidate:
    """A train collector an oracle may start from."""

    variant: int
    weights: bytes
    architecture: dict[str, Any]
    training_steps: int  # what its observation statistics were averaged over

    def actor(self) -> Actor:
        actor = actor_from_safetensors(self.weights, self.architecture)
        if not isinstance(actor, Actor):
            raise ValueError(f"collector v{self.variant}: an oracle starts from an actor")
        return actor


def best_start(returns: dict[int, float]) -> int:
    """The candidate with the highest return (the lowest variant among equals)."""
    return max(sorted(returns), key=lambda variant: returns[variant])


def describe_start(start: dict[str, Any]) -> str:
    """An oracle's stats `start`, in one line: where it started, what fine-tuning gave."""
    return (
        f"from v{start['variant']} ({start['return_mean']:.4g}); fine-tuned "
        f"{start['fine_tuned_return_mean']:.4g}, kept {start['kept']}"
    )


def keep_better(
    fine_tuned: tuple[bytes, dict[str, Any]],
    candidate: StartCandidate,
    evaluation: dict[str, Any],
    returns: dict[int, np.ndarray],
) -> tuple[bytes, dict[str, Any], dict[str, Any], dict[str, Any]]:
    """An oracle's result: the fine-tuned actor, or its start where that returned more on
    the same evaluation episodes; with what it was chosen from (the stats' `oracle_start`
    and `start`)."""
    start = returns[candidate.variant]
    kept_start = float(start.mean()) > evaluation["return_mean"]
    record = {
        "oracle_start": "best-train",
        "start": {
            "variant": candidate.variant,
            "return_mean": float(start.mean()),
            "fine_tuned_return_mean": evaluation["return_mean"],
            "kept": "start" if kept_start else "fine-tuned",
            "candidates": {str(v): float(r.mean()) for v, r in sorted(returns.items())},
        },
    }
    if not kept_start:
        return fine_tuned[0], fine_tuned[1], evaluation, record
    evaluation = {
        **evaluation,
        "return_mean": float(start.mean()),
        "return_std": float(start.std()),
    }
    return candidate.weights, candidate.architecture, evaluation, record
