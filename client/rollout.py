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
    rows: dict[str, list[Any]] = {"observations": [], "actions": [], "rewards": [],
                                  "next_observations": []}
    episode = 0
    observation, _ = env.reset(seed=seed)
    while len(rows["actions"]) < steps:
        action = np.asarray(policy.act(observation[None, :])[0], dtype=np.float64)
        next_observation, reward, terminated, truncated, _ = env.step(action)
        for key, value in zip(rows, (observation, action, reward, next_observation),
                              strict=True):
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


def evaluate(make: EnvFactory, policy: Policy, seeds: Sequence[int],
             batch: int = EVAL_BATCH) -> list[float]:
    """Undiscounted return of one episode per reset seed, in seed order."""
    envs = [make() for _ in range(min(batch, len(seeds)))]
    returns: dict[int, float] = {}
    pending = iter(enumerate(seeds))
    slots: list[list[Any]] = []  # [env, episode index, observation, return so far]

    def start(env: gym.Env) -> None:
        nxt = next(pending, None)
        if nxt is not None:
            observation, _ = env.reset(seed=int(nxt[1]))
            slots.append([env, nxt[0], observation, 0.0])

    for env in envs:
        start(env)
    while slots:
        actions = policy.act(np.stack([slot[2] for slot in slots]))
        for slot, action in zip(list(slots), actions, strict=True):
            observation, reward, terminated, truncated, _ = slot[0].step(np.asarray(action))
            slot[2], slot[3] = observation, slot[3] + float(reward)
            if terminated or truncated:
                returns[slot[1]] = slot[3]
                slots.remove(slot)
                start(slot[0])
    for env in envs:
        env.close()
    return [returns[i] for i in range(len(seeds))]
