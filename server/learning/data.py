"""The learner's view of an offline dataset, and the segment sampler.

`OfflineData.from_arrays` takes the array contract of docs/architecture.md. Episodes are
grouped into D_{i,k} (variant i, collector policy k), D_{i,.} and D_{.,k} (paper Sec. 3).
Segments are index arrays (B, K) into the flat step table plus a validity mask, so one
gather builds a whole batch; episodes shorter than K are padded by repeating their last
step and masked out.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

POLICY_SEGMENT_STREAM = 7  # policy_segments' own random stream, beside the training seed
ARRAY_KEYS = (
    "observations",
    "actions",
    "rewards",
    "lengths",
    "variant",
    "policy",
    "episode_id",
    "terminated",
)


def _require(condition: bool, message: str) -> None:
    if not condition:
        raise ValueError(f"offline data: {message}")


@dataclass(frozen=True, eq=False)
class OfflineData:
    """A whole dataset, flat arrays plus index maps; episodes in the given order."""

    observations: np.ndarray  # (sum(T_i + 1), obs_dim) float32
    actions: np.ndarray  # (sum(T_i), act_dim) float32
    rewards: np.ndarray  # (sum(T_i),) float32
    lengths: np.ndarray  # (E,) int64
    variant: np.ndarray  # (E,) int64, -1 unknown
    policy: np.ndarray  # (E,) int64, -1 none
    episode_id: np.ndarray  # (E,) int64
    terminated: np.ndarray  # (E,) bool
    offsets: np.ndarray  # (E + 1,) first action row of each episode
    variant_ids: tuple[int, ...]  # sorted known variant ids; index = contiguous variant index
    policy_ids: tuple[int, ...]
    variant_index: np.ndarray  # (E,) contiguous index, -1 unknown
    policy_index: np.ndarray  # (E,)

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> OfflineData:
        missing = [key for key in ARRAY_KEYS if key not in arrays]
        _require(not missing, f"missing arrays {missing}")
        obs = np.asarray(arrays["observations"], dtype=np.float32)
        act = np.asarray(arrays["actions"], dtype=np.float32)
        rew = np.asarray(arrays["rewards"], dtype=np.float32).reshape(-1)
        lengths = np.asarray(arrays["lengths"], dtype=np.int64).reshape(-1)
        per_episode = {
            key: np.asarray(arrays[key]).reshape(-1)
            for key in ("variant", "policy", "episode_id", "terminated")
        }
        _check_shapes(obs, act, rew, lengths, per_episode)
        variant = per_episode["variant"].astype(np.int64)
        policy = per_episode["policy"].astype(np.int64)
        variant_ids, variant_index = _contiguous(variant)
        policy_ids, policy_index = _contiguous(policy)
        return cls(
            observations=obs,
            actions=act,
            rewards=rew,
            lengths=lengths,
            offsets=np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64),
            variant=variant,
            policy=policy,
            episode_id=per_episode["episode_id"].astype(np.int64),
            terminated=per_episode["terminated"].astype(bool),
            variant_ids=variant_ids,
            policy_ids=policy_ids,
            variant_index=variant_index,
            policy_index=policy_index,
        )

    @property
    def num_episodes(self) -> int:
        return int(self.lengths.shape[0])

    @property
    def obs_dim(self) -> int:
        return int(self.observations.shape[1])

    @property
    def act_dim(self) -> int:
        return int(self.actions.shape[1])

    @property
    def num_variants(self) -> int:
        return len(self.variant_ids)

    @property
    def num_policies(self) -> int:
        return len(self.policy_ids)

    def step_episode(self) -> np.ndarray:
        """(sum T,) the episode index of every flat step."""
        return np.repeat(np.arange(self.num_episodes), self.lengths)

    def initial_states(self) -> np.ndarray:
        """(E, obs_dim) s_0 of every episode."""
        return self.observations[self.offsets[:-1] + np.arange(self.num_episodes)]

    def episode_returns(self, gamma: float = 1.0) -> np.ndarray:
        """(E,) G(s_0) = sum_t gamma^t r_t for every episode (0 for an empty episode)."""
        rtg = np.concatenate([self.returns_to_go(gamma), [0.0]])
        return np.where(self.lengths > 0, rtg[self.offsets[:-1]], 0.0)

    def returns_to_go(self, gamma: float = 1.0) -> np.ndarray:
        """(sum T,) G(s_t) = sum_{t' >= t} gamma^(t'-t) r_t' within each episode, float64."""
        _require(0.0 < gamma <= 1.0, f"gamma must lie in (0, 1], got {gamma}")
        longest = int(self.lengths.max(initial=0))
        _require(longest * np.log(gamma) > -600.0, f"gamma {gamma} underflows over {longest} steps")
        episode = self.step_episode()
        local = np.arange(self.rewards.shape[0]) - self.offsets[:-1][episode]
        # Discount to the episode start, reverse-cumulate per episode, undo the discount.
        scale = np.power(float(gamma), local.astype(np.float64))
        weighted = self.rewards.astype(np.float64) * scale
        total = np.concatenate([[0.0], np.cumsum(weighted)])
        episode_end = total[self.offsets[1:]][episode]
        suffix = episode_end - total[:-1]
        returns: np.ndarray = suffix / scale
        return returns

    def usable_episodes(self) -> np.ndarray:
        """Episodes with a known variant, a known policy and at least one transition."""
        ok = (self.variant_index >= 0) & (self.policy_index >= 0) & (self.lengths > 0)
        return np.flatnonzero(ok)

    def without(
        self, variant_ids: Sequence[int] = (), policy_ids: Sequence[int] = ()
    ) -> OfflineData:
        """The same data without the episodes of the given variant ids and of the given
        policy ids (leave-variants-out validation); `self` when none is present."""
        drop = np.isin(self.variant, np.asarray(list(variant_ids), dtype=np.int64))
        drop |= np.isin(self.policy, np.asarray(list(policy_ids), dtype=np.int64))
        if not drop.any():
            return self
        keep_episode = ~drop
        obs_episode = np.repeat(np.arange(self.num_episodes), self.lengths + 1)
        return OfflineData.from_arrays(
            {
                "observations": self.observations[keep_episode[obs_episode]],
                "actions": self.actions[keep_episode[self.step_episode()]],
                "rewards": self.rewards[keep_episode[self.step_episode()]],
                "lengths": self.lengths[keep_episode],
                "variant": self.variant[keep_episode],
                "policy": self.policy[keep_episode],
                "episode_id": self.episode_id[keep_episode],
                "terminated": self.terminated[keep_episode],
            }
        )


def _check_shapes(
    obs: np.ndarray,
    act: np.ndarray,
    rew: np.ndarray,
    lengths: np.ndarray,
    per_episode: dict[str, np.ndarray],
) -> None:
    episodes = lengths.shape[0]
    _require(obs.ndim == 2 and act.ndim == 2, "observations and actions must be 2-D")
    _require(bool(np.all(lengths >= 0)), "lengths must be >= 0")
    steps = int(lengths.sum())
    _require(act.shape[0] == steps, f"actions has {act.shape[0]} rows, lengths sum to {steps}")
    _require(rew.shape[0] == steps, f"rewards has {rew.shape[0]} rows, lengths sum to {steps}")
    _require(
        obs.shape[0] == steps + episodes,
        f"observations has {obs.shape[0]} rows, expected sum(T_i + 1) = {steps + episodes}",
    )
    for key, value in per_episode.items():
        _require(value.shape[0] == episodes, f"{key} has {value.shape[0]} entries, not {episodes}")
    _require(bool(np.all(np.isfinite(obs))) and bool(np.all(np.isfinite(act))), "non-finite values")


def _contiguous(ids: np.ndarray) -> tuple[tuple[int, ...], np.ndarray]:
    known = np.unique(ids[ids >= 0])
    index = np.full(ids.shape[0], -1, dtype=np.int64)
    mask = ids >= 0
    index[mask] = np.searchsorted(known, ids[mask])
    return tuple(int(v) for v in known), index


def heldout_split(data: OfflineData, fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Split usable episodes per (variant, policy) pair into (train, held-out), seeded.

    Each pair with at least two episodes gives round(fraction * n) (at least one) to the
    held-out side; a pair with one episode stays in training.
    """
    rng = np.random.default_rng(seed)
    usable = data.usable_episodes()
    pair = data.variant_index[usable] * max(data.num_policies, 1) + data.policy_index[usable]
    train, held = [], []
    for key in np.unique(pair):
        members = rng.permutation(usable[pair == key])
        count = 0 if members.size < 2 or fraction <= 0 else max(1, round(fraction * members.size))
        count = min(count, members.size - 1)
        held.append(members[:count])
        train.append(members[count:])
    return _sorted_union(train), _sorted_union(held)


def _sorted_union(parts: list[np.ndarray]) -> np.ndarray:
    return np.sort(np.concatenate(parts)).astype(np.int64) if parts else np.zeros(0, np.int64)


@dataclass(frozen=True)
class Groups:
    """Episodes grouped by a label, for vectorised 'one random member per group' draws."""

    members: np.ndarray  # episode indices sorted by group
    starts: np.ndarray  # (G,)
    counts: np.ndarray  # (G,)

    @classmethod
    def build(cls, labels: np.ndarray, episodes: np.ndarray, num_groups: int) -> Groups:
        order = np.argsort(labels, kind="stable")
        counts = np.bincount(labels, minlength=num_groups).astype(np.int64)
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
        return cls(members=episodes[order], starts=starts, counts=counts)

    def sample(self, groups: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        counts = self.counts[groups]
        if np.any(counts == 0):
            raise ValueError("offline data: sampled an empty episode group")
        offset = (rng.random(groups.shape[0]) * counts).astype(np.int64)
        members: np.ndarray = self.members[self.starts[groups] + offset]
        return members


class SegmentSampler:
    """Draws episodes from D_{i,k}, D_{i,.}, D_{.,k} and K-step segments from them."""

    def __init__(
        self, data: OfflineData, episodes: np.ndarray, segment_length: int, seed: int
    ) -> None:
        _require(episodes.size > 0, "no usable episodes (known variant, policy, length > 0)")
        self.data = data
        self.episodes = episodes
        self.segment_length = segment_length
        self.rng = np.random.default_rng(seed)
        self.num_policies = data.num_policies
        variant = data.variant_index[episodes]
        policy = data.policy_index[episodes]
        pair_key = variant * self.num_policies + policy
        self.pair_keys = np.unique(pair_key)  # existing (i, k), sorted
        self.pair_variant = self.pair_keys // self.num_policies
        self.pair_policy = self.pair_keys % self.num_policies
        pair_label = np.searchsorted(self.pair_keys, pair_key)
        self.by_pair = Groups.build(pair_label, episodes, self.pair_keys.size)
        self.by_variant = Groups.build(variant, episodes, data.num_variants)
        self.by_policy = Groups.build(policy, episodes, data.num_policies)
        self.step_start = data.offsets[:-1]
        self.policies_per_variant = np.bincount(self.pair_variant, minlength=data.num_variants)

    @property
    def num_pairs(self) -> int:
        return int(self.pair_keys.size)

    def random_pairs(self, size: int) -> np.ndarray:
        """Pair labels drawn uniformly over the existing (variant, policy) pairs."""
        return self.rng.integers(0, self.num_pairs, size=size)

    def from_pairs(self, pairs: np.ndarray) -> np.ndarray:
        return self.by_pair.sample(pairs, self.rng)

    def from_variants_other_policy(self, pairs: np.ndarray) -> np.ndarray:
        """Episodes of D_{i,.} with a policy other than k where variant i has another one."""
        variants = self.pair_variant[pairs]
        chosen = self.by_variant.sample(variants, self.rng)
        want_other = self.policies_per_variant[variants] > 1
        for _ in range(16):
            clash = want_other & (self.data.policy_index[chosen] == self.pair_policy[pairs])
            if not clash.any():
                break
            chosen[clash] = self.by_variant.sample(variants[clash], self.rng)
        return chosen

    def from_policies_other_episode(self, pairs: np.ndarray, avoid: np.ndarray) -> np.ndarray:
        """Episodes of D_{.,k}, another episode than `avoid` where policy k has another one."""
        policies = self.pair_policy[pairs]
        chosen = self.by_policy.sample(policies, self.rng)
        want_other = self.by_policy.counts[policies] > 1
        for _ in range(16):
            clash = want_other & (chosen == avoid)
            if not clash.any():
                break
            chosen[clash] = self.by_policy.sample(policies[clash], self.rng)
        return chosen

    def segment_rows(
        self, episodes: np.ndarray, rng: np.random.Generator | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(B, K) flat step rows of one random K-step window per episode, and its mask;
        the windows drawn from `rng` (default: the sampler's own)."""
        lengths = self.data.lengths[episodes]
        k = self.segment_length
        span = np.maximum(lengths - k, 0)
        draws = self.rng if rng is None else rng
        first = (draws.random(episodes.shape[0]) * (span + 1)).astype(np.int64)
        steps = np.arange(k)[None, :]
        local = np.minimum(first[:, None] + steps, lengths[:, None] - 1)
        return self.step_start[episodes][:, None] + local, steps < lengths[:, None]


def policy_segments(
    sampler: SegmentSampler, table: TransitionTable, per_policy: int, seed: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """States (O, n, K, obs_dim) and mask (O, n, K) of `per_policy` K-step windows of
    distinct episodes of each policy (fewer episodes: repeated), drawn from their own
    generator so the training's draws stay as they were. A policy without training
    episodes gets masked-out rows."""
    rng = np.random.default_rng([seed, POLICY_SEGMENT_STREAM])
    groups, k = sampler.by_policy, sampler.segment_length
    chosen, empty = [], []
    for policy in range(sampler.num_policies):
        start, count = groups.starts[policy], groups.counts[policy]
        members = groups.members[start : start + count]
        empty.append(members.size == 0)
        pool = members if members.size else sampler.episodes[:1]
        chosen.append(np.sort(rng.choice(pool, per_policy, replace=pool.size < per_policy)))
    rows, mask = sampler.segment_rows(np.concatenate(chosen), rng)
    mask &= ~np.repeat(np.array(empty), per_policy)[:, None]
    segments = table.gather(rows, mask)
    shape = (sampler.num_policies, per_policy, k)
    return segments.states.reshape(*shape, -1).contiguous(), segments.mask.reshape(shape)


@dataclass(frozen=True)
class Segments:
    """A batch of B segments of K transitions; padded steps have mask False.

    Stored as one (B, K, obs + act + obs) tensor of (s, a, s' - s) rows, so a batch is a
    single gather and the encoders' inputs are views.
    """

    features: torch.Tensor  # (B, K, 2 * obs_dim + act_dim)
    mask: torch.Tensor  # (B, K) bool
    obs_dim: int
    act_dim: int

    @property
    def states(self) -> torch.Tensor:
        return self.features[..., : self.obs_dim]

    @property
    def actions(self) -> torch.Tensor:
        return self.features[..., self.obs_dim : self.obs_dim + self.act_dim]

    @property
    def next_states(self) -> torch.Tensor:
        return self.states + self.features[..., self.obs_dim + self.act_dim :]

    def context(self) -> torch.Tensor:
        """(s, a, s' - s): the env encoder's and the joint encoder's input."""
        return self.features

    def behaviour(self) -> torch.Tensor:
        """(s, a): the policy encoder's input."""
        return self.features[..., : self.obs_dim + self.act_dim]


class TransitionTable:
    """Every transition of a dataset as (s_t, a_t, s_{t+1} - s_t) rows in memory."""

    def __init__(self, data: OfflineData) -> None:
        obs_rows = torch.from_numpy(np.arange(data.actions.shape[0]) + data.step_episode())
        observations = torch.from_numpy(data.observations)
        states = observations[obs_rows]
        delta = observations[obs_rows + 1] - states
        self.rows = torch.cat([states, torch.from_numpy(data.actions), delta], dim=1)
        self.obs_dim, self.act_dim = data.obs_dim, data.act_dim

    @property
    def states(self) -> torch.Tensor:
        return self.rows[:, : self.obs_dim]

    @property
    def actions(self) -> torch.Tensor:
        return self.rows[:, self.obs_dim : self.obs_dim + self.act_dim]

    @property
    def next_states(self) -> torch.Tensor:
        return self.states + self.rows[:, self.obs_dim + self.act_dim :]

    def gather(self, rows: np.ndarray, mask: np.ndarray) -> Segments:
        return Segments(
            features=self.rows[torch.from_numpy(rows)],
            mask=torch.from_numpy(mask),
            obs_dim=self.obs_dim,
            act_dim=self.act_dim,
        )
