from __future__ import annotations

import json

import numpy as np
import pytest
import safetensors.torch
import torch

from server.learning.checkpoint import (
    decoder_to_safetensors,
    model_from_safetensors,
    model_to_safetensors,
)
from server.learning.encoders import PolicyDecoder
from server.learning.inference import adapt, encode_context
from server.learning.presets import make_config
from server.learning.trainer import train

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module", params=["pandr", "pdvf"])
def trained(request, tiny_data):
    return train(tiny_data, request.param, make_config("smoke", {"segment_length": 20}), seed=0)


def test_round_trip_gives_identical_outputs(trained, tiny_data):
    blob, config = model_to_safetensors(trained)
    restored = model_from_safetensors(blob, json.loads(json.dumps(config)))
    obs, act = tiny_data.observations[:21], tiny_data.actions[:20]
    z_e = encode_context(trained, obs[:-1], act, obs[1:])
    assert np.array_equal(encode_context(restored, obs[:-1], act, obs[1:]), z_e)
    states = tiny_data.initial_states()[:3]
    first = adapt(trained, z_e, states, steps=20, starts=4, record_every=5, seed=1)
    second = adapt(restored, z_e, states, steps=20, starts=4, record_every=5, seed=1)
    assert first == second
    assert restored.metrics == trained.metrics
    assert torch.equal(restored.env_centroids, trained.env_centroids)
    assert restored.config == trained.config and restored.normaliser == trained.normaliser


def test_checkpoint_is_plain_safetensors(trained):
    blob, config = model_to_safetensors(trained)
    tensors = safetensors.torch.load(blob)
    assert "policy_decoder.net.0.weight" in tensors and "env_centroids" in tensors
    assert config["format"] == "pandr-model" and config["algorithm"] == trained.algorithm
    with pytest.raises(ValueError, match="format"):
        model_from_safetensors(blob, {**config, "format": "other"})


def test_decoder_rebuilds_from_its_config(trained, tiny_data):
    blob, config = decoder_to_safetensors(trained)
    decoder = PolicyDecoder.from_config(config)
    decoder.load_state_dict(safetensors.torch.load(blob), strict=True)
    states = torch.from_numpy(tiny_data.initial_states()[:5])
    z = trained.policy_centroids[:1]
    with torch.no_grad():
        assert torch.equal(decoder(states, z), trained.policy_decoder(states, z))
    assert set(safetensors.torch.load(blob)) == {
        "obs_mean", "obs_std", "net.0.weight", "net.0.bias", "net.2.weight", "net.2.bias",
        "net.4.weight", "net.4.bias",
    }  # fmt: skip
