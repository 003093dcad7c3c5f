"""The training job: phi_b pretraining (MAX MI only), representation training (Eq. 6,
CLUB alternating with Eq. 4), value training (Eq. 7) on frozen embeddings, metrics.

Pure torch on in-memory tensors; one code path configured by the algorithm's switches.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np
import torch

from server.learning.algorithms import AlgorithmSpec, get_algorithm
from server.learning.contrast import (
    BilinearCritic,
    context_contrast_loss,
    joint_contrast_loss,
    momentum_copy,
    momentum_update,
)
from server.learning.data import (
    OfflineData,
    Segments,
    SegmentSampler,
    TransitionTable,
    heldout_split,
    policy_segments,
)
from server.learning.encoders import DynamicsDecoder, Encoder, PolicyDecoder, SetEncoder
from server.learning.members import combine_members, member_seed
from server.learning.metrics import (
    club_mi,
    identification_accuracy,
    r_squared,
    within_variant_spearman,
)
from server.learning.mi import (
    GaussianCLUB,
    GaussianCompleteness,
    club_mle_loss,
    club_upper_bound,
    completeness_loss,
    standardise_batch,
    total_representation_loss,
)
from server.learning.model import ModelSpec, TrainedModel, build_inference_modules
from server.learning.presets import TrainConfig
from server.learning.representations import dynamics_prediction_loss, policy_recovery_loss
from server.learning.value import (
    NeuralValue,
    QuadraticValue,
    ReturnNormaliser,
    ValueEnsemble,
    adversarial_embeddings,
    conservative_objective_loss,
    value_heads,
    value_mse_loss,
    value_ranking_loss,
)
from server.learning.world_model import WorldModelConfig, WorldModelEnsemble, fit_world_model

Progress = Callable[[dict[str, Any]], None]
ShouldStop = Callable[[], bool]
EMBED_CHUNK = 1024
Built = TypeVar("Built")
Batch = TypeVar("Batch")


class Cancelled(Exception):
    """Raised inside `train` when `should_stop()` returns True."""


@dataclass(frozen=True)
class FeatureStats:
    """Per-dimension mean/std of s, a and s' - s over the training transitions."""

    obs_mean: torch.Tensor
    obs_std: torch.Tensor
    act_mean: torch.Tensor
    act_std: torch.Tensor
    delta_mean: torch.Tensor
    delta_std: torch.Tensor
    act_min: torch.Tensor
    act_max: torch.Tensor

    @classmethod
    def measure(cls, table: TransitionTable, rows: torch.Tensor) -> FeatureStats:
        states, actions = table.states[rows], table.actions[rows]
        delta = table.next_states[rows] - states

        def std(x: torch.Tensor) -> torch.Tensor:
            spread = x.std(dim=0, unbiased=False)
            return torch.where(spread > 1e-6, spread, torch.ones_like(spread))

        return cls(
            obs_mean=states.mean(0),
            obs_std=std(states),
            act_mean=actions.mean(0),
            act_std=std(actions),
            delta_mean=delta.mean(0),
            delta_std=std(delta),
            act_min=actions.min(0).values,
            act_max=actions.max(0).values,
        )

    def context(self) -> tuple[torch.Tensor, torch.Tensor]:
        mean = torch.cat([self.obs_mean, self.act_mean, self.delta_mean])
        return mean, torch.cat([self.obs_std, self.act_std, self.delta_std])

    def behaviour(self) -> tuple[torch.Tensor, torch.Tensor]:
        return torch.cat([self.obs_mean, self.act_mean]), torch.cat([self.obs_std, self.act_std])


@dataclass
class TrainingModules:
    """Inference modules plus the parts only training uses (None where switched off)."""

    env_encoder: SetEncoder
    policy_encoder: SetEncoder
    policy_decoder: PolicyDecoder
    value: NeuralValue | QuadraticValue | ValueEnsemble
    env_key_encoder: SetEncoder | None = None
    env_critic: BilinearCritic | None = None
    dynamics: DynamicsDecoder | None = None
    club: GaussianCLUB | None = None
    joint_encoder: SetEncoder | None = None
    joint_key_encoder: SetEncoder | None = None
    joint_critic: BilinearCritic | None = None
    completeness: GaussianCompleteness | None = None


def _built(part: Built | None, name: str) -> Built:
    """A part the algorithm's switches build (TrainingModules holds None where they are off)."""
    if part is None:
        raise ValueError(f"training: {name} was not built for this algorithm")
    return part


def build_training_modules(
    algorithm: AlgorithmSpec, config: TrainConfig, spec: ModelSpec, stats: FeatureStats
) -> TrainingModules:
    built = build_inference_modules(spec)
    env_encoder, policy_encoder = built["env_encoder"], built["policy_encoder"]
    if not (isinstance(env_encoder, SetEncoder) and isinstance(policy_encoder, SetEncoder)):
        raise ValueError("training: each model trains one encoder of each kind (members: 1)")
    modules = TrainingModules(
        env_encoder=env_encoder,
        policy_encoder=policy_encoder,
        policy_decoder=built["policy_decoder"],
        value=built["value"],
    )
    modules.env_encoder.set_input_stats(*stats.context())
    modules.policy_encoder.set_input_stats(*stats.behaviour())
    for net in (modules.policy_decoder, *value_heads(modules.value)):
        net.obs_mean.copy_(stats.obs_mean)
        net.obs_std.copy_(stats.obs_std)
    if algorithm.env_representation == "contrastive":
        modules.env_critic = BilinearCritic(config.env_dim)
        modules.env_key_encoder = momentum_copy(modules.env_encoder)
    else:
        modules.dynamics = _dynamics_decoder(config, spec, stats)
    if algorithm.min_mi:
        modules.club = GaussianCLUB(config.env_dim, config.policy_dim, config.club_hidden)
    if algorithm.max_mi:
        context_dim = 2 * spec.obs_dim + spec.act_dim
        modules.joint_encoder = SetEncoder(context_dim, config.joint_dim, config.encoder_hidden)
        modules.joint_encoder.set_input_stats(*stats.context())
        modules.joint_key_encoder = momentum_copy(modules.joint_encoder)
        modules.joint_critic = BilinearCritic(config.joint_dim)
        modules.completeness = GaussianCompleteness(
            config.env_dim,
            config.policy_dim,
            config.joint_dim,
            config.completeness_hidden,
            config.completeness_min_scale,
        )
    return modules


def _dynamics_decoder(config: TrainConfig, spec: ModelSpec, stats: FeatureStats) -> DynamicsDecoder:
    decoder = DynamicsDecoder(spec.obs_dim, spec.act_dim, config.env_dim, config.dynamics_hidden)
    for name in ("obs_mean", "obs_std", "act_mean", "act_std", "delta_mean", "delta_std"):
        getattr(decoder, name).copy_(getattr(stats, name))
    return decoder


# ----------------------------------------------------------------------------- batches


@dataclass(frozen=True)
class RepresentationBatch:
    """B rows, one (variant i, policy k) pair each (paper Sec. 3.1, 3.2)."""

    pairs: torch.Tensor  # (B,) pair label
    variants: torch.Tensor  # (B,) variant index i
    context: Segments  # from D_{i,k}: z_e (anchor of Eq. 1; joint sample of Eq. 3, 5)
    positive: Segments  # from D_{i,.}, another policy: key of Eq. 1 / dynamics targets
    behaviour: Segments  # from D_{i,k}: z_pi
    recovery: Segments  # (s, a) from D_{.,k}, another episode: targets of Eq. 2
    joint: Segments | None  # from D_{i,k}, its own draw: z_b of Eq. 5 (MAX MI only)


def sample_representation_batch(
    sampler: SegmentSampler, table: TransitionTable, size: int, joint: bool = False
) -> RepresentationBatch:
    pairs = sampler.random_pairs(size)
    context_episodes = sampler.from_pairs(pairs)
    behaviour_episodes = sampler.from_pairs(pairs)

    def segments(episodes: np.ndarray) -> Segments:
        return table.gather(*sampler.segment_rows(episodes))

    return RepresentationBatch(
        pairs=torch.from_numpy(pairs),
        variants=torch.from_numpy(sampler.pair_variant[pairs]),
        context=segments(context_episodes),
        positive=segments(sampler.from_variants_other_policy(pairs)),
        behaviour=segments(behaviour_episodes),
        recovery=segments(sampler.from_policies_other_episode(pairs, behaviour_episodes)),
        joint=segments(sampler.from_pairs(pairs)) if joint else None,
    )


def sample_joint_batch(
    sampler: SegmentSampler, table: TransitionTable, size: int
) -> tuple[torch.Tensor, Segments, Segments]:
    """Anchor and positive both from D_{i,k}: the phi_b pretraining batch."""
    pairs = sampler.random_pairs(size)
    anchor = table.gather(*sampler.segment_rows(sampler.from_pairs(pairs)))
    positive = table.gather(*sampler.segment_rows(sampler.from_pairs(pairs)))
    return torch.from_numpy(pairs), anchor, positive


# ----------------------------------------------------------------------------- steps


class JointPretrainer:
    """phi_b by the context-behaviour joint contrast (Sec. 3.2)."""

    def __init__(self, modules: TrainingModules, config: TrainConfig):
        self.modules, self.config = modules, config
        self.encoder = _built(modules.joint_encoder, "joint_encoder")
        self.key_encoder = _built(modules.joint_key_encoder, "joint_key_encoder")
        self.critic = _built(modules.joint_critic, "joint_critic")
        params = [*self.encoder.parameters(), *self.critic.parameters()]
        self.optimiser = torch.optim.Adam(params, lr=config.lr_joint, fused=True)

    def step(self, batch: tuple[torch.Tensor, Segments, Segments]) -> dict[str, float]:
        pairs, anchor, positive = batch
        z_anchor = self.encoder(anchor.context(), anchor.mask)
        with torch.no_grad():
            z_keys = self.key_encoder(positive.context(), positive.mask)
        loss = joint_contrast_loss(z_anchor, z_keys, self.critic, pairs)
        self.optimiser.zero_grad(set_to_none=True)
        loss.backward()
        self.optimiser.step()
        momentum_update(self.key_encoder, self.encoder, self.config.momentum_tau)
        return {"joint_contrast": loss.item()}


class RepresentationTrainer:
    """One step of Eq. 6 (with Eq. 4 steps on q_psi1 first when MIN MI is on)."""

    def __init__(self, modules: TrainingModules, algorithm: AlgorithmSpec, config: TrainConfig):
        self.modules, self.algorithm, self.config = modules, algorithm, config
        m = modules
        groups = [
            {"params": list(m.env_encoder.parameters()), "lr": config.lr_env},
            {
                "params": [*m.policy_encoder.parameters(), *m.policy_decoder.parameters()],
                "lr": config.lr_policy,
            },
        ]
        if m.env_critic is not None:
            groups.append({"params": list(m.env_critic.parameters()), "lr": config.lr_env})
        if m.dynamics is not None:
            groups.append({"params": list(m.dynamics.parameters()), "lr": config.lr_dynamics})
        if m.completeness is not None:
            groups.append(
                {"params": list(m.completeness.parameters()), "lr": config.lr_completeness}
            )
        self.optimiser = torch.optim.Adam(groups, fused=True)
        self.club_optimiser = (
            torch.optim.Adam(m.club.parameters(), lr=config.lr_club, fused=True) if m.club else None
        )
        self.joint_mean, self.joint_std = torch.zeros(()), torch.ones(())
        if m.joint_encoder is not None:
            m.joint_encoder.requires_grad_(False)

    def set_joint_stats(self, z_b: torch.Tensor) -> None:
        """Fixed standardisation of the frozen phi_b's outputs (config joint_standardize)."""
        self.joint_mean = z_b.mean(dim=0)
        self.joint_std = z_b.std(dim=0).clamp_min(1e-6)

    def env_loss(self, z_e: torch.Tensor, batch: RepresentationBatch) -> torch.Tensor:
        m, positive = self.modules, batch.positive
        if m.env_critic is not None:
            with torch.no_grad():
                keys = _built(m.env_key_encoder, "env_key_encoder")(
                    positive.context(), positive.mask
                )
            return context_contrast_loss(z_e, keys, m.env_critic, batch.variants)
        return dynamics_prediction_loss(
            _built(m.dynamics, "dynamics"),
            z_e,
            positive.states,
            positive.actions,
            positive.next_states,
            positive.mask,
        )

    def fit_club(self, z_e: torch.Tensor, z_pi: torch.Tensor) -> float:
        """Eq. 4 on detached embeddings: q follows the current encoders."""
        club = _built(self.modules.club, "club")
        optimiser = _built(self.club_optimiser, "club optimiser")
        loss = torch.zeros(())
        club.requires_grad_(True)
        for _ in range(self.config.club_q_steps):
            loss = club_mle_loss(club, z_e.detach(), z_pi.detach())
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            optimiser.step()
        club.requires_grad_(False)
        return loss.item()

    def step(self, batch: RepresentationBatch) -> dict[str, float]:
        m, config = self.modules, self.config
        z_e = m.env_encoder(batch.context.context(), batch.context.mask)
        z_pi = m.policy_encoder(batch.behaviour.behaviour(), batch.behaviour.mask)
        env = self.env_loss(z_e, batch)
        recovery = policy_recovery_loss(
            m.policy_decoder,
            z_pi,
            batch.recovery.states,
            batch.recovery.actions,
            batch.recovery.mask,
        )
        logged: dict[str, float] = {}
        decoupling = completeness = None
        if m.club is not None:
            x, y = (
                (standardise_batch(z_e), standardise_batch(z_pi))
                if config.club_standardize
                else (z_e, z_pi)
            )
            logged["club_mle"] = self.fit_club(x, y)
            # "env": only phi_e sheds what z_e shares with z_pi (ours, off by default).
            decoupling = club_upper_bound(
                m.club, x, y.detach() if config.club_gradient == "env" else y
            )
        if m.completeness is not None:
            with torch.no_grad():
                joint = _built(batch.joint, "joint batch")
                z_b = _built(m.joint_encoder, "joint_encoder")(joint.context(), joint.mask)
                z_b = (z_b - self.joint_mean) / self.joint_std
            completeness = completeness_loss(m.completeness, z_e, z_pi, z_b)
        total = total_representation_loss(
            env, recovery, decoupling, completeness, config.alpha, config.beta
        )
        self.optimiser.zero_grad(set_to_none=True)
        total.backward()
        self.optimiser.step()
        if m.env_key_encoder is not None:
            momentum_update(m.env_key_encoder, m.env_encoder, config.momentum_tau)
        logged.update(env=env.item(), recovery=recovery.item(), total=total.item())
        if decoupling is not None:
            logged["decoupling"] = decoupling.item()
        if completeness is not None:
            logged["completeness"] = completeness.item()
        return logged


@dataclass(frozen=True)
class EmbeddingBank:
    """Frozen-encoder embeddings of training data: the value stage's dataset."""

    states: torch.Tensor  # (N, obs)
    z_e: torch.Tensor  # (N, d_e)
    z_pi: torch.Tensor  # (N, d_pi)
    returns: torch.Tensor  # (N,) raw Monte-Carlo returns
    variants: torch.Tensor  # (N,) variant index
    policies: torch.Tensor  # (N,) policy index


class ValueTrainer:
    """Eq. 7 on an embedding bank, normalised targets, minibatches drawn with replacement.

    A ValueEnsemble trains every head on its own minibatch, drawn from its own bootstrap
    sample of the training episodes (`value_bootstrap`), with the within-variant ranking
    term (`value.value_ranking_loss`, weight `rank_weight`) beside Eq. 7.
    """

    def __init__(
        self,
        value: NeuralValue | QuadraticValue | ValueEnsemble,
        config: TrainConfig,
        bank: EmbeddingBank,
        targets: torch.Tensor,
        adversarial: bool = False,
    ):
        self.value, self.bank, self.targets = value, bank, targets
        self.heads = value_heads(value)
        self.batch = config.value_batch
        self.ensemble = isinstance(value, ValueEnsemble)
        self.rank_weight = config.rank_weight if self.ensemble else 0.0
        # pandr-com: the conservative objective term, its ascent in the metric of the
        # policies' centroid embeddings (the adaptation trust region's metric)
        self.com_weight = config.com_weight if adversarial and self.ensemble else 0.0
        self.com_steps, self.com_step = config.com_steps, config.com_step
        self.com_scale = _centroid_scale(bank) if self.com_weight > 0 else None
        self.bootstrap = config.value_bootstrap
        self.bootstrap_unit = config.value_bootstrap_unit
        self.samples_per_episode = config.value_samples_per_episode
        self.samples: torch.Tensor | None = None
        self.optimiser = torch.optim.Adam(value.parameters(), lr=config.lr_value, fused=True)

    def draw(self, generator: torch.Generator) -> torch.Tensor:
        """Minibatch rows: (B,) for one value, (E, B) for an ensemble."""
        rows = self.bank.returns.shape[0]
        if not self.ensemble:
            return torch.randint(0, rows, (self.batch,), generator=generator)
        if self.samples is None:
            self.samples = self._bootstrap_rows(generator)
        picks = torch.randint(
            0, self.samples.shape[1], (len(self.heads), self.batch), generator=generator
        )
        return self.samples.gather(1, picks)

    def _bootstrap_rows(self, generator: torch.Generator) -> torch.Tensor:
        """(E, rows) per head: every row, or the rows of a bootstrap sample of episodes
        (the bank holds `value_samples_per_episode` consecutive rows per episode) or of
        variants (`value_bootstrap_unit`)."""
        heads, rows = len(self.heads), self.bank.returns.shape[0]
        if not self.bootstrap:
            return torch.arange(rows).expand(heads, rows).clone()
        if self.bootstrap_unit == "variants":
            return torch.stack([self._variant_sample(rows, generator) for _ in range(heads)])
        per = self.samples_per_episode
        episodes = torch.randint(0, rows // per, (heads, rows // per), generator=generator)
        return (episodes[:, :, None] * per + torch.arange(per)).reshape(heads, -1)

    def _variant_sample(self, rows: int, generator: torch.Generator) -> torch.Tensor:
        """`rows` rows drawn uniformly from the rows of a bootstrap sample of the bank's
        variants (each drawn variant's rows as often as it was drawn)."""
        variants = torch.unique(self.bank.variants)
        drawn = variants[torch.randint(0, len(variants), (len(variants),), generator=generator)]
        pool = torch.cat([torch.nonzero(self.bank.variants == v).flatten() for v in drawn])
        return pool[torch.randint(0, len(pool), (rows,), generator=generator)]

    def step(self, rows: torch.Tensor) -> dict[str, float]:
        loss, losses = self._ensemble_loss(rows) if self.ensemble else self._single_loss(rows)
        self.optimiser.zero_grad(set_to_none=True)
        loss.backward()
        self.optimiser.step()
        return losses

    def _single_loss(self, rows: torch.Tensor) -> tuple[torch.Tensor, dict[str, float]]:
        b = self.bank
        loss = value_mse_loss(
            self.value, b.states[rows], b.z_e[rows], b.z_pi[rows], self.targets[rows]
        )
        return loss, {"value": loss.item()}

    def _ensemble_loss(self, rows: torch.Tensor) -> tuple[torch.Tensor, dict[str, float]]:
        b, mse, rank, com = self.bank, [], [], []
        for head, r in zip(self.heads, rows, strict=True):
            predictions = head(b.states[r], b.z_e[r], b.z_pi[r])
            mse.append((predictions - self.targets[r]).pow(2).mean())
            rank.append(
                value_ranking_loss(predictions, self.targets[r], b.variants[r], b.policies[r])
            )
            if self.com_scale is not None:
                com.append(self._conservative_term(head, r, predictions, self.com_scale))
        mse_sum, rank_sum = torch.stack(mse).sum(), torch.stack(rank).sum()
        heads = len(mse)
        losses = {"value": mse_sum.item() / heads, "rank": rank_sum.item() / heads}
        loss = mse_sum + self.rank_weight * rank_sum
        if com:
            com_sum = torch.stack(com).sum()
            losses["conservative"] = com_sum.item() / heads
            loss = loss + self.com_weight * com_sum
        return loss, losses

    def _conservative_term(
        self,
        head: NeuralValue | QuadraticValue,
        r: torch.Tensor,
        predictions: torch.Tensor,
        scale: torch.Tensor,
    ) -> torch.Tensor:
        b = self.bank
        states, z_e = b.states[r], b.z_e[r]
        moved = adversarial_embeddings(
            head, states, z_e, b.z_pi[r], scale, self.com_steps, self.com_step
        )
        return conservative_objective_loss(head, states, z_e, predictions, moved)


def _centroid_scale(bank: EmbeddingBank) -> torch.Tensor:
    """Per-dimension std of the policies' mean embeddings in the bank."""
    policies, index = torch.unique(bank.policies, return_inverse=True)
    sums = torch.zeros(policies.shape[0], bank.z_pi.shape[1]).index_add_(0, index, bank.z_pi)
    counts = torch.bincount(index, minlength=policies.shape[0]).clamp_min(1)[:, None]
    centroids = sums / counts
    if centroids.shape[0] < 2:
        return torch.ones(bank.z_pi.shape[1])
    return centroids.std(dim=0).clamp_min(1e-3)


# ----------------------------------------------------------------------------- embedding


@torch.no_grad()
def embed_segments(encoder: Encoder, segments: Segments, kind: str) -> torch.Tensor:
    features = segments.context() if kind == "context" else segments.behaviour()
    embeddings: torch.Tensor = encoder(features, segments.mask)
    return embeddings


@torch.no_grad()
def embed_episodes(
    encoder: SetEncoder,
    sampler: SegmentSampler,
    table: TransitionTable,
    episodes: np.ndarray,
    kind: str,
) -> torch.Tensor:
    """One random K-step segment per listed episode, encoded in chunks -> (N, d)."""
    parts = []
    for start in range(0, episodes.shape[0], EMBED_CHUNK):
        chunk = episodes[start : start + EMBED_CHUNK]
        parts.append(embed_segments(encoder, table.gather(*sampler.segment_rows(chunk)), kind))
    return torch.cat(parts) if parts else torch.zeros(0, encoder.out.out_features)


def build_value_bank(
    modules: TrainingModules,
    sampler: SegmentSampler,
    table: TransitionTable,
    data: OfflineData,
    episodes: np.ndarray,
    config: TrainConfig,
) -> EmbeddingBank:
    """Per training episode of D_{i,k}, `value_samples_per_episode` rows: z_e and z_pi from
    segments of random episodes of the same D_{i,k}, the episode's s_0 and G(s_0) (or a
    random s_t and its return-to-go with value_target='sampled')."""
    repeated = np.repeat(episodes, config.value_samples_per_episode)
    pair_of_episode = _pair_labels(sampler, data, repeated)
    z_e = embed_episodes(
        modules.env_encoder, sampler, table, sampler.from_pairs(pair_of_episode), "context"
    )
    z_pi = embed_episodes(
        modules.policy_encoder, sampler, table, sampler.from_pairs(pair_of_episode), "behaviour"
    )
    states, returns = _value_targets(data, repeated, config, sampler.rng)
    return EmbeddingBank(
        states=states,
        z_e=z_e,
        z_pi=z_pi,
        returns=returns,
        variants=torch.from_numpy(data.variant_index[repeated]),
        policies=torch.from_numpy(data.policy_index[repeated]),
    )


def _pair_labels(sampler: SegmentSampler, data: OfflineData, episodes: np.ndarray) -> np.ndarray:
    keys = data.variant_index[episodes] * sampler.num_policies + data.policy_index[episodes]
    labels: np.ndarray = np.searchsorted(sampler.pair_keys, keys)
    return labels


def _value_targets(
    data: OfflineData, episodes: np.ndarray, config: TrainConfig, rng: np.random.Generator
) -> tuple[torch.Tensor, torch.Tensor]:
    if config.value_target == "initial":
        states = data.initial_states()[episodes]
        returns = data.episode_returns(config.gamma)[episodes]
    else:
        local = (rng.random(episodes.shape[0]) * data.lengths[episodes]).astype(np.int64)
        rows = data.offsets[episodes] + local
        states = data.observations[rows + episodes]
        returns = data.returns_to_go(config.gamma)[rows]
    return torch.from_numpy(np.ascontiguousarray(states)), torch.from_numpy(returns).float()


def _policy_states(setup: TrainingSetup, config: TrainConfig, seed: int) -> dict[str, Any]:
    """The segments' states adaptation.EncodedMixture encodes (none with 0 segments)."""
    if config.mixture_segments == 0:
        return {}
    states, mask = policy_segments(setup.sampler, setup.table, config.mixture_segments, seed)
    return {"policy_states": states, "policy_states_mask": mask}


def class_means(embeddings: torch.Tensor, labels: torch.Tensor, classes: int) -> torch.Tensor:
    """(classes, d) mean embedding per label (zeros for a label with no rows)."""
    sums = torch.zeros(classes, embeddings.shape[1]).index_add_(0, labels, embeddings)
    counts = torch.bincount(labels, minlength=classes).clamp_min(1)
    return sums / counts[:, None].to(embeddings.dtype)


# ----------------------------------------------------------------------------- driver


class Reporter:
    """Progress callbacks and cancellation checks, with an overall fraction."""

    def __init__(
        self,
        totals: dict[str, int],
        every: int,
        progress: Progress | None,
        should_stop: ShouldStop | None,
    ):
        self.totals, self.every = totals, every
        self.progress, self.should_stop = progress, should_stop
        self.done_before: dict[str, int] = {}
        running = 0
        for stage, total in totals.items():
            self.done_before[stage] = running
            running += total
        self.grand_total = max(running, 1)
        self.step_seconds = dict.fromkeys(totals, 0.0)

    def timed_step(
        self, stage: str, step_fn: Callable[[Batch], dict[str, float]], batch: Batch
    ) -> dict[str, float]:
        """Run one optimisation step, adding its time to the stage's pure-step seconds
        (what benchmarks/train.py compares the stage's wall time against)."""
        started = time.perf_counter()
        losses = step_fn(batch)
        self.step_seconds[stage] += time.perf_counter() - started
        return losses

    def tick(self, stage: str, step: int, losses: dict[str, float]) -> None:
        if self.should_stop is not None and self.should_stop():
            raise Cancelled(f"training cancelled during {stage} at step {step}")
        total = self.totals[stage]
        if self.progress is not None and (step % self.every == 0 or step == total):
            fraction = (self.done_before[stage] + step) / self.grand_total
            self.progress(
                {
                    "stage": stage,
                    "step": step,
                    "total": total,
                    "fraction": fraction,
                    "losses": dict(losses),
                }
            )


def _action_bounds(config: TrainConfig, stats: FeatureStats) -> tuple[tuple[float, ...], ...]:
    low = config.action_low or tuple(float(v) for v in stats.act_min)
    high = config.action_high or tuple(float(v) for v in stats.act_max)
    if len(low) != stats.act_min.shape[0] or len(high) != stats.act_min.shape[0]:
        raise ValueError("train config: action_low/action_high must have act_dim entries")
    high = tuple(max(h, lo + 1e-3) for lo, h in zip(low, high, strict=True))
    return tuple(low), high


def train(
    data: OfflineData,
    algorithm: str,
    config: TrainConfig,
    seed: int,
    progress: Progress | None = None,
    should_stop: ShouldStop | None = None,
) -> TrainedModel:
    """Train `algorithm` on `data`; same data, config and seed give identical weights.

    The progress callback receives {"stage", "step", "total", "fraction", "losses"} every
    `config.progress_every` steps (fraction over all stages); `should_stop()` is polled
    every step and a True raises `Cancelled`.
    """
    spec = get_algorithm(algorithm)
    threads = torch.get_num_threads()
    torch.set_num_threads(config.num_threads)
    try:
        if not (spec.model_members and config.model_members > 1):
            with _seeded(seed):
                return _train(data, spec, config, seed, progress, should_stop)
        # pandr-ce: config.model_members pandr-c models, one after another, combined
        count = config.model_members
        member_config = dataclasses.replace(config, model_members=1)
        members = []
        for m in range(count):
            report = _member_progress(progress, m, count)
            with _seeded(member_seed(seed, m)):
                members.append(
                    _train(data, spec, member_config, member_seed(seed, m), report, should_stop)
                )
        return combine_members(members, spec.name, config, seed)
    finally:
        torch.set_num_threads(threads)


@contextmanager
def _seeded(seed: int) -> Iterator[None]:
    """torch's global generator seeded for one training, restored after it."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        yield


def _member_progress(progress: Progress | None, member: int, count: int) -> Progress | None:
    """Member m's reports: its stages named with the member, fraction over all members."""
    if progress is None:
        return None

    def report(event: dict[str, Any]) -> None:
        progress(
            {
                **event,
                "stage": f"{event['stage']} (member {member + 1}/{count})",
                "fraction": (member + event["fraction"]) / count,
            }
        )

    return report


@dataclass
class TrainingSetup:
    """Everything the stages share: the split, the data in memory, the modules."""

    data: OfflineData
    algorithm: AlgorithmSpec
    config: TrainConfig
    seed: int
    train_episodes: np.ndarray
    heldout_episodes: np.ndarray
    table: TransitionTable
    sampler: SegmentSampler
    model_spec: ModelSpec
    modules: TrainingModules

    def stage_totals(self) -> dict[str, int]:
        return {
            "joint_pretraining": self.config.joint_pretrain_steps if self.algorithm.max_mi else 0,
            "representation": self.config.representation_steps,
            "value": self.config.value_steps,
            "world_model": self.config.world_model_steps * self.config.world_model_members
            if self.algorithm.world_model
            else 0,
        }


def prepare_training(
    data: OfflineData, algorithm: AlgorithmSpec, config: TrainConfig, seed: int
) -> TrainingSetup:
    """Split, load the transitions, measure normalisers, build the modules (seeded by the
    caller's torch seed)."""
    train_episodes, heldout_episodes = heldout_split(data, config.heldout_fraction, seed)
    table = TransitionTable(data)
    sampler = SegmentSampler(data, train_episodes, config.segment_length, seed)
    rows = torch.from_numpy(np.flatnonzero(np.isin(data.step_episode(), train_episodes)))
    stats = FeatureStats.measure(table, rows)
    low, high = _action_bounds(config, stats)
    model_spec = ModelSpec.build(algorithm, config, data.obs_dim, data.act_dim, low, high)
    return TrainingSetup(
        data=data,
        algorithm=algorithm,
        config=config,
        seed=seed,
        train_episodes=train_episodes,
        heldout_episodes=heldout_episodes,
        table=table,
        sampler=sampler,
        model_spec=model_spec,
        modules=build_training_modules(algorithm, config, model_spec, stats),
    )


def run_joint_pretraining(setup: TrainingSetup, reporter: Reporter) -> dict[str, float]:
    config, losses = setup.config, {}
    pretrainer = JointPretrainer(setup.modules, config)
    for step in range(1, setup.stage_totals()["joint_pretraining"] + 1):
        batch = sample_joint_batch(setup.sampler, setup.table, config.batch_pairs)
        losses = reporter.timed_step("joint_pretraining", pretrainer.step, batch)
        reporter.tick("joint_pretraining", step, losses)
    return losses


def representation_trainer(setup: TrainingSetup) -> RepresentationTrainer:
    trainer = RepresentationTrainer(setup.modules, setup.algorithm, setup.config)
    if setup.algorithm.max_mi and setup.config.joint_standardize:
        episodes = setup.train_episodes
        sample = episodes[setup.sampler.rng.integers(0, episodes.size, 1024)]
        z_b = embed_episodes(
            _built(setup.modules.joint_encoder, "joint_encoder"),
            setup.sampler,
            setup.table,
            sample,
            "context",
        )
        trainer.set_joint_stats(z_b)
    return trainer


def run_representation(setup: TrainingSetup, reporter: Reporter) -> dict[str, float]:
    config, losses = setup.config, {}
    trainer = representation_trainer(setup)
    for step in range(1, config.representation_steps + 1):
        batch = sample_representation_batch(
            setup.sampler, setup.table, config.batch_pairs, setup.algorithm.max_mi
        )
        losses = reporter.timed_step("representation", trainer.step, batch)
        reporter.tick("representation", step, losses)
    return losses


def value_trainer(setup: TrainingSetup) -> tuple[ValueTrainer, EmbeddingBank, ReturnNormaliser]:
    """Freeze the encoders, embed the training data, set up Eq. 7 on it."""
    modules = setup.modules
    for module in (modules.env_encoder, modules.policy_encoder):
        module.eval()
    bank = build_value_bank(
        modules, setup.sampler, setup.table, setup.data, setup.train_episodes, setup.config
    )
    normaliser = _normaliser(setup.config, bank.returns)
    trainer = ValueTrainer(
        modules.value,
        setup.config,
        bank,
        normaliser.normalise(bank.returns),
        adversarial=setup.algorithm.adversarial_value,
    )
    return trainer, bank, normaliser


def run_value(setup: TrainingSetup, trainer: ValueTrainer, reporter: Reporter) -> dict[str, float]:
    config, losses = setup.config, {}
    generator = torch.Generator().manual_seed(setup.seed)
    for step in range(1, config.value_steps + 1):
        batch = trainer.draw(generator)
        losses = reporter.timed_step("value", trainer.step, batch)
        reporter.tick("value", step, losses)
    return losses


def run_world_model(
    setup: TrainingSetup, reporter: Reporter
) -> tuple[WorldModelEnsemble, dict[str, float]]:
    """pandr-cm's world model, on the training episodes (not the held-out ones), and its
    last step's losses."""
    config = setup.config
    last: dict[str, float] = {}

    def tick(step: int, losses: dict[str, float]) -> None:
        last.update(losses)
        reporter.tick("world_model", step, losses)

    world_config = WorldModelConfig(
        z_dim=config.world_model_z_dim,
        hidden=config.world_model_hidden,
        members=config.world_model_members,
        steps=config.world_model_steps,
    )
    world = fit_world_model(setup.data, world_config, setup.seed, setup.train_episodes, tick)
    return world, last


def _train(
    data: OfflineData,
    spec: AlgorithmSpec,
    config: TrainConfig,
    seed: int,
    progress: Progress | None,
    should_stop: ShouldStop | None,
) -> TrainedModel:
    started = time.perf_counter()
    data = data.without(config.exclude_variants, config.exclude_policies)
    setup = prepare_training(data, spec, config, seed)
    reporter = Reporter(setup.stage_totals(), config.progress_every, progress, should_stop)
    timings: dict[str, float] = {"setup": time.perf_counter() - started}
    last: dict[str, dict[str, float]] = {}

    mark = time.perf_counter()
    if spec.max_mi:
        last["joint_pretraining"] = run_joint_pretraining(setup, reporter)
    timings["joint_pretraining"] = time.perf_counter() - mark

    mark = time.perf_counter()
    last["representation"] = run_representation(setup, reporter)
    timings["representation"] = time.perf_counter() - mark

    mark = time.perf_counter()
    trainer, bank, normaliser = value_trainer(setup)
    last["value"] = run_value(setup, trainer, reporter)
    timings["value"] = time.perf_counter() - mark

    mark = time.perf_counter()
    world_model = None
    if spec.world_model:
        world_model, last["world_model"] = run_world_model(setup, reporter)
    timings["world_model"] = time.perf_counter() - mark

    modules = setup.modules
    model = TrainedModel(
        algorithm=spec.name,
        config=config,
        spec=setup.model_spec,
        normaliser=normaliser,
        variant_ids=list(data.variant_ids),
        policy_ids=list(data.policy_ids),
        env_centroids=class_means(bank.z_e, bank.variants, data.num_variants),
        policy_centroids=class_means(bank.z_pi, bank.policies, data.num_policies),
        **_policy_states(setup, config, seed),
        env_encoder=modules.env_encoder,
        policy_encoder=modules.policy_encoder,
        policy_decoder=modules.policy_decoder,
        value=modules.value,
        world_model=world_model,
    ).eval()

    mark = time.perf_counter()
    model.metrics = evaluate(
        model, bank, setup.sampler, setup.table, data, setup.heldout_episodes, seed
    )
    timings["metrics"] = time.perf_counter() - mark
    timings["total"] = time.perf_counter() - started
    model.info = {
        "seed": seed,
        "excluded_variants": list(config.exclude_variants),
        "excluded_policies": list(config.exclude_policies),
        "train_episodes": int(setup.train_episodes.size),
        "heldout_episodes": int(setup.heldout_episodes.size),
        "unusable_episodes": int(data.num_episodes - data.usable_episodes().size),
        "pairs": setup.sampler.num_pairs,
        "final_losses": last,
        "timings_s": timings,
        "step_s": dict(reporter.step_seconds),
    }
    return model


def _normaliser(config: TrainConfig, returns: torch.Tensor) -> ReturnNormaliser:
    fitted = ReturnNormaliser.fit(returns)
    low = fitted.low if config.return_low is None else config.return_low
    high = fitted.high if config.return_high is None else config.return_high
    return ReturnNormaliser(low=low, high=high if high > low else low + 1.0)


@torch.no_grad()
def evaluate(
    model: TrainedModel,
    bank: EmbeddingBank,
    sampler: SegmentSampler,
    table: TransitionTable,
    data: OfflineData,
    heldout: np.ndarray,
    seed: int,
) -> dict[str, float]:
    """The metrics of metrics.py on held-out episodes (see docs/learner.md)."""
    config = model.config
    episodes = np.repeat(heldout, config.metric_segments_per_episode)
    segments = table.gather(*sampler.segment_rows(episodes)) if episodes.size else None
    if segments is None:
        nan = float("nan")
        return {
            "env_id_accuracy": nan,
            "policy_id_accuracy": nan,
            "club_mi": nan,
            "value_r2": nan,
            "value_spearman": nan,
        }
    z_e = embed_segments(model.env_encoder, segments, "context")
    z_pi = embed_segments(model.policy_encoder, segments, "behaviour")
    variants = torch.from_numpy(data.variant_index[episodes])
    policies = torch.from_numpy(data.policy_index[episodes])
    states = torch.from_numpy(np.ascontiguousarray(data.initial_states()[episodes]))
    returns = torch.from_numpy(data.episode_returns(config.gamma)[episodes]).float()
    predicted = model.normaliser.denormalise(model.value(states, z_e, z_pi))
    with torch.enable_grad():
        mi = club_mi(bank.z_e, bank.z_pi, z_e, z_pi, config.metric_club_steps, seed + 1)
    return {
        "env_id_accuracy": identification_accuracy(z_e, variants, model.env_centroids),
        "policy_id_accuracy": identification_accuracy(z_pi, policies, model.policy_centroids),
        "club_mi": mi,
        "value_r2": r_squared(predicted, returns),
        "value_spearman": within_variant_spearman(predicted, returns, variants, policies),
    }
