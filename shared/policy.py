"""Networks both sides rebuild from safetensors: the collector actor, and mixtures of them.

A collector is a PPO policy whose actor is an MLP (64-64 tanh by default) giving the
mean of a Gaussian; its deterministic action is that mean clipped to the action box.
It travels as safetensors (weights) plus `ActorConfig` JSON (the architecture), and is
rebuilt here as plain numpy so that rollouts need neither torch nor stable-baselines3.

Tensor names: `hidden.{i}.weight` / `hidden.{i}.bias` for the hidden layers and
`mean.weight` / `mean.bias` for the output layer, each weight in torch's Linear layout
(out_features, in_features), float32.

A collector trained on normalised observations (SB3's VecNormalize) carries the frozen
statistics with its weights: `obs_norm.mean` and `obs_norm.var` (obs_dim,), float64, and
the config fields `obs_clip` and `obs_epsilon`. The actor then acts on RAW observations,
normalising them first exactly as VecNormalize does:
clip((obs - mean) / sqrt(var + epsilon), -obs_clip, obs_clip). An actor without them (every
collector stored before they existed) acts on its input as it is.

A mixture of collectors (`ActorMixture`: the weighted mean of their actions; stored as a
policy by the `bench-mixtures` collection preset, and what pandr-c's mixture ascent acts
with) travels as one safetensors file with each member's tensors under `m<k>.`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from safetensors.numpy import load as load_safetensors
from safetensors.numpy import save as save_safetensors

ACTOR_KIND = "gaussian-mlp-actor"
MIXTURE_KIND = "actor-mixture"
OBS_MEAN = "obs_norm.mean"
OBS_VAR = "obs_norm.var"
# Kept in float64, as VecNormalize keeps its running statistics.
_FLOAT64_TENSORS = (OBS_MEAN, OBS_VAR)
_ACTIVATIONS: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "tanh": np.tanh,
    "relu": lambda x: np.maximum(x, 0.0),
}


@dataclass(frozen=True)
class ActorConfig:
    """The architecture of a collector actor, as stored in a policy's `architecture` JSON."""

    obs_dim: int
    act_dim: int
    action_low: tuple[float, ...]
    action_high: tuple[float, ...]
    hidden: tuple[int, ...] = (64, 64)
    activation: str = "tanh"
    # Observation normalisation folded into the actor (both set, or neither).
    obs_clip: float | None = None
    obs_epsilon: float | None = None

    @property
    def normalises(self) -> bool:
        return self.obs_clip is not None

    def __post_init__(self) -> None:
        if (self.obs_clip is None) != (self.obs_epsilon is None):
            raise ValueError("obs_clip/obs_epsilon: give both or neither")
        if (
            self.obs_clip is not None
            and self.obs_epsilon is not None
            and not (self.obs_clip > 0 and self.obs_epsilon >= 0)
        ):
            raise ValueError(
                f"obs_clip/obs_epsilon: expected obs_clip > 0 and obs_epsilon "
                f">= 0, got {self.obs_clip!r} and {self.obs_epsilon!r}"
            )
        if self.activation not in _ACTIVATIONS:
            raise ValueError(
                f"activation: unknown {self.activation!r} (known: {', '.join(_ACTIVATIONS)})"
            )
        if len(self.action_low) != self.act_dim or len(self.action_high) != self.act_dim:
            raise ValueError(
                f"action_low/action_high: expected {self.act_dim} bounds each, got "
                f"{len(self.action_low)} and {len(self.action_high)}"
            )

    def to_json(self) -> dict[str, Any]:
        data: dict[str, Any] = {
            "kind": ACTOR_KIND,
            "obs_dim": self.obs_dim,
            "act_dim": self.act_dim,
            "hidden": list(self.hidden),
            "activation": self.activation,
            "action_low": list(self.action_low),
            "action_high": list(self.action_high),
        }
        if self.normalises:  # absent otherwise: an old actor's JSON stays byte-identical
            data["obs_clip"] = self.obs_clip
            data["obs_epsilon"] = self.obs_epsilon
        return data

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> ActorConfig:
        kind = data.get("kind", ACTOR_KIND)
        if kind != ACTOR_KIND:
            raise ValueError(f"kind: expected {ACTOR_KIND!r}, got {kind!r}")
        return cls(
            obs_dim=int(data["obs_dim"]),
            act_dim=int(data["act_dim"]),
            action_low=tuple(float(x) for x in data["action_low"]),
            action_high=tuple(float(x) for x in data["action_high"]),
            hidden=tuple(int(h) for h in data.get("hidden", (64, 64))),
            activation=str(data.get("activation", "tanh")),
            obs_clip=_optional_float(data.get("obs_clip")),
            obs_epsilon=_optional_float(data.get("obs_epsilon")),
        )

    def layer_shapes(self) -> dict[str, tuple[int, ...]]:
        """Every tensor name with its expected shape."""
        shapes: dict[str, tuple[int, ...]] = {}
        width = self.obs_dim
        for i, size in enumerate(self.hidden):
            shapes[f"hidden.{i}.weight"] = (size, width)
            shapes[f"hidden.{i}.bias"] = (size,)
            width = size
        shapes["mean.weight"] = (self.act_dim, width)
        shapes["mean.bias"] = (self.act_dim,)
        if self.normalises:
            shapes[OBS_MEAN] = (self.obs_dim,)
            shapes[OBS_VAR] = (self.obs_dim,)
        return shapes


def _optional_float(value: Any) -> float | None:
    return None if value is None else float(value)


class Actor:
    """The deterministic actor: clip(mean(obs)), batched over the leading axis."""

    def __init__(self, config: ActorConfig, tensors: dict[str, np.ndarray]) -> None:
        _check_tensors(config, tensors)
        self.config = config
        self.tensors: dict[str, np.ndarray] = {
            name: np.asarray(t, dtype=np.float64 if name in _FLOAT64_TENSORS else np.float32)
            for name, t in tensors.items()
        }
        # Kept transposed (in, out), float64. The forward pass uses einsum, not BLAS: its
        # sums run in a fixed order, so a row's action does not depend on the batch it is
        # in (BLAS kernels change with the batch size) nor on the machine's BLAS.
        self._layers = [
            (self._weight_t(f"hidden.{i}"), self.tensors[f"hidden.{i}.bias"].astype(np.float64))
            for i in range(len(config.hidden))
        ]
        self._mean = (self._weight_t("mean"), self.tensors["mean.bias"].astype(np.float64))
        self._activation = _ACTIVATIONS[config.activation]
        self._low = np.asarray(config.action_low, dtype=np.float64)
        self._high = np.asarray(config.action_high, dtype=np.float64)
        if config.obs_epsilon is not None:  # set with obs_clip: config.normalises
            if not np.all(self.tensors[OBS_VAR] >= 0):
                raise ValueError(f"weights: {OBS_VAR} must be >= 0 everywhere")
            self._obs_mean = self.tensors[OBS_MEAN]
            self._obs_scale = np.sqrt(self.tensors[OBS_VAR] + config.obs_epsilon)

    def _weight_t(self, prefix: str) -> np.ndarray:
        return np.ascontiguousarray(self.tensors[f"{prefix}.weight"].T, dtype=np.float64)

    def mean(self, observations: np.ndarray) -> np.ndarray:
        """The Gaussian mean for a batch (N, obs_dim) or one observation (obs_dim,) of raw
        observations (normalised here first if the actor carries statistics)."""
        h = self.normalise(observations)
        for weight_t, bias in self._layers:
            h = self._activation(_linear(h, weight_t, bias))
        weight_t, bias = self._mean
        return _linear(h, weight_t, bias)

    def normalise(self, observations: np.ndarray) -> np.ndarray:
        """What the MLP sees: VecNormalize's normalisation of raw observations, or them."""
        h = np.asarray(observations, dtype=np.float64)
        clip = self.config.obs_clip
        if clip is None:  # not config.normalises
            return h
        normalised: np.ndarray = np.clip((h - self._obs_mean) / self._obs_scale, -clip, clip)
        return normalised

    def act(self, observations: np.ndarray) -> np.ndarray:
        """The deterministic action: the mean clipped to the action box."""
        action: np.ndarray = np.clip(self.mean(observations), self._low, self._high)
        return action


def _linear(h: np.ndarray, weight_t: np.ndarray, bias: np.ndarray) -> np.ndarray:
    out: np.ndarray = np.einsum("...i,io->...o", h, weight_t) + bias
    return out


def actor_to_safetensors(actor: Actor) -> tuple[bytes, ActorConfig]:
    """The actor as (safetensors bytes, config); `actor_from_safetensors` inverts it."""
    return save_safetensors(dict(actor.tensors), metadata={"kind": ACTOR_KIND}), actor.config


def actor_from_safetensors(
    data: bytes, config: ActorConfig | dict[str, Any]
) -> Actor | ActorMixture:
    """The policy of a stored file: an actor, or a mixture of actors (`MIXTURE_KIND`)."""
    if isinstance(config, dict) and config.get("kind") == MIXTURE_KIND:
        return mixture_from_safetensors(data, config)
    if isinstance(config, dict):
        config = ActorConfig.from_json(config)
    return Actor(config, load_safetensors(data))


@dataclass
class ActorMixture:
    """A policy acting with the weighted mean of its members' deterministic actions,
    clipped to the action box: sum_k w_k pi_k(s). Between two collectors trained on
    neighbouring variants it is a policy for the variant between them; at a one-hot w it
    is the member itself. `policies` names the members (policy ids) where known."""

    members: Sequence[Any]  # anything with act(observations (N, obs)) -> (N, act)
    weights: Sequence[float]
    low: np.ndarray
    high: np.ndarray
    policies: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        if not self.members or len(self.members) != len(self.weights):
            raise ValueError("mixture: one weight per member policy, at least one member")
        if min(self.weights) < 0 or not np.isclose(sum(self.weights), 1.0):
            raise ValueError(f"mixture: weights must be >= 0 and sum to 1, got {self.weights}")

    def act(self, observations: np.ndarray) -> np.ndarray:
        observations = np.asarray(observations, dtype=np.float64)
        total = sum(
            w * np.asarray(m.act(observations), dtype=np.float64)
            for m, w in zip(self.members, self.weights, strict=True)
        )
        action: np.ndarray = np.clip(total, self.low, self.high)
        return action


def mixture_to_safetensors(
    members: Sequence[Actor], weights: Sequence[float]
) -> tuple[bytes, dict[str, Any]]:
    """A stored mixture of actors: member k's tensors under `m<k>.`, the architecture
    {"kind": MIXTURE_KIND, "weights", "members": [each member's ActorConfig JSON]}."""
    tensors = {f"m{k}.{name}": t for k, m in enumerate(members) for name, t in m.tensors.items()}
    floats = [float(w) for w in weights]
    config = {
        "kind": MIXTURE_KIND,
        "weights": floats,
        "members": [m.config.to_json() for m in members],
    }
    bounds = members[0].config
    ActorMixture(  # checks the weights
        list(members), floats, np.asarray(bounds.action_low), np.asarray(bounds.action_high)
    )
    return save_safetensors(tensors, metadata={"kind": MIXTURE_KIND}), config


def mixture_from_safetensors(data: bytes, config: dict[str, Any]) -> ActorMixture:
    tensors = load_safetensors(data)
    members = []
    for k, member in enumerate(config["members"]):
        prefix = f"m{k}."
        own = {n[len(prefix) :]: t for n, t in tensors.items() if n.startswith(prefix)}
        members.append(Actor(ActorConfig.from_json(member), own))
    first = members[0].config
    return ActorMixture(
        members,
        [float(w) for w in config["weights"]],
        np.asarray(first.action_low, dtype=np.float64),
        np.asarray(first.action_high, dtype=np.float64),
    )


def box_bounds(space: Any) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(low, high) of a Box action space as tuples of floats (for ActorConfig)."""
    return _floats(space.low), _floats(space.high)


def _floats(values: Sequence[float] | np.ndarray) -> tuple[float, ...]:
    return tuple(float(v) for v in np.asarray(values).ravel())


def _check_tensors(config: ActorConfig, tensors: dict[str, np.ndarray]) -> None:
    expected = config.layer_shapes()
    if set(tensors) != set(expected):
        missing = sorted(set(expected) - set(tensors))
        extra = sorted(set(tensors) - set(expected))
        raise ValueError(
            f"weights: tensors do not match the config (missing {missing}, unexpected {extra})"
        )
    for name, shape in expected.items():
        if tuple(tensors[name].shape) != shape:
            raise ValueError(
                f"weights: {name} has shape {tuple(tensors[name].shape)}, expected {shape}"
            )
