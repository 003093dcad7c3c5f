"""The policy decoder phi_pi^dec(s, z_pi) rebuilt on the client from safetensors, in numpy.

Mirrors server.learning.encoders.PolicyDecoder: input cat[(s - obs_mean) / obs_std, z],
a ReLU MLP (`net.0`, `net.2`, ... in torch's Linear layout), output
low + (tanh(out) + 1) * (high - low) / 2. The file `GET /models/{id}/decoder` serves is
safetensors with the JSON config under the header key `pandr_decoder_config`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

import numpy as np
from safetensors.numpy import load as load_safetensors

DECODER_FORMAT = "pandr-policy-decoder"
DECODER_CONFIG_KEY = "pandr_decoder_config"


@dataclass(frozen=True, kw_only=True)
class DecoderConfig:
    obs_dim: int
    act_dim: int
    z_dim: int
    hidden: tuple[int, ...]
    action_low: tuple[float, ...]
    action_high: tuple[float, ...]

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> DecoderConfig:
        if data.get("format") != DECODER_FORMAT:
            raise ValueError(f"format: expected {DECODER_FORMAT!r}, got {data.get('format')!r}")
        if data.get("activation", "relu") != "relu" or data.get("output") != "tanh_bounded":
            raise ValueError("decoder: only ReLU networks with tanh-bounded output are known")
        return cls(
            obs_dim=int(data["obs_dim"]),
            act_dim=int(data["act_dim"]),
            z_dim=int(data["z_dim"]),
            hidden=tuple(int(h) for h in data["hidden"]),
            action_low=tuple(float(v) for v in data["action_low"]),
            action_high=tuple(float(v) for v in data["action_high"]),
        )


class DecodedPolicy:
    """Acts with phi_pi^dec for one fixed z_pi: `act(observations)` batched or single."""

    def __init__(
        self, config: DecoderConfig, tensors: dict[str, np.ndarray], z_pi: np.ndarray
    ) -> None:
        z = np.asarray(z_pi, dtype=np.float64).ravel()
        if z.shape != (config.z_dim,):
            raise ValueError(f"z_pi: expected {config.z_dim} numbers, got {z.shape[0]}")
        self.config = config
        self._mean = tensors["obs_mean"].astype(np.float64)
        self._std = tensors["obs_std"].astype(np.float64)
        count = len(config.hidden) + 1
        self._layers = [
            (
                tensors[f"net.{2 * i}.weight"].astype(np.float64).T,
                tensors[f"net.{2 * i}.bias"].astype(np.float64),
            )
            for i in range(count)
        ]
        # z_pi is fixed per policy: fold its part of the first layer into that layer's bias.
        first_w, first_b = self._layers[0]
        self._layers[0] = (first_w[: config.obs_dim], first_b + z @ first_w[config.obs_dim :])
        low = np.asarray(config.action_low)
        high = np.asarray(config.action_high)
        self._mid, self._half = (high + low) / 2, (high - low) / 2

    def act(self, observations: np.ndarray) -> np.ndarray:
        h = (np.asarray(observations, dtype=np.float64) - self._mean) / self._std
        for weight_t, bias in self._layers[:-1]:
            h = np.maximum(h @ weight_t + bias, 0.0)
        weight_t, bias = self._layers[-1]
        action: np.ndarray = self._mid + np.tanh(h @ weight_t + bias) * self._half
        return action


@dataclass
class Decoder:
    """A downloaded decoder: config and tensors; `policy(z_pi)` fixes an embedding."""

    config: DecoderConfig
    tensors: dict[str, np.ndarray]

    @classmethod
    def from_bytes(cls, data: bytes) -> Decoder:
        config = DecoderConfig.from_json(header_config(data, DECODER_CONFIG_KEY, "decoder"))
        return cls(config, load_safetensors(data))

    def policy(self, z_pi: np.ndarray) -> DecodedPolicy:
        return DecodedPolicy(self.config, self.tensors, z_pi)


def header_metadata(data: bytes, what: str) -> dict[str, str]:
    """The `__metadata__` of a safetensors file's JSON header (8-byte length, then JSON);
    errors name the file as `what` (shared/value.py reads its files with it too)."""
    if len(data) < 8:
        raise ValueError(f"{what}: truncated safetensors file")
    size = int.from_bytes(data[:8], "little")
    if size > len(data) - 8:
        raise ValueError(f"{what}: truncated safetensors header")
    return json.loads(data[8 : 8 + size]).get("__metadata__", {}) or {}


def header_config(data: bytes, key: str, what: str) -> dict[str, Any]:
    """The JSON config a pandr file keeps in its safetensors metadata under `key`."""
    header = header_metadata(data, what)
    if key not in header:
        raise ValueError(f"{what}: the file has no {key!r} metadata")
    config: dict[str, Any] = json.loads(header[key])
    return config
