"""The value function rebuilt in numpy from its safetensors file predicts what torch's
NeuralValue / ValueEnsemble predicts, head by head."""

from __future__ import annotations

import json

import numpy as np
import pytest
import safetensors.torch
import torch

from server.learning.algorithms import get_algorithm
from server.learning.checkpoint import value_to_safetensors
from server.learning.model import ModelSpec, TrainedModel, build_inference_modules
from server.learning.presets import make_config
from server.learning.value import ReturnNormaliser, ValueEnsemble
from shared.decoder import Decoder
from shared.value import VALUE_CONFIG_KEY, VALUE_FORMAT, ValueConfig, ValueFunction, beats

OBS, ACT = 5, 2


def random_model(algorithm: str, seed: int = 0) -> TrainedModel:
    """A model of `algorithm`'s architecture with random weights and input statistics."""
    torch.manual_seed(seed)
    config = make_config("smoke", {"value_heads": 3})
    spec = ModelSpec.build(get_algorithm(algorithm), config, OBS, ACT, (-1.0,) * ACT, (1.0,) * ACT)
    modules = build_inference_modules(spec)
    with torch.no_grad():
        for name, buffer in modules["value"].named_buffers():
            buffer.copy_(
                torch.randn_like(buffer)
                if name.endswith("obs_mean")
                else torch.rand_like(buffer) + 0.5
            )
        for parameter in modules["value"].parameters():
            parameter.normal_(0.0, 0.3)
    return TrainedModel(
        algorithm=algorithm,
        config=config,
        spec=spec,
        normaliser=ReturnNormaliser(-2.0, 7.5),
        variant_ids=[0, 1],
        policy_ids=[3, 4, 5],
        env_centroids=torch.randn(2, spec.env_dim),
        policy_centroids=torch.randn(3, spec.policy_dim),
        **modules,
    ).eval()


def value_file(model: TrainedModel) -> bytes:
    """What `GET /models/{id}/value` serves: the tensors, the config in the metadata."""
    blob, config = value_to_safetensors(model)
    return safetensors.torch.save(
        safetensors.torch.load(blob), metadata={VALUE_CONFIG_KEY: json.dumps(config)}
    )


def torch_heads(
    model: TrainedModel, states: np.ndarray, z_e: np.ndarray, z_pi: np.ndarray
) -> np.ndarray:
    """(E, N, K) from torch, one (state, candidate) pair per row."""
    count, candidates = states.shape[0], z_pi.shape[0]
    s = torch.from_numpy(np.repeat(states, candidates, axis=0)).float()
    z = torch.from_numpy(np.tile(z_pi, (count, 1))).float()
    env = torch.from_numpy(z_e).float().expand(s.shape[0], -1)
    with torch.no_grad():
        if isinstance(model.value, ValueEnsemble):
            values = model.value.forward_heads(s, env, z)
        else:
            values = model.value(s, env, z)[None]
    return values.numpy().reshape(-1, count, candidates)


@pytest.mark.parametrize(("algorithm", "heads"), [("pandr", 1), ("pandr-c", 3)])
def test_numpy_heads_equal_torch(algorithm: str, heads: int) -> None:
    model = random_model(algorithm)
    value = ValueFunction.from_bytes(value_file(model))
    rng = np.random.default_rng(1)
    states = rng.normal(size=(7, OBS)).astype(np.float32)
    z_e = rng.normal(size=model.spec.env_dim).astype(np.float32)
    z_pi = rng.normal(size=(4, model.spec.policy_dim)).astype(np.float32)
    predicted = value.heads(states, z_e, z_pi)
    assert predicted.shape == (heads, 7, 4)
    expected = torch_heads(model, states, z_e, z_pi)
    np.testing.assert_allclose(predicted, expected, atol=1e-5, rtol=1e-5)
    assert np.std(expected) > 0.1  # random weights: the comparison is not of constants
    if isinstance(model.value, ValueEnsemble):
        with torch.no_grad():  # forward is the heads' mean
            mean = model.value(
                torch.from_numpy(states),
                torch.from_numpy(z_e).expand(7, -1),
                torch.from_numpy(z_pi[:1]).expand(7, -1),
            ).numpy()
        np.testing.assert_allclose(value.bound(states, z_e, z_pi)[:, 0], mean, atol=1e-5)
    # one state and one candidate as plain vectors
    np.testing.assert_allclose(value.heads(states[2], z_e, z_pi[1]), predicted[:, 2:3, 1:2])


def test_bound_is_the_mean_less_kappa_population_stds() -> None:
    value = ValueFunction.from_bytes(value_file(random_model("pandr-c", seed=2)))
    rng = np.random.default_rng(3)
    states, z_e = rng.normal(size=(3, OBS)), rng.normal(size=value.config.env_dim)
    z_pi = rng.normal(size=(5, value.config.policy_dim))
    heads = value.heads(states, z_e, z_pi)
    np.testing.assert_allclose(value.bound(states, z_e, z_pi), heads.mean(axis=0))
    np.testing.assert_allclose(
        value.bound(states, z_e, z_pi, kappa=2.0),
        heads.mean(axis=0) - 2.0 * heads.std(axis=0, ddof=0),
    )
    assert np.all(value.bound(states, z_e, z_pi, 2.0) < value.bound(states, z_e, z_pi))


def test_the_file_is_documented_safetensors() -> None:
    model = random_model("pandr-c")
    blob, config = value_to_safetensors(model)
    assert config == {
        "format": VALUE_FORMAT,
        "version": 1,
        "obs_dim": OBS,
        "env_dim": model.spec.env_dim,
        "policy_dim": model.spec.policy_dim,
        "hidden": [model.spec.value_hidden] * 2,
        "heads": 3,
        "activation": "relu",
        "return_low": -2.0,
        "return_high": 7.5,
    }
    assert set(safetensors.torch.load(blob)) == {
        f"heads.{e}.{name}"
        for e in range(3)
        for name in (
            "obs_mean",
            "obs_std",
            "net.0.weight",
            "net.0.bias",
            "net.2.weight",
            "net.2.bias",
            "net.4.weight",
            "net.4.bias",
        )
    }
    value = ValueFunction.from_bytes(value_file(model))
    assert value.config == ValueConfig(
        heads=3,
        obs_dim=OBS,
        env_dim=model.spec.env_dim,
        policy_dim=model.spec.policy_dim,
        hidden=(model.spec.value_hidden,) * 2,
        return_low=-2.0,
        return_high=7.5,
    )
    single = value_to_safetensors(random_model("pandr"))
    assert single[1]["heads"] == 1 and "heads.0.net.4.bias" in safetensors.torch.load(single[0])


def test_a_quadratic_value_has_no_export() -> None:
    with pytest.raises(ValueError, match="quadratic.*no numpy export"):
        value_to_safetensors(random_model("pdvf"))


def test_bad_files_and_inputs_are_refused() -> None:
    model = random_model("pandr")
    data = value_file(model)
    blob, config = value_to_safetensors(model)
    with pytest.raises(ValueError, match="pandr_value_config"):
        ValueFunction.from_bytes(blob)
    with pytest.raises(ValueError, match="value: truncated"):
        ValueFunction.from_bytes(data[:4])
    with pytest.raises(ValueError, match="format"):
        ValueConfig.from_json({**config, "format": "pandr-policy-decoder"})
    with pytest.raises(ValueError, match="activation"):
        ValueConfig.from_json({**config, "activation": "tanh"})
    tensors = safetensors.torch.load(blob)
    with pytest.raises(ValueError, match="no tensor 'heads.1.obs_mean'"):
        ValueFunction(
            ValueConfig.from_json({**config, "heads": 2}),
            {k: v.numpy() for k, v in tensors.items()},
        )
    with pytest.raises(ValueError, match="heads.0.net.0.weight has shape"):
        ValueFunction(
            ValueConfig.from_json({**config, "env_dim": config["env_dim"] + 1}),
            {k: v.numpy() for k, v in tensors.items()},
        )
    with pytest.raises(ValueError, match="decoder"):
        Decoder.from_bytes(data)  # a value file is no decoder file
    value = ValueFunction.from_bytes(data)
    with pytest.raises(ValueError, match="z_e"):
        value.heads(np.zeros((2, OBS)), np.zeros(3), np.zeros((1, config["policy_dim"])))
    with pytest.raises(ValueError, match="states"):
        value.heads(
            np.zeros((2, OBS + 1)), np.zeros(config["env_dim"]), np.zeros((1, config["policy_dim"]))
        )


def test_a_gain_counts_only_above_float_noise() -> None:
    assert not beats(0.8, 0.8)
    assert not beats(0.8 + 1e-9, 0.8)  # the same embedding valued on two paths
    assert beats(0.8 + 1e-4, 0.8)
    assert not beats(120.0 + 1e-5, 120.0) and beats(120.01, 120.0)  # relative to the scale
    assert not beats(0.5, 0.8)
