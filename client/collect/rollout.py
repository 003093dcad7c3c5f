"""Rollouts: one (variant, collector) pair's episodes, several envs batched in one process.

Each episode's env reset seed comes from (seed, variant, collector index, episode index)
alone, and the actor is deterministic, so an episode does not depend on which process
runs it, nor on which other episodes share its batch.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from client.collect.mixtures import INDEX_BASE as MIXTURE_INDEX_BASE
from client.collect.seeds import RANDOM_EPISODE, derive_seed, episode_seed
from shared.domains import make_env, variant_params
from shared.policy import Actor, ActorMixture, actor_from_safetensors

# Envs stepped together in one process: enough to amortise the actor's forward pass.
ROLLOUT_BATCH = 16

ActionFn = Callable[[np.ndarray, list["_Slot"]], np.ndarray]


@dataclass(frozen=True)
class PairJob:
    """The rollouts of collector `policy_index` (the variant it was trained on) in `variant`."""

    domain: str
    variant: int
    policy_index: int
    policy_id: int
    weights: bytes
    architecture: dict[str, Any]
    seed: int
    episodes: int
    snapshot: int = 0  # k > 0: the k-th PPO snapshot of collector `policy_index`

    @property
    def key(self) -> tuple[int, int, int]:
        return (self.variant, self.policy_index, self.snapshot)

    def label(self) -> str:
        if self.policy_index >= MIXTURE_INDEX_BASE:
            return (
                f"pair (variant {self.variant}, mixture {self.policy_index - MIXTURE_INDEX_BASE})"
            )
        suffix = f"-s{self.snapshot}" if self.snapshot else ""
        return f"pair (variant {self.variant}, collector v{self.policy_index}{suffix})"


@dataclass
class PairResult:
    variant: int
    policy_index: int
    policy_id: int
    episodes: list[dict[str, Any]]
    steps: int
    wall_s: float

    @property
    def returns(self) -> list[float]:
        return episode_returns(self.episodes).tolist()


@dataclass
class _Slot:
    env: Any
    episode: int
    seed: int
    rng: np.random.Generator
    observations: list[np.ndarray] = field(default_factory=list)
    actions: list[np.ndarray] = field(default_factory=list)
    rewards: list[float] = field(default_factory=list)


def collect_pair(job: PairJob) -> PairResult:
    """All of one pair's episodes, with the collector's deterministic actions."""
    start = time.perf_counter()
    actor = actor_from_safetensors(job.weights, job.architecture)
    seeds = [
        episode_seed(job.seed, job.variant, job.policy_index, e, job.snapshot)
        for e in range(job.episodes)
    ]
    episodes = run_episodes(job.domain, job.variant, actor, seeds, policy_id=job.policy_id)
    steps = sum(len(e["rewards"]) for e in episodes)
    return PairResult(
        job.variant, job.policy_index, job.policy_id, episodes, steps, time.perf_counter() - start
    )


def run_episodes(
    domain: str,
    variant: int,
    actor: Actor | ActorMixture | None,
    seeds: Sequence[int],
    *,
    policy_id: int = -1,
    batch: int = ROLLOUT_BATCH,
) -> list[dict[str, Any]]:
    """One episode per reset seed, in seed order; `actor=None` acts uniformly at random.

    Returns EPISODE dicts (variant, params, policy, seed, observations (T+1, obs_dim),
    actions (T, act_dim), rewards (T,), terminated, truncated): observations and rewards
    as the env gives them (float64), actions as applied (float32).
    """
    params = variant_params(domain, variant)
    envs = [make_env(domain, variant) for _ in range(min(batch, len(seeds)))]
    action_fn = _actor_actions(actor) if actor is not None else _random_actions(envs[0])
    finished: dict[int, dict[str, Any]] = {}
    pending = iter(enumerate(seeds))
    slots = [s for s in (_start(env, pending) for env in envs) if s is not None]
    while slots:
        actions = action_fn(np.stack([s.observations[-1] for s in slots]), slots)
        still_running = []
        for slot, action in zip(slots, actions, strict=True):
            done = _step(slot, action)
            if done is None:
                still_running.append(slot)
                continue
            finished[slot.episode] = _episode(slot, done, variant, params, policy_id)
            following = _start(slot.env, pending)
            if following is not None:
                still_running.append(following)
        slots = still_running
    for env in envs:
        env.close()
    return [finished[i] for i in range(len(seeds))]


def _actor_actions(actor: Actor | ActorMixture) -> ActionFn:
    def act(observations: np.ndarray, _slots: list[_Slot]) -> np.ndarray:
        return actor.act(observations).astype(np.float32)

    return act


def _random_actions(env: Any) -> ActionFn:
    low = env.action_space.low.astype(np.float64)
    high = env.action_space.high.astype(np.float64)

    def act(_observations: np.ndarray, slots: list[_Slot]) -> np.ndarray:
        return np.stack([s.rng.uniform(low, high) for s in slots]).astype(np.float32)

    return act


def _start(env: Any, pending: Iterator[tuple[int, int]]) -> _Slot | None:
    try:
        episode, seed = next(pending)
    except StopIteration:
        return None
    observation, _ = env.reset(seed=int(seed))
    # The random policy's own stream, fixed by the episode's seed.
    rng = np.random.default_rng(derive_seed(int(seed), RANDOM_EPISODE))
    slot = _Slot(env, episode, int(seed), rng)
    slot.observations.append(np.asarray(observation, dtype=np.float64))
    return slot


def _step(slot: _Slot, action: np.ndarray) -> tuple[bool, bool] | None:
    """Step the slot's env; (terminated, truncated) when the episode ended, else None."""
    observation, reward, terminated, truncated, _ = slot.env.step(action)
    slot.observations.append(np.asarray(observation, dtype=np.float64))
    slot.actions.append(action)
    slot.rewards.append(float(reward))
    return (bool(terminated), bool(truncated)) if terminated or truncated else None


def _episode(
    slot: _Slot, done: tuple[bool, bool], variant: int, params: dict[str, float], policy_id: int
) -> dict[str, Any]:
    return {
        "variant": variant,
        "params": dict(params),
        "policy": policy_id,
        "seed": slot.seed,
        "observations": np.stack(slot.observations),
        "actions": np.stack(slot.actions).astype(np.float32),
        "rewards": np.asarray(slot.rewards, dtype=np.float64),
        "terminated": done[0],
        "truncated": done[1],
    }


def episode_returns(episodes: Sequence[dict[str, Any]]) -> np.ndarray:
    return np.array([float(np.sum(e["rewards"], dtype=np.float64)) for e in episodes])
