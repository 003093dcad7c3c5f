"""Training configuration: one frozen dataclass, three presets, per-job overrides.

`paper` copies the paper's appendix tables (Tables 5, 6) where they give a value and the
authors' code elsewhere (1500 phi_b pretraining steps, K = 50, CLUB hidden 15). "Training
episodes 3000" is read as 3000 optimisation steps per stage.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, fields
from typing import Any


@dataclass(frozen=True)
class TrainConfig:
    # data
    segment_length: int = 50
    heldout_fraction: float = 0.15
    gamma: float = 1.0
    value_target: str = "initial"  # "initial": G(s_0) of each episode; "sampled": G(s_t)
    return_low: float | None = None  # fixed return range for normalisation; None: data min
    return_high: float | None = None
    action_low: tuple[float, ...] | None = None  # decoder bounds; None: data min/max
    action_high: tuple[float, ...] | None = None
    # sizes
    env_dim: int = 8
    policy_dim: int = 8
    joint_dim: int = 8
    encoder_hidden: int = 64
    decoder_hidden: tuple[int, ...] = (64, 64)
    dynamics_hidden: tuple[int, ...] = (32, 32)
    club_hidden: int = 15
    completeness_hidden: tuple[int, ...] = (64, 64)
    value_hidden: int = 128
    # representation stage
    joint_pretrain_steps: int = 1500
    representation_steps: int = 3000
    batch_pairs: int = 64
    lr_env: float = 0.001
    lr_policy: float = 0.01
    lr_dynamics: float = 0.001
    lr_joint: float = 0.001
    lr_club: float = 0.005
    lr_completeness: float = 0.005
    alpha: float = 1000.0
    beta: float = 1.0
    momentum_tau: float = 0.01
    club_q_steps: int = 1
    club_standardize: bool = True  # Eq. 3, 4 on batch-standardised embeddings (ours)
    club_gradient: str = "both"  # Eq. 3 trains phi_e and phi_pi ("both") or phi_e only ("env")
    joint_standardize: bool = True  # z_b standardised with fixed post-pretraining stats
    # z_e on the unit sphere for contrastive encoders too (PDVF's dynamics z_e always is):
    # Euclidean centroids of unnormalised InfoNCE embeddings mix norm and direction.
    contrastive_unit_env: bool = False
    completeness_min_scale: float = 1e-4
    # value stage
    value_steps: int = 3000
    value_batch: int = 128
    lr_value: float = 0.005
    value_samples_per_episode: int = 4
    # conservative algorithms only (pandr-c): value ensemble and ranking term
    value_heads: int = 5
    value_bootstrap: bool = True  # each head on its own bootstrap sample of the episodes
    # what a head's bootstrap sample draws: "episodes", or "variants" (whole train
    # variants, so heads disagree where the probe's variant lies off the train range)
    value_bootstrap_unit: str = "episodes"
    rank_weight: float = 1.0  # weight of value.value_ranking_loss beside Eq. 7
    # pandr-com only: value.conservative_objective_loss's weight, and the ascent that finds
    # its embeddings (steps of com_step in the metric of the batch's policy embeddings)
    com_weight: float = 0.5
    com_steps: int = 5
    com_step: float = 0.2
    # pandr-ce only: how many pandr-c models (seeds) the combined model holds; 3 for cost
    # (3x pandr-c's training), measured by size on validation in docs/learner.md
    model_members: int = 3
    # pandr-cm only: the world model of a variant that ranks the collectors by their
    # rollouts (world_model.py): its members, each one's Adam steps, z_m's size, its width
    world_model_members: int = 3
    world_model_steps: int = 4000
    world_model_z_dim: int = 8
    world_model_hidden: int = 128
    # metrics
    metric_segments_per_episode: int = 2
    metric_club_steps: int = 300
    # adaptation defaults (the service may override per request)
    adapt_steps: int = 100
    adapt_lr: float = 0.01
    adapt_starts: int = 16
    adapt_record_every: int = 10
    # conservative ascent (pandr-c): objective mean - kappa * std over the value heads,
    # each iterate kept within adapt_radius of its start in the metric of the collectors'
    # embeddings (per-dimension std of their centroids)
    adapt_kappa: float = 1.0
    adapt_radius: float = 1.0
    # the incumbent rule (pandr-c): a client keeps acting with its incumbent (the probe
    # collector) unless what it would switch to is predicted to beat it with confidence:
    # the heads' paired difference, mean - adapt_incumbent_kappa * std, above 0
    adapt_incumbent_kappa: float = 1.0
    # how a client acts with the answer: "decoded" (phi_pi^dec at the adapted z_pi, or the
    # V-ranked collector where the gain is not confident), "switching" (at every state
    # the best by V(s, z_e, z_pi) of the adapt_pool V-ranked collectors' own policies,
    # client/switching.py) or "probe" (no adaptation: the probe collector acts on, where
    # validation found that nothing the model picks beats it) or "mixture" (ascent over the
    # weights of the adapt_pool V-ranked collectors; the client acts with the weighted mean
    # of their own actions, client/mixture.py) or "nearest" (the own collector of the train
    # variant whose z_e centroid lies nearest the probe's; V not asked) or "rollout"
    # (pandr-cm: the collector whose rollouts in the world model of the probe's variant
    # predict the highest return; V not asked); chosen by client tune
    adapt_act: str = "decoded"
    adapt_pool: int = 3
    # where mixture ascent puts the mixture of weights w: "interpolated" (w @ the members'
    # centroids) or "encoded" (the policy encoder's embedding of the mixed actions,
    # adaptation.EncodedMixture); the states it encodes: `mixture_segments` K-step
    # segments of each policy's training episodes, stored with the model
    adapt_mixture_embedding: str = "interpolated"
    mixture_segments: int = 4
    # leave-variants-out validation: train variants whose episodes training leaves out, and
    # policies (the collectors trained on those variants) whose episodes it leaves out
    exclude_variants: tuple[int, ...] = ()
    exclude_policies: tuple[int, ...] = ()
    # the held-out train variants the adapt_* settings were chosen on (client tune)
    tuned_on: tuple[int, ...] = ()
    # runtime
    progress_every: int = 10
    num_threads: int = 1

    def to_json(self) -> dict[str, Any]:
        return {f.name: _jsonable(getattr(self, f.name)) for f in fields(self)}

    @classmethod
    def from_json(cls, payload: dict[str, Any]) -> TrainConfig:
        return _build(cls(), payload)


def _jsonable(value: Any) -> Any:
    return list(value) if isinstance(value, tuple) else value


ADAPT_ACTS = ("decoded", "switching", "probe", "mixture", "nearest", "rollout")
"""How a client acts with an adaptation (shared.choices.ACTS; client/switching.py)."""
MIXTURE_EMBEDDINGS = ("interpolated", "encoded")
"""Where mixture ascent embeds a mixture (shared.choices.MIXTURE_EMBEDDINGS)."""
BOOTSTRAP_UNITS = ("episodes", "variants")
"""What a value head's bootstrap sample draws with replacement."""

_TUPLE_FIELDS = {f.name for f in fields(TrainConfig) if "tuple" in str(f.type)}


def _build(base: TrainConfig, overrides: dict[str, Any]) -> TrainConfig:
    known = {f.name for f in fields(TrainConfig)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise ValueError(f"train config: unknown keys {unknown} (known: {sorted(known)})")
    values: dict[str, Any] = {
        key: tuple(value) if key in _TUPLE_FIELDS and value is not None else value
        for key, value in overrides.items()
    }
    config = dataclasses.replace(base, **values)
    _validate(config)
    return config


def _validate(config: TrainConfig) -> None:
    checks = {
        "segment_length must be >= 1": config.segment_length >= 1,
        "heldout_fraction must lie in [0, 0.9]": 0.0 <= config.heldout_fraction <= 0.9,
        "gamma must lie in (0, 1]": 0.0 < config.gamma <= 1.0,
        "value_target must be 'initial' or 'sampled'": config.value_target
        in ("initial", "sampled"),
        "club_gradient must be 'both' or 'env'": config.club_gradient in ("both", "env"),
        "batch_pairs must be >= 2": config.batch_pairs >= 2,
        "step counts must be >= 0": min(
            config.joint_pretrain_steps, config.representation_steps, config.value_steps
        )
        >= 0,
        "progress_every must be >= 1": config.progress_every >= 1,
        f"adapt_act must be one of {ADAPT_ACTS}": config.adapt_act in ADAPT_ACTS,
        "adapt_pool must be >= 1": config.adapt_pool >= 1,
        f"adapt_mixture_embedding must be one of {MIXTURE_EMBEDDINGS}": (
            config.adapt_mixture_embedding in MIXTURE_EMBEDDINGS
        ),
        "mixture_segments must be >= 0": config.mixture_segments >= 0,
        f"value_bootstrap_unit must be one of {BOOTSTRAP_UNITS}": (
            config.value_bootstrap_unit in BOOTSTRAP_UNITS
        ),
        "value_heads must be >= 2": config.value_heads >= 2,
        "rank_weight, com_weight, com_step, adapt_kappa, adapt_radius and "
        "adapt_incumbent_kappa must be >= 0": min(
            config.rank_weight,
            config.com_weight,
            config.com_step,
            config.adapt_kappa,
            config.adapt_radius,
            config.adapt_incumbent_kappa,
        )
        >= 0,
        "com_steps must be >= 1": config.com_steps >= 1,
        "model_members must be >= 1": config.model_members >= 1,
        "world_model_members, world_model_z_dim and world_model_hidden must be >= 1": all(
            size >= 1
            for size in (
                config.world_model_members,
                config.world_model_z_dim,
                config.world_model_hidden,
            )
        ),
        "world_model_steps must be >= 0": config.world_model_steps >= 0,
    }
    failed = [message for message, ok in checks.items() if not ok]
    if failed:
        raise ValueError(f"train config: {'; '.join(failed)}")


# Picked on the synthetic dataset (docs/learner.md, "MI weights"): with standardised CLUB
# inputs, alpha 1000 / beta 1 let the MI terms swamp L_CC and L_PR at our loss scales.
_MI_WEIGHTS = {"alpha": 0.3, "beta": 0.01, "club_q_steps": 5}
# Measured on spaceship-charge bench data (docs/learner.md): unit-norm contrastive z_e
# raised pandr's nearest-centroid env_id from 0.815 / 0.804 to 0.879 / 0.904 (seeds 0, 1).
_UNIT_ENV = {"contrastive_unit_env": True}

PRESETS: dict[str, dict[str, Any]] = {
    "smoke": {
        "joint_pretrain_steps": 10,
        "representation_steps": 30,
        "value_steps": 30,
        "batch_pairs": 16,
        "value_batch": 32,
        "encoder_hidden": 32,
        "value_samples_per_episode": 2,
        "metric_club_steps": 30,
        "world_model_members": 2,
        "world_model_steps": 20,
        "world_model_hidden": 32,
        **_MI_WEIGHTS,
        **_UNIT_ENV,
        "progress_every": 5,
    },
    "quick": {  # the demo's: about a minute on 2 cores
        "joint_pretrain_steps": 100,
        "representation_steps": 400,
        "value_steps": 400,
        "batch_pairs": 32,
        "world_model_steps": 1000,
        **_MI_WEIGHTS,
        **_UNIT_ENV,
        "progress_every": 10,
    },
    "bench": {
        "joint_pretrain_steps": 300,
        "representation_steps": 1000,
        "value_steps": 1000,
        "batch_pairs": 64,
        **_MI_WEIGHTS,
        **_UNIT_ENV,
        "progress_every": 25,
    },
    "paper": {**_UNIT_ENV},
}


def make_config(preset: str = "paper", overrides: dict[str, Any] | None = None) -> TrainConfig:
    """A preset's values, then the job's overrides, as a validated frozen config."""
    if preset not in PRESETS:
        raise ValueError(f"train config: unknown preset {preset!r} (known: {', '.join(PRESETS)})")
    base = _build(TrainConfig(), PRESETS[preset])
    return _build(base, overrides or {})
