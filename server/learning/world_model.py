"""A world model of the probe's variant that ranks policies by their rollouts (ours).

V(s, z_e, z_pi) learns the order of policies in a variant from 15 collectors' returns,
and in a new variant its order is often wrong. This model learns the variant's physics
instead: a set encoder of one episode's transitions (s, a, s' - s) gives z_m, and from
(s, a, z_m) heads predict the state change, whether the step ends the episode, and the
reward of a step the episode goes on after and of one it ends with (apart, because many
tasks pay at the end: spaceship-charge pays only there, time limit included). Trained on
pairs of episodes of the same variant (the context from one, the targets from another,
as a probe and the episodes that follow it), it needs no returns of the policies it will
rank: in a new variant, one probe episode gives z_m, and each candidate policy is rolled
out in the model from the probe's initial states for the domain's episode length; its
predicted return is the expected sum of rewards while the episode lasts. Episodes of the
data's longest length count as cut by the time limit: their last step does not teach
the end head.

`benchmarks/model_ranking.py` measures the ranking on held-out train variants
(docs/learner.md, "pandr-cm: ranking the collectors by a world model").
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from server.learning.data import OfflineData, Segments, SegmentSampler, TransitionTable
from shared.domains.rules import EpisodeRules

Actor = Callable[[np.ndarray], np.ndarray]
"""A policy as the rollouts use it: (n, obs_dim) observations -> (n, act_dim) actions."""
Tick = Callable[[int, dict[str, float]], None]
"""Called after every training step with the step (over all members) and its losses."""


class Heads(NamedTuple):
    """What the model predicts per step, in training units."""

    delta: torch.Tensor
    end: torch.Tensor
    reward_on: torch.Tensor
    reward_last: torch.Tensor


class Step(NamedTuple):
    """One predicted step in raw units: the next states, the end probability, the two
    rewards."""

    next_states: torch.Tensor
    end: torch.Tensor
    reward_on: torch.Tensor
    reward_last: torch.Tensor


@dataclass(frozen=True)
class WorldModelConfig:
    z_dim: int = 8
    hidden: int = 128
    members: int = 3
    steps: int = 4000
    batch: int = 32  # (context, target) episode pairs per step
    context_length: int = 50  # transitions of the context episode (a probe's length)
    targets: int = 64  # transitions of the target episode per pair
    lr: float = 1e-3


def mlp(sizes: Sequence[int]) -> nn.Sequential:
    """Linear layers of these widths with SiLU between them."""
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(nn.SiLU())
    return nn.Sequential(*layers)


class WorldModel(nn.Module):
    """z_m = Linear(mean over the context of MLP(s, a, s' - s)); from (s, a, z_m) one MLP
    gives the normalised s' - s, another the end logit and the scaled rewards of a step
    the episode goes on after and of its last step. Inputs and targets are standardised
    by buffers set from the data."""

    state_mean: torch.Tensor  # buffers
    state_std: torch.Tensor
    action_mean: torch.Tensor
    action_std: torch.Tensor
    delta_mean: torch.Tensor
    delta_std: torch.Tensor
    reward_scale: torch.Tensor

    def __init__(self, obs_dim: int, act_dim: int, z_dim: int, hidden: int) -> None:
        super().__init__()
        self.obs_dim = obs_dim
        inputs = obs_dim + act_dim + z_dim
        self.encoder = mlp([2 * obs_dim + act_dim, hidden, hidden])
        self.to_z = nn.Linear(hidden, z_dim)
        self.dynamics = mlp([inputs, hidden, hidden, hidden, obs_dim])
        self.ends = mlp([inputs, hidden // 2, hidden // 2, 3])  # end logit, rewards: on, last
        for name, size in (("state", obs_dim), ("action", act_dim), ("delta", obs_dim)):
            self.register_buffer(f"{name}_mean", torch.zeros(size))
            self.register_buffer(f"{name}_std", torch.ones(size))
        self.register_buffer("reward_scale", torch.ones(()))

    def encode(self, context: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """context (B, K, 2 obs + act) raw (s, a, s' - s), mask (B, K) -> z_m (B, z_dim)."""
        obs, act = self.obs_dim, context.shape[-1] - 2 * self.obs_dim
        scaled = torch.cat(
            [
                (context[..., :obs] - self.state_mean) / self.state_std,
                (context[..., obs : obs + act] - self.action_mean) / self.action_std,
                (context[..., obs + act :] - self.delta_mean) / self.delta_std,
            ],
            dim=-1,
        )
        weights = mask.to(scaled.dtype)[..., None]
        pooled = (self.encoder(scaled) * weights).sum(dim=-2) / weights.sum(dim=-2).clamp_min(1.0)
        z: torch.Tensor = self.to_z(pooled)
        return z

    def forward(self, states: torch.Tensor, actions: torch.Tensor, z: torch.Tensor) -> Heads:
        """states (B, N, obs), actions (B, N, act) raw, z (B, z_dim) -> the heads, each
        (B, N) but the state change's (B, N, obs), in training units."""
        s = (states - self.state_mean) / self.state_std
        a = (actions - self.action_mean) / self.action_std
        zs = z[:, None, :].expand(-1, s.shape[1], -1)
        inputs = torch.cat([s, a, zs], dim=-1)
        ends = self.ends(inputs)
        return Heads(self.dynamics(inputs), ends[..., 0], ends[..., 1], ends[..., 2])

    def step(self, states: torch.Tensor, actions: torch.Tensor, z: torch.Tensor) -> Step:
        heads = self(states, actions, z)
        return Step(
            states + heads.delta * self.delta_std + self.delta_mean,
            torch.sigmoid(heads.end),
            heads.reward_on * self.reward_scale,
            heads.reward_last * self.reward_scale,
        )


def transition_loss(
    predicted: torch.Tensor, target: torch.Tensor, weight: torch.Tensor
) -> torch.Tensor:
    """Squared error of the standardised state change, summed over dimensions, weighted."""
    per_row = ((predicted - target) ** 2).sum(dim=-1)
    return (per_row * weight).sum() / weight.sum().clamp_min(1.0)


def reward_loss(
    predicted: torch.Tensor, target: torch.Tensor, weight: torch.Tensor
) -> torch.Tensor:
    """Squared error of the scaled reward, weighted (the steps of one reward head)."""
    return (((predicted - target) ** 2) * weight).sum() / weight.sum().clamp_min(1.0)


def termination_loss(
    logit: torch.Tensor, ended: torch.Tensor, weight: torch.Tensor
) -> torch.Tensor:
    """Binary cross-entropy of "this step ended the episode", weighted (the last steps of
    time-limited episodes carry no weight: the limit, not the state, ended them)."""
    bce = F.binary_cross_entropy_with_logits(logit, ended, reduction="none")
    return (bce * weight).sum() / weight.sum().clamp_min(1.0)


class _Targets:
    """Per flat step: its reward, whether it is its episode's last, and whether that last
    step ended the episode before the time limit (the data's longest length)."""

    def __init__(self, data: OfflineData) -> None:
        self.rewards = torch.from_numpy(data.rewards.astype(np.float32))
        steps = data.rewards.shape[0]
        whole = data.lengths > 0
        last_rows = (data.offsets[1:] - 1)[whole]
        limited = data.lengths[whole] >= int(data.lengths.max(initial=0))
        last = np.zeros(steps, dtype=np.float32)
        last[last_rows] = 1.0
        ended = np.zeros(steps, dtype=np.float32)
        ended[last_rows[~limited]] = 1.0
        end_weight = np.ones(steps, dtype=np.float32)
        end_weight[last_rows[limited]] = 0.0
        self.last, self.ended = torch.from_numpy(last), torch.from_numpy(ended)
        self.end_weight = torch.from_numpy(end_weight)


def _standardise(model: WorldModel, table: TransitionTable, rewards: torch.Tensor) -> None:
    obs, act = table.obs_dim, table.act_dim
    rows = table.rows
    for name, values in (
        ("state", rows[:, :obs]),
        ("action", rows[:, obs : obs + act]),
        ("delta", rows[:, obs + act :]),
    ):
        getattr(model, f"{name}_mean").copy_(values.mean(dim=0))
        getattr(model, f"{name}_std").copy_(values.std(dim=0).clamp_min(1e-6))
    model.reward_scale.copy_(rewards.abs().max().clamp_min(1e-6))


def _variant_rows(data: OfflineData, episodes: np.ndarray) -> dict[int, np.ndarray]:
    """variant index -> the flat step rows of its `episodes`."""
    step_episode = data.step_episode()
    chosen = np.isin(step_episode, episodes)
    variant_of_step = data.variant_index[step_episode]
    return {
        int(v): np.flatnonzero(chosen & (variant_of_step == v))
        for v in np.unique(data.variant_index[episodes])
    }


def fit_member(
    data: OfflineData,
    config: WorldModelConfig,
    seed: int,
    episodes: np.ndarray | None = None,
    tick: Tick | None = None,
) -> WorldModel:
    """One model, trained for `config.steps` Adam steps (cosine schedule). A batch item is
    a variant: one of its `episodes` (default: every usable one) as the context, and
    `config.targets` transitions drawn from all of the variant's episodes, those of the
    context episode weighted 0."""
    torch.manual_seed(seed)
    table, targets = TransitionTable(data), _Targets(data)
    model = WorldModel(data.obs_dim, data.act_dim, config.z_dim, config.hidden)
    _standardise(model, table, targets.rewards)
    pool = data.usable_episodes() if episodes is None else episodes
    sampler = SegmentSampler(data, pool, config.context_length, seed)
    rows_of = _variant_rows(data, pool)
    rng = np.random.default_rng(seed)
    optimiser = torch.optim.Adam(model.parameters(), lr=config.lr)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimiser, config.steps)
    for step in range(1, config.steps + 1):
        episodes_now = sampler.from_pairs(sampler.random_pairs(config.batch))
        context = table.gather(*sampler.segment_rows(episodes_now))
        rows = np.stack(
            [rng.choice(rows_of[data.variant_index[e]], config.targets) for e in episodes_now]
        )
        own = (rows >= data.offsets[episodes_now][:, None]) & (
            rows < data.offsets[episodes_now + 1][:, None]
        )
        target = table.gather(rows, ~own)
        loss = _member_loss(model, context, target, targets, rows)
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        schedule.step()
        if tick is not None:
            tick(step, {"world_model": float(loss.detach())})
    model.eval()
    return model


def _member_loss(
    model: WorldModel,
    context: Segments,
    target: Segments,
    targets: _Targets,
    rows: np.ndarray,
) -> torch.Tensor:
    z = model.encode(context.features, context.mask)
    heads = model(target.states, target.actions, z)
    weight = target.mask.to(heads.delta.dtype)
    delta_target = (target.next_states - target.states - model.delta_mean) / model.delta_std
    index = torch.from_numpy(rows)
    reward, last = targets.rewards[index] / model.reward_scale, targets.last[index]
    return (
        transition_loss(heads.delta, delta_target, weight)
        + termination_loss(heads.end, targets.ended[index], weight * targets.end_weight[index])
        + reward_loss(heads.reward_on, reward, weight * (1.0 - last))
        + reward_loss(heads.reward_last, reward, weight * last)
    )


class WorldModelEnsemble(nn.Module):
    """Members fitted with different seeds; their predictions are averaged."""

    def __init__(self, members: Sequence[WorldModel]) -> None:
        super().__init__()
        self.members = nn.ModuleList(members)

    @classmethod
    def build(
        cls, count: int, obs_dim: int, act_dim: int, z_dim: int, hidden: int
    ) -> WorldModelEnsemble:
        """Untrained members of this architecture (a checkpoint's weights go in next)."""
        return cls([WorldModel(obs_dim, act_dim, z_dim, hidden) for _ in range(count)])

    def _members(self) -> list[WorldModel]:
        return [member for member in self.members if isinstance(member, WorldModel)]

    def encode(self, context: np.ndarray) -> list[torch.Tensor]:
        """One probe's (T, 2 obs + act) raw (s, a, s' - s) rows -> each member's z_m (1, z)."""
        rows = torch.as_tensor(np.asarray(context, dtype=np.float32))[None]
        mask = torch.ones(rows.shape[:2], dtype=torch.bool)
        with torch.no_grad():
            return [member.encode(rows, mask) for member in self._members()]

    def step(self, z: list[torch.Tensor], states: torch.Tensor, actions: torch.Tensor) -> Step:
        """states, actions (1, N, .) -> the members' mean of each, in raw units."""
        with torch.no_grad():
            steps = [m.step(states, actions, zm) for m, zm in zip(self._members(), z, strict=True)]
        return Step(*(torch.stack(parts).mean(dim=0) for parts in zip(*steps, strict=True)))


def _member_seed(seed: int, member: int) -> int:
    """Distinct per (seed, member), so two jobs' members never share a seed."""
    return int(np.random.SeedSequence([seed, member]).generate_state(1)[0] >> 1)


def fit_world_model(
    data: OfflineData,
    config: WorldModelConfig,
    seed: int,
    episodes: np.ndarray | None = None,
    tick: Tick | None = None,
) -> WorldModelEnsemble:
    """`config.members` members, each seeded from (seed, its index); `tick` counts steps
    over all of them."""

    def member_tick(k: int) -> Tick | None:
        if tick is None:
            return None
        return lambda step, losses: tick(k * config.steps + step, losses)

    members = [
        fit_member(data, config, _member_seed(seed, k), episodes, member_tick(k))
        for k in range(config.members)
    ]
    return WorldModelEnsemble(members).eval()


def predicted_returns(
    model: WorldModelEnsemble,
    z: list[torch.Tensor],
    actors: Sequence[Actor],
    starts: np.ndarray,
    horizon: int,
    rules: EpisodeRules | None = None,
) -> np.ndarray:
    """(P,) each actor's expected return in the model, mean over the (S, obs) `starts`.
    At each of the `horizon` steps an episode still alive ends with the predicted end
    probability p (1 at the last step: the time limit), earning the last-step reward
    where it ends and the going-on reward where it does not. With the domain's `rules`
    (shared/domains/rules.py), they say instead when the predicted states end an episode
    and what each step pays."""
    count, width = len(actors), starts.shape[0]
    states = np.tile(np.asarray(starts, dtype=np.float32), (count, 1))  # (P * S, obs)
    alive = torch.ones(count * width)
    total = torch.zeros(count * width)
    for t in range(horizon):
        actions = np.concatenate(
            [actor(states[k * width : (k + 1) * width]) for k, actor in enumerate(actors)]
        )
        step = model.step(
            z, torch.as_tensor(states)[None], torch.as_tensor(actions, dtype=torch.float32)[None]
        )
        states = step.next_states[0].numpy()
        if rules is not None:
            ended, paid = rules(states, t + 1)
            end, reward = torch.as_tensor(ended, dtype=torch.float32), torch.as_tensor(paid)
        else:
            end = torch.ones_like(step.end[0]) if t == horizon - 1 else step.end[0]
            reward = end * step.reward_last[0] + (1.0 - end) * step.reward_on[0]
        total += alive * reward.to(total.dtype)
        alive = alive * (1.0 - end)
    returns: np.ndarray = total.reshape(count, width).mean(dim=1).numpy().astype(np.float64)
    return returns
