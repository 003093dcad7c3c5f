"""Rollouts of the adaptation journey: probe a new variant, evaluate policies in it.

A policy here is anything with `act(observations (N, obs_dim)) -> actions (N, act_dim)`:
a collector `shared.policy.Actor` or a decoded `shared.decoder.DecodedPolicy`. Several
envs step in one process so that each policy forward pass serves the whole batch.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, Protocol

import gymnasium as gym
import numpy as np

EnvFactory = Callable[[], gym.Env]
EVAL_BATCH = 8


class Policy(Protocol):
    def act(self, observations: np.ndarray) -> np.ndarray: ...


def probe(make: EnvFactory, policy: Policy, steps: int, seed: int) -> dict[str, np.ndarray]:
    """`steps` transitions of `policy` in the env: the context that z_e is inferred from.

    An episode that ends early (the spaceship's often do) is followed by a fresh one, so
    the context always holds `steps` transitions.
    """
    env = make()
    rows: dict[str, list[Any]] = {
        "observations": [],
        "actions": [],
        "rewards": [],
        "next_observations": [],
    }
    episode = 0
    observation, _ = env.reset(seed=seed)
    while len(rows["actions"]) < steps:
        action = np.asarray(policy.act(observation[None, :])[0], dtype=np.float64)
        next_observation, reward, terminated, truncated, _ = env.step(action)
        for key, value in zip(rows, (observation, action, reward, next_observation), strict=True):
            rows[key].append(value)
        observation = next_observation
        if terminated or truncated:
            episode += 1
            observation, _ = env.reset(seed=seed + episode)
    env.close()
    return {key: np.asarray(values, dtype=np.float64) for key, values in rows.items()}


def initial_states(make: EnvFactory, seeds: Sequence[int]) -> np.ndarray:
    """The env's initial observations for the given reset seeds (the s of V(s, z_e, z_pi))."""
    env = make()
    states = np.stack([env.reset(seed=int(s))[0] for s in seeds]).astype(np.float64)
    env.close()
    return states


def evaluate(
    make: EnvFactory, policy: Policy, seeds: Sequence[int], batch: int = EVAL_BATCH
) -> list[float]:
    """Undiscounted return of one episode per reset seed, in seed order."""
    return evaluate_jobs(make, _OneRow(policy), [(0, s) for s in seeds], batch)


class RowPolicies(Protocol):
    """Several policies stepped as one batch: row r of `rows` says which acts for state r."""

    def act(self, observations: np.ndarray, rows: np.ndarray) -> np.ndarray: ...


class _OneRow:
    def __init__(self, policy: Policy) -> None:
        self.policy = policy

    def act(self, observations: np.ndarray, rows: np.ndarray) -> np.ndarray:
        return self.policy.act(observations)


def evaluate_jobs(
    make: EnvFactory, policies: RowPolicies, jobs: Sequence[tuple[int, int]], envs: int = EVAL_BATCH
) -> list[float]:
    """Undiscounted return of one episode per job (policy row, reset seed), in job order.

    Up to `envs` environments step together, every policy's forward pass serving its rows
    of the batch at once; a finished env takes the next job.
    """
    pool = [make() for _ in range(min(envs, len(jobs)))]
    returns = [0.0] * len(jobs)
    pending = iter(enumerate(jobs))
    slots: list[list[Any]] = []  # [env, job index, policy row, observation, return]

    def start(env: gym.Env) -> None:
        nxt = next(pending, None)
        if nxt is not None:
            index, (row, seed) = nxt
            observation, _ = env.reset(seed=int(seed))
            slots.append([env, index, int(row), observation, 0.0])

    for env in pool:
        start(env)
    while slots:
        observations = np.stack([slot[3] for slot in slots])
        rows = np.asarray([slot[2] for slot in slots], dtype=np.int64)
        actions = policies.act(observations, rows)
        for slot, action in zip(list(slots), actions, strict=True):
            observation, reward, terminated, truncated, _ = slot[0].step(np.asarray(action))
            slot[3], slot[4] = observation, slot[4] + float(reward)
            if terminated or truncated:
                returns[slot[1]] = slot[4]
                slots.remove(slot)
                start(slot[0])
    for env in pool:
        env.close()
    return returns
