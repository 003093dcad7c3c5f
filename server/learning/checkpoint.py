"""Model <-> safetensors bytes + a JSON config. Pure functions; no pickle anywhere.

Tensor names are "<module>.<state-dict key>" for env_encoder, policy_encoder,
policy_decoder and value, plus "env_centroids" and "policy_centroids" (and, from models
trained with them, "policy_states" and "policy_states_mask"). The JSON config
carries the architecture (spec), the train config, the return normaliser, the id lists,
metrics (NaN written as null) and info.

For clients: the policy decoder alone (`decoder_to_safetensors`, rebuilt by
shared/decoder.py) and a neural value alone (`value_to_safetensors`, rebuilt by
shared/value.py).
"""

from __future__ import annotations

import math
from typing import Any, cast

import safetensors.torch
from torch import nn

from server.learning.model import ModelSpec, TrainedModel, build_inference_modules
from server.learning.presets import TrainConfig
from server.learning.value import QuadraticValue, ReturnNormaliser, value_heads

MODEL_FORMAT = "pandr-model"
DECODER_FORMAT = "pandr-policy-decoder"
VALUE_FORMAT = "pandr-value"
FORMAT_VERSION = 1
CENTROIDS = ("env_centroids", "policy_centroids")
POLICY_STATES = ("policy_states", "policy_states_mask")  # optional: older checkpoints lack them


def _json_number(value: float) -> float | None:
    return None if isinstance(value, float) and not math.isfinite(value) else value


def model_to_safetensors(model: TrainedModel) -> tuple[bytes, dict[str, Any]]:
    tensors = {
        f"{name}.{key}": tensor.detach().contiguous().clone()
        for name, module in model.modules().items()
        for key, tensor in module.state_dict().items()
    }
    for name in CENTROIDS + POLICY_STATES:
        tensor = getattr(model, name)
        if tensor is not None:
            tensors[name] = tensor.detach().contiguous().clone()
    config = {
        "format": MODEL_FORMAT,
        "version": FORMAT_VERSION,
        "algorithm": model.algorithm,
        "spec": model.spec.to_json(),
        "train_config": model.config.to_json(),
        "normaliser": model.normaliser.to_json(),
        "variant_ids": list(model.variant_ids),
        "policy_ids": list(model.policy_ids),
        "metrics": {key: _json_number(value) for key, value in model.metrics.items()},
        "info": model.info,
    }
    return safetensors.torch.save(tensors), config


def model_from_safetensors(blob: bytes, config: dict[str, Any]) -> TrainedModel:
    if config.get("format") != MODEL_FORMAT or config.get("version") != FORMAT_VERSION:
        raise ValueError(
            f"checkpoint: expected format {MODEL_FORMAT!r} version {FORMAT_VERSION}, got "
            f"{config.get('format')!r} version {config.get('version')!r}"
        )
    tensors = safetensors.torch.load(blob)
    spec = ModelSpec.from_json(config["spec"])
    modules = build_inference_modules(spec)
    for name, module in modules.items():
        prefix = f"{name}."
        state = {k[len(prefix) :]: v for k, v in tensors.items() if k.startswith(prefix)}
        cast(nn.Module, module).load_state_dict(state, strict=True)  # a TypedDict's values
    metrics = {
        key: float("nan") if value is None else float(value)
        for key, value in config.get("metrics", {}).items()
    }
    return TrainedModel(
        algorithm=config["algorithm"],
        config=TrainConfig.from_json(config["train_config"]),
        spec=spec,
        normaliser=ReturnNormaliser(**config["normaliser"]),
        variant_ids=[int(v) for v in config["variant_ids"]],
        policy_ids=[int(v) for v in config["policy_ids"]],
        env_centroids=tensors["env_centroids"],
        policy_centroids=tensors["policy_centroids"],
        policy_states=tensors.get("policy_states"),
        policy_states_mask=tensors.get("policy_states_mask"),
        metrics=metrics,
        info=dict(config.get("info", {})),
        **modules,
    ).eval()


def decoder_to_safetensors(model: TrainedModel) -> tuple[bytes, dict[str, Any]]:
    """The policy decoder alone, for clients: state dict keys as documented in
    encoders.PolicyDecoder, config = its constructor arguments plus format fields."""
    state = {
        k: v.detach().contiguous().clone() for k, v in model.policy_decoder.state_dict().items()
    }
    config = {
        "format": DECODER_FORMAT,
        "version": FORMAT_VERSION,
        **model.policy_decoder.config,
        "activation": "relu",
        "output": "tanh_bounded",
    }
    return safetensors.torch.save(state), config


def value_to_safetensors(model: TrainedModel) -> tuple[bytes, dict[str, Any]]:
    """The neural value alone, for clients: a ValueEnsemble's state dict as it is
    (`heads.{e}.obs_mean`, `heads.{e}.obs_std`, `heads.{e}.net.{i}.weight/bias`, i = 0, 2,
    4 in torch's Linear layout), a single NeuralValue as head 0. The config holds the
    dimensions, the hidden widths, the head count and the return normaliser's range (the
    heads predict normalised returns). A quadratic value (PDVF) has no such export."""
    if isinstance(model.value, QuadraticValue):
        raise ValueError(
            "value: the value is quadratic (PDVF's z_pi^T A(s, z_e) z_pi) and "
            "has no numpy export; only neural values (pandr, pandr-c) can switch"
        )
    heads = value_heads(model.value)
    tensors = {
        f"heads.{e}.{key}": tensor.detach().contiguous().clone()
        for e, head in enumerate(heads)
        for key, tensor in head.state_dict().items()
    }
    linears = [layer for layer in heads[0].net if isinstance(layer, nn.Linear)]
    config = {
        "format": VALUE_FORMAT,
        "version": FORMAT_VERSION,
        "obs_dim": model.value.obs_dim,
        "env_dim": model.value.env_dim,
        "policy_dim": model.value.policy_dim,
        "hidden": [layer.out_features for layer in linears[:-1]],
        "heads": len(heads),
        "activation": "relu",
        "return_low": model.normaliser.low,
        "return_high": model.normaliser.high,
    }
    return safetensors.torch.save(tensors), config
