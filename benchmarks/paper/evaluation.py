"""Evaluation pieces of the paper benchmark: many policies rolled out in lockstep.

A *policy set* answers `act(observations (N, obs_dim), rows (N,)) -> actions (N, act_dim)`:
row r of the batch is acted on by policy `rows[r]` of the set. One set serves every
episode of a lockstep evaluation, so one forward pass serves all envs of a step:
- `DecodedSet`: one downloaded policy decoder with many z_pi (the GA candidates);
- `PolicyList`: independent policies (collectors, a random policy), grouped by row.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import numpy as np

from client import rollout
from shared.decoder import Decoder

EnvFactory = rollout.EnvFactory
LOCKSTEP_ENVS = 64


class PolicySet(Protocol):
    def __len__(self) -> int: ...

    def act(self, observations: np.ndarray, rows: np.ndarray) -> np.ndarray: ...


class SinglePolicy(Protocol):
    def act(self, observations: np.ndarray) -> np.ndarray: ...


def _linear(h: np.ndarray, weight_t: np.ndarray) -> np.ndarray:
    # einsum sums in a fixed order: a row's action does not depend on its batch.
    return np.einsum("ni,io->no", h, weight_t)


class DecodedSet:
    """phi_pi^dec(s, z_pi) for P embeddings at once (mirrors shared.decoder.DecodedPolicy:
    each z_pi's part of the first layer is folded into a per-row bias)."""

    def __init__(self, decoder: Decoder, z_pis: np.ndarray) -> None:
        config, tensors = decoder.config, decoder.tensors
        z = np.asarray(z_pis, dtype=np.float64).reshape(-1, config.z_dim)
        self._mean = tensors["obs_mean"].astype(np.float64)
        self._std = tensors["obs_std"].astype(np.float64)
        layers = [
            (
                tensors[f"net.{2 * i}.weight"].astype(np.float64).T,
                tensors[f"net.{2 * i}.bias"].astype(np.float64),
            )
            for i in range(len(config.hidden) + 1)
        ]
        first_w, first_b = layers[0]
        self._first_w = np.ascontiguousarray(first_w[: config.obs_dim])
        self._first_bias = first_b[None, :] + _linear(z, first_w[config.obs_dim :])
        self._rest = [(np.ascontiguousarray(w), b) for w, b in layers[1:]]
        low, high = np.asarray(config.action_low), np.asarray(config.action_high)
        self._mid, self._half = (high + low) / 2, (high - low) / 2

    def __len__(self) -> int:
        return self._first_bias.shape[0]

    def act(self, observations: np.ndarray, rows: np.ndarray) -> np.ndarray:
        h = (np.asarray(observations, dtype=np.float64) - self._mean) / self._std
        h = np.maximum(_linear(h, self._first_w) + self._first_bias[rows], 0.0)
        for weight_t, bias in self._rest[:-1]:
            h = np.maximum(_linear(h, weight_t) + bias, 0.0)
        weight_t, bias = self._rest[-1]
        return self._mid + np.tanh(_linear(h, weight_t) + bias) * self._half


class PolicyList:
    """Independent single policies; rows of the batch are grouped by policy."""

    def __init__(self, policies: Sequence[SinglePolicy]) -> None:
        self.policies = list(policies)

    def __len__(self) -> int:
        return len(self.policies)

    def act(self, observations: np.ndarray, rows: np.ndarray) -> np.ndarray:
        actions: np.ndarray | None = None
        for row in np.unique(rows):
            mask = rows == row
            chosen = np.asarray(self.policies[int(row)].act(observations[mask]), np.float64)
            if actions is None:
                actions = np.zeros((len(rows), chosen.shape[1]))
            actions[mask] = chosen
        assert actions is not None
        return actions


class RandomPolicy:
    """Uniform actions in the box, from its own seeded generator."""

    def __init__(self, low: np.ndarray, high: np.ndarray, seed: int) -> None:
        self.low = np.asarray(low, dtype=np.float64)
        self.high = np.asarray(high, dtype=np.float64)
        self.rng = np.random.default_rng(seed)

    def act(self, observations: np.ndarray) -> np.ndarray:
        count = np.atleast_2d(np.asarray(observations)).shape[0]
        return self.rng.uniform(self.low, self.high, size=(count, self.low.shape[0]))


def evaluate_lockstep(
    make: EnvFactory,
    policies: PolicySet,
    jobs: Sequence[tuple[int, int]],
    envs: int = LOCKSTEP_ENVS,
) -> list[float]:
    """Undiscounted return of one episode per job (policy row, reset seed), in job order."""
    return rollout.evaluate_jobs(make, policies, jobs, envs)


def returns_by_row(
    make: EnvFactory, policies: PolicySet, seeds: Sequence[int], envs: int = LOCKSTEP_ENVS
) -> list[list[float]]:
    """Every policy of the set on every seed: returns[row][i] for seeds[i]."""
    jobs = [(row, seed) for row in range(len(policies)) for seed in seeds]
    flat = evaluate_lockstep(make, policies, jobs, envs)
    n = len(seeds)
    return [flat[row * n : (row + 1) * n] for row in range(len(policies))]
