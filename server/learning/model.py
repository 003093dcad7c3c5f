"""What training produces: the inference modules, their architecture as JSON and the
domain-free metadata the adaptation service needs."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, NotRequired, TypedDict

import torch
from torch import nn

from server.learning.algorithms import AlgorithmSpec, get_algorithm
from server.learning.encoders import Encoder, EncoderStack, PolicyDecoder, SetEncoder
from server.learning.presets import TrainConfig
from server.learning.value import NeuralValue, QuadraticValue, ReturnNormaliser, ValueEnsemble
from server.learning.world_model import WorldModelEnsemble


@dataclass(frozen=True)
class ModelSpec:
    """Everything needed to rebuild the inference modules before loading weights."""

    obs_dim: int
    act_dim: int
    env_dim: int
    policy_dim: int
    encoder_hidden: int
    decoder_hidden: tuple[int, ...]
    value_hidden: int
    value_kind: str
    normalize_env: bool
    normalize_policy: bool
    action_low: tuple[float, ...]
    action_high: tuple[float, ...]
    value_heads: int = 1  # > 1: a ValueEnsemble of neural heads (conservative algorithms)
    # > 1: pandr-ce's combined model of that many members (server/learning/members.py);
    # env_dim, policy_dim, decoder_hidden and value_heads are then the members' summed
    members: int = 1
    # > 0: pandr-cm's world model (server/learning/world_model.py) of that many members
    world_model_members: int = 0
    world_model_z_dim: int = 0
    world_model_hidden: int = 0

    @classmethod
    def build(
        cls,
        algorithm: AlgorithmSpec,
        config: TrainConfig,
        obs_dim: int,
        act_dim: int,
        action_low: tuple[float, ...],
        action_high: tuple[float, ...],
    ) -> ModelSpec:
        return cls(
            obs_dim=obs_dim,
            act_dim=act_dim,
            env_dim=config.env_dim,
            policy_dim=config.policy_dim,
            encoder_hidden=config.encoder_hidden,
            decoder_hidden=tuple(config.decoder_hidden),
            value_hidden=config.value_hidden,
            value_kind=algorithm.value,
            normalize_env=algorithm.normalizes_env(config.contrastive_unit_env),
            normalize_policy=algorithm.normalize_policy_embedding,
            action_low=tuple(action_low),
            action_high=tuple(action_high),
            value_heads=config.value_heads if algorithm.conservative else 1,
            **_world_model_spec(algorithm, config),
        )

    def to_json(self) -> dict[str, Any]:
        return {
            key: list(value) if isinstance(value, tuple) else value
            for key, value in asdict(self).items()
        }

    @classmethod
    def from_json(cls, payload: dict[str, Any]) -> ModelSpec:
        values = dict(payload)
        for key in ("decoder_hidden", "action_low", "action_high"):
            values[key] = tuple(values[key])
        return cls(**values)

    def decoder_config(self) -> dict[str, Any]:
        return {
            "obs_dim": self.obs_dim,
            "act_dim": self.act_dim,
            "z_dim": self.policy_dim,
            "hidden": list(self.decoder_hidden),
            "action_low": list(self.action_low),
            "action_high": list(self.action_high),
        }


def _world_model_spec(algorithm: AlgorithmSpec, config: TrainConfig) -> dict[str, int]:
    if not algorithm.world_model:
        return {}
    return {
        "world_model_members": config.world_model_members,
        "world_model_z_dim": config.world_model_z_dim,
        "world_model_hidden": config.world_model_hidden,
    }


class InferenceModules(TypedDict):
    env_encoder: Encoder
    policy_encoder: Encoder
    policy_decoder: PolicyDecoder
    value: NeuralValue | QuadraticValue | ValueEnsemble
    world_model: NotRequired[WorldModelEnsemble]


def _encoder(spec: ModelSpec, in_dim: int, out_dim: int, normalize: bool) -> Encoder:
    """One set encoder, or for a combined model one per member, each out_dim / members."""
    if spec.members == 1:
        return SetEncoder(in_dim, out_dim, spec.encoder_hidden, normalize=normalize)
    part = out_dim // spec.members
    return EncoderStack(
        [SetEncoder(in_dim, part, spec.encoder_hidden, normalize) for _ in range(spec.members)]
    )


def build_inference_modules(spec: ModelSpec) -> InferenceModules:
    """Fresh env encoder, policy encoder, policy decoder and value net for a spec."""
    context_dim = 2 * spec.obs_dim + spec.act_dim
    behaviour_dim = spec.obs_dim + spec.act_dim
    dims = (spec.obs_dim, spec.env_dim, spec.policy_dim, spec.value_hidden)
    if spec.value_kind == "quadratic":
        value: NeuralValue | QuadraticValue | ValueEnsemble = QuadraticValue(*dims)
    elif spec.value_heads > 1:
        value = ValueEnsemble(*dims, heads=spec.value_heads)
    else:
        value = NeuralValue(*dims)
    modules: InferenceModules = {
        "env_encoder": _encoder(spec, context_dim, spec.env_dim, spec.normalize_env),
        "policy_encoder": _encoder(spec, behaviour_dim, spec.policy_dim, spec.normalize_policy),
        "policy_decoder": PolicyDecoder.from_config(spec.decoder_config()),
        "value": value,
    }
    if spec.world_model_members > 0:
        modules["world_model"] = WorldModelEnsemble.build(
            spec.world_model_members,
            spec.obs_dim,
            spec.act_dim,
            spec.world_model_z_dim,
            spec.world_model_hidden,
        )
    return modules


@dataclass
class TrainedModel:
    """The modules and metadata a finished training job hands to the server."""

    algorithm: str
    config: TrainConfig
    spec: ModelSpec
    env_encoder: Encoder
    policy_encoder: Encoder
    policy_decoder: PolicyDecoder
    value: NeuralValue | QuadraticValue | ValueEnsemble
    normaliser: ReturnNormaliser
    variant_ids: list[int]
    policy_ids: list[int]
    env_centroids: torch.Tensor  # (M, env_dim): mean z_e per training variant
    policy_centroids: torch.Tensor  # (O, policy_dim): mean z_pi per collector policy
    metrics: dict[str, float] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)
    # (O, n, K, obs_dim) states of n K-step segments of each policy's training episodes
    # and their (O, n, K) mask: what adaptation.EncodedMixture encodes; None in
    # checkpoints written before it (mixture ascent then interpolates)
    policy_states: torch.Tensor | None = None
    policy_states_mask: torch.Tensor | None = None
    # pandr-cm: the world model that ranks the collectors (act "rollout")
    world_model: WorldModelEnsemble | None = None

    @property
    def algorithm_spec(self) -> AlgorithmSpec:
        return get_algorithm(self.algorithm)

    def modules(self) -> dict[str, nn.Module]:
        modules: dict[str, nn.Module] = {
            "env_encoder": self.env_encoder,
            "policy_encoder": self.policy_encoder,
            "policy_decoder": self.policy_decoder,
            "value": self.value,
        }
        if self.world_model is not None:
            modules["world_model"] = self.world_model
        return modules

    def eval(self) -> TrainedModel:
        for module in self.modules().values():
            module.eval()
            module.requires_grad_(False)
        return self
