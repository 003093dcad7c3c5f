"""The value function V(s, z_e, z_pi) rebuilt on the client from safetensors, in numpy.

Mirrors server.learning.value.NeuralValue, one or more heads (a pandr-c ValueEnsemble):
each head's input is cat[(s - obs_mean) / obs_std, z_e, z_pi], a ReLU MLP
(`heads.{e}.net.0`, `heads.{e}.net.2`, ... in torch's Linear layout) with a linear output,
the head's prediction of the return normalised to [0, 1] on the training range
[return_low, return_high]. The file `GET /models/{id}/value` serves is safetensors with
the JSON config under the header key `pandr_value_config`; models with a quadratic value
(pdvf) have none.

A switching client (generalised policy improvement) scores a few collectors' embeddings
z_pi (the `policies` rows of `/adapt`) at every state and acts with the best one's own
policy: `ValueFunction.bound(states, z_e, z_pi)` once per env step.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import pairwise
from typing import Any

import numpy as np
from safetensors.numpy import load as load_safetensors

from shared.decoder import header_config

VALUE_FORMAT = "pandr-value"
VALUE_CONFIG_KEY = "pandr_value_config"
# Relative margin under which a predicted gain is float noise: one embedding valued on two
# paths (the ascent's trajectory, the collectors' scores) can differ in the last digits.
GAIN_TOLERANCE = 1e-6


def beats(bound: float, ranked_value: float) -> bool:
    """The fallback rule's test: does an answer's lower bound beat the V-ranked collector's
    predicted value by more than float noise? (Else the collector's own policy acts.)"""
    return bound > ranked_value + GAIN_TOLERANCE * max(1.0, abs(ranked_value))


@dataclass(frozen=True, kw_only=True)
class ValueConfig:
    """`heads` networks V(s, z_e, z_pi) over obs_dim + env_dim + policy_dim inputs, each
    predicting the return normalised to [0, 1] on the training range [return_low, return_high]."""

    heads: int
    obs_dim: int
    env_dim: int
    policy_dim: int
    hidden: tuple[int, ...]
    return_low: float
    return_high: float

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> ValueConfig:
        if data.get("format") != VALUE_FORMAT:
            raise ValueError(f"format: expected {VALUE_FORMAT!r}, got {data.get('format')!r}")
        if data.get("activation", "relu") != "relu":
            raise ValueError(
                f"activation: only ReLU value networks are known, got {data.get('activation')!r}"
            )
        return cls(
            heads=int(data["heads"]),
            obs_dim=int(data["obs_dim"]),
            env_dim=int(data["env_dim"]),
            policy_dim=int(data["policy_dim"]),
            hidden=tuple(int(h) for h in data["hidden"]),
            return_low=float(data["return_low"]),
            return_high=float(data["return_high"]),
        )

    def __post_init__(self) -> None:
        if self.heads < 1:
            raise ValueError(f"heads: a value needs at least 1 head, got {self.heads}")
        if not self.hidden:
            raise ValueError("hidden: a value network has at least one hidden layer")

    def head_shapes(self) -> dict[str, tuple[int, ...]]:
        """Every tensor of one head (names without the `heads.{e}.` prefix) and its shape."""
        shapes: dict[str, tuple[int, ...]] = {
            "obs_mean": (self.obs_dim,),
            "obs_std": (self.obs_dim,),
        }
        widths = [self.obs_dim + self.env_dim + self.policy_dim, *self.hidden, 1]
        for i, (width_in, width_out) in enumerate(pairwise(widths)):
            shapes[f"net.{2 * i}.weight"] = (width_out, width_in)
            shapes[f"net.{2 * i}.bias"] = (width_out,)
        return shapes


class ValueFunction:
    """Every head's V(s, z_e, z_pi) for N states and K candidate embeddings at once.

    The first layer is split by input: its [s, z_e] part is computed once per state and
    its z_pi part once per candidate, then added for the (N, K) pairs; the heads share
    each matrix product (weights stacked over heads).
    """

    def __init__(self, config: ValueConfig, tensors: dict[str, np.ndarray]) -> None:
        expected = {
            f"heads.{e}.{name}": shape
            for e in range(config.heads)
            for name, shape in config.head_shapes().items()
        }
        for name, shape in expected.items():
            if name not in tensors:
                raise ValueError(f"value: the file has no tensor {name!r}")
            if tuple(tensors[name].shape) != shape:
                raise ValueError(
                    f"value: {name} has shape {tuple(tensors[name].shape)}, expected {shape}"
                )
        self.config = config

        def stacked(name: str, transpose: bool = False) -> np.ndarray:
            array = np.stack([tensors[f"heads.{e}.{name}"] for e in range(config.heads)])
            # (E, in, out), contiguous: x @ W.T for every head in one stacked matmul
            return np.ascontiguousarray(
                array.transpose(0, 2, 1) if transpose else array, dtype=np.float64
            )

        self._mean = stacked("obs_mean")[:, None, :]  # (E, 1, obs)
        self._std = stacked("obs_std")[:, None, :]
        first = stacked("net.0.weight", transpose=True)  # (E, obs + env + policy, H0)
        obs, env = config.obs_dim, config.env_dim
        self._first_state = np.ascontiguousarray(first[:, :obs])
        self._first_env = np.ascontiguousarray(first[:, obs : obs + env])
        self._first_policy = np.ascontiguousarray(first[:, obs + env :])
        self._first_bias = stacked("net.0.bias")[:, None, :]  # (E, 1, H0)
        self._layers = [
            (
                stacked(f"net.{2 * i}.weight", transpose=True),
                stacked(f"net.{2 * i}.bias")[:, None, :],
            )
            for i in range(1, len(config.hidden) + 1)
        ]

    @classmethod
    def from_bytes(cls, data: bytes) -> ValueFunction:
        config = ValueConfig.from_json(header_config(data, VALUE_CONFIG_KEY, "value"))
        return cls(config, load_safetensors(data))

    def heads(self, states: np.ndarray, z_e: np.ndarray, z_pi: np.ndarray) -> np.ndarray:
        """states (N, obs), z_e (env_dim,), z_pi (K, policy_dim) -> (E, N, K): each head's
        prediction in normalised units. One state (obs,) or one z_pi (policy_dim,) counts
        as N = 1 or K = 1."""
        config = self.config
        s = _rows(states, config.obs_dim, "states")
        z = _rows(z_pi, config.policy_dim, "z_pi")
        env = np.asarray(z_e, dtype=np.float64).ravel()
        if env.shape != (config.env_dim,):
            raise ValueError(f"z_e: expected {config.env_dim} numbers, got {env.shape[0]}")
        context = ((s[None] - self._mean) / self._std) @ self._first_state  # (E, N, H0)
        context += (env @ self._first_env)[:, None, :] + self._first_bias
        policy = z @ self._first_policy  # (E, K, H0)
        h = np.maximum(context[:, :, None, :] + policy[:, None, :, :], 0.0)
        heads, count, candidates = h.shape[0], s.shape[0], z.shape[0]
        h = h.reshape(heads, count * candidates, -1)
        for weight_t, bias in self._layers[:-1]:
            h = np.maximum(h @ weight_t + bias, 0.0)
        weight_t, bias = self._layers[-1]
        values: np.ndarray = (h @ weight_t + bias).reshape(heads, count, candidates)
        return values

    def bound(
        self, states: np.ndarray, z_e: np.ndarray, z_pi: np.ndarray, kappa: float = 0.0
    ) -> np.ndarray:
        """(N, K): the heads' mean - kappa * their population std, in normalised units
        (one head: its prediction, whatever kappa)."""
        values = self.heads(states, z_e, z_pi)
        bound: np.ndarray = values.mean(axis=0) - kappa * values.std(axis=0)
        return bound


def _rows(array: np.ndarray, columns: int, field: str) -> np.ndarray:
    rows = np.atleast_2d(np.asarray(array, dtype=np.float64))
    if rows.ndim != 2 or rows.shape[1] != columns:
        raise ValueError(f"{field}: expected shape (n, {columns}), got {rows.shape}")
    return rows
