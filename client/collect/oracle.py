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
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from shared.policy import OBS_MEAN, OBS_VAR, Actor, actor_from_safetensors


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


def warm_start(model: PPO, env: VecEnv, candidate: StartCandidate) -> None:
    """Load the candidate's actor into the PPO policy, and its frozen observation statistics
    into the env's VecNormalize (weighted by the steps they came from, so they move as
    slowly as they would have in the candidate's own training)."""
    actor = candidate.actor()
    policy = model.policy
    linears = [m for m in policy.mlp_extractor.policy_net if isinstance(m, torch.nn.Linear)]
    action_net = policy.action_net
    assert isinstance(action_net, torch.nn.Linear)  # SB3's for a Box action space
    if [layer.out_features for layer in linears] != list(actor.config.hidden):
        raise ValueError(
            f"collector v{candidate.variant}: hidden layers {actor.config.hidden} do not "
            f"match the PPO policy's {[layer.out_features for layer in linears]}"
        )
    with torch.no_grad():
        for i, layer in enumerate(linears):
            layer.weight.copy_(torch.from_numpy(actor.tensors[f"hidden.{i}.weight"]))
            layer.bias.copy_(torch.from_numpy(actor.tensors[f"hidden.{i}.bias"]))
        action_net.weight.copy_(torch.from_numpy(actor.tensors["mean.weight"]))
        action_net.bias.copy_(torch.from_numpy(actor.tensors["mean.bias"]))
    _load_statistics(env, actor, candidate)


def _load_statistics(env: VecEnv, actor: Actor, candidate: StartCandidate) -> None:
    normalizer = env if isinstance(env, VecNormalize) else None
    if (normalizer is not None and normalizer.norm_obs) != actor.config.normalises:
        raise ValueError(
            f"collector v{candidate.variant}: observation normalisation differs between "
            "the collector and the oracle's training env"
        )
    if normalizer is None or not normalizer.norm_obs:
        return
    statistics = normalizer.obs_rms
    assert isinstance(statistics, RunningMeanStd)  # one, for a Box space
    statistics.mean = np.array(actor.tensors[OBS_MEAN], dtype=np.float64)
    statistics.var = np.array(actor.tensors[OBS_VAR], dtype=np.float64)
    statistics.count = float(max(candidate.training_steps, 1))
    if actor.config.obs_clip is not None:
        normalizer.clip_obs = actor.config.obs_clip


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
