"""pandr-ce: one model of several pandr-c models that differ only by their seed."""

from __future__ import annotations

import json

import numpy as np
import pytest
import safetensors.numpy
import torch

from server.learning.checkpoint import (
    model_from_safetensors,
    model_to_safetensors,
    value_to_safetensors,
)
from server.learning.inference import adapt, decode_actions, encode_context, predict_value
from server.learning.members import combine_members, member_seed
from server.learning.presets import make_config
from server.learning.trainer import train
from server.learning.value import ValueEnsemble
from shared.value import ValueConfig, ValueFunction
from tests.server.learning.budgets import SHORT

pytestmark = pytest.mark.slow

MEMBERS = 3
# the members differ however short they train: each from its own seed
OVERRIDES = {**SHORT, "value_heads": 2, "model_members": MEMBERS}


@pytest.fixture(scope="module")
def reports(tiny_data):
    events: list[dict] = []
    model = train(tiny_data, "pandr-ce", make_config("smoke", OVERRIDES), 4, events.append)
    return model, events


@pytest.fixture(scope="module")
def combined(reports):
    return reports[0]


@pytest.fixture(scope="module")
def members(tiny_data):
    """The members trained on their own, as plain pandr-c models of the members' seeds."""
    config = make_config("smoke", OVERRIDES)
    return [train(tiny_data, "pandr-c", config, member_seed(4, m)) for m in range(MEMBERS)]


def _context(data):
    obs, act = data.observations[:31], data.actions[:30]
    return obs[:-1], act, obs[1:]


def test_member_seeds_are_distinct_across_job_seeds():
    seeds = {member_seed(seed, m) for seed in range(10) for m in range(8)}
    assert len(seeds) == 80
    assert member_seed(7, 0) == 7  # member 0 is the plain model of the job's seed


def test_the_combined_model_holds_the_members_side_by_side(combined, members):
    assert combined.algorithm == "pandr-ce" and combined.spec.members == MEMBERS
    d_e, d_pi = members[0].spec.env_dim, members[0].spec.policy_dim
    assert (combined.spec.env_dim, combined.spec.policy_dim) == (MEMBERS * d_e, MEMBERS * d_pi)
    assert isinstance(combined.value, ValueEnsemble) and len(combined.value.heads) == MEMBERS * 2
    for m, member in enumerate(members):
        own = member.env_encoder.state_dict()
        stacked = combined.env_encoder.members[m].state_dict()
        assert all(torch.equal(own[key], stacked[key]) for key in own)
    expected = torch.cat([m.policy_centroids for m in members], dim=1)
    assert torch.equal(combined.policy_centroids, expected)
    assert combined.info["member_seeds"] == [member_seed(4, m) for m in range(MEMBERS)]


def test_embeddings_are_the_members_concatenated(combined, members, tiny_data):
    z_e = encode_context(combined, *_context(tiny_data))
    parts = [encode_context(m, *_context(tiny_data)) for m in members]
    assert np.allclose(z_e, np.concatenate(parts), atol=1e-6)
    # each member's part on its own unit sphere (contrastive_unit_env in the smoke preset)
    assert np.allclose(np.linalg.norm(z_e.reshape(MEMBERS, -1), axis=1), 1.0, atol=1e-5)


def test_value_is_the_mean_of_the_members_predictions(combined, members, tiny_data):
    states = tiny_data.initial_states()[:4]
    z_e = [encode_context(m, *_context(tiny_data)) for m in members]
    z_pi = [m.policy_centroids.numpy() for m in members]
    own = np.stack([predict_value(m, z_e[i], z_pi[i], states) for i, m in enumerate(members)])
    joint = predict_value(combined, np.concatenate(z_e), np.concatenate(z_pi, axis=1), states)
    assert np.allclose(joint, own.mean(axis=0), rtol=1e-4, atol=1e-4)
    # different members disagree: the combined heads' spread is not one member's
    assert not np.allclose(own[0], own[1], atol=1e-3)


def test_decoder_is_the_tanh_of_the_members_mean_pre_activation(combined, members, tiny_data):
    states = torch.from_numpy(tiny_data.initial_states()[:6])
    z_pi = [m.policy_centroids[1:2] for m in members]
    pre = []
    for member, z in zip(members, z_pi, strict=True):
        decoder = member.policy_decoder
        x = torch.cat([(states - decoder.obs_mean) / decoder.obs_std, z.expand(6, -1)], dim=-1)
        pre.append(decoder.net(x))
    first = members[0].policy_decoder
    expected = first.action_mid + first.action_half * torch.tanh(torch.stack(pre).mean(dim=0))
    actions = decode_actions(combined, states.numpy(), torch.cat(z_pi, dim=1).numpy())
    assert np.allclose(actions, expected.numpy(), atol=1e-5)


def test_round_trip_and_the_clients_numpy_value(combined, tiny_data):
    blob, config = model_to_safetensors(combined)
    restored = model_from_safetensors(blob, json.loads(json.dumps(config)))
    z_e = encode_context(combined, *_context(tiny_data))
    assert np.array_equal(encode_context(restored, *_context(tiny_data)), z_e)
    states = tiny_data.initial_states()[:3]
    first = adapt(combined, z_e, states, steps=10, starts=3, seed=1, act="mixture", pool=2)
    assert adapt(restored, z_e, states, steps=10, starts=3, seed=1, act="mixture", pool=2) == first
    value_blob, value_config = value_to_safetensors(restored)
    numpy_value = ValueFunction(
        ValueConfig.from_json(json.loads(json.dumps(value_config))),
        safetensors.numpy.load(value_blob),
    )
    z_pi = restored.policy_centroids.numpy()
    with torch.no_grad():
        heads = restored.value.forward_heads(
            torch.from_numpy(states).repeat_interleave(len(z_pi), 0),
            torch.from_numpy(z_e).expand(len(states) * len(z_pi), -1),
            torch.from_numpy(z_pi).repeat(len(states), 1),
        )
    expected = heads.numpy().reshape(len(heads), len(states), len(z_pi))
    assert np.allclose(numpy_value.heads(states, z_e, z_pi), expected, atol=1e-5)


def test_decoded_ascent_answers_in_the_combined_space(combined, tiny_data):
    z_e = encode_context(combined, *_context(tiny_data))
    answer = adapt(combined, z_e, tiny_data.initial_states()[:3], steps=5, starts=2, act="decoded")
    assert len(answer["z_pi"]) == combined.spec.policy_dim


def test_progress_runs_over_all_members(reports):
    _, events = reports
    fractions = [event["fraction"] for event in events]
    assert fractions == sorted(fractions) and fractions[-1] == pytest.approx(1.0)
    stages = {event["stage"] for event in events}
    assert {f"value (member {m}/{MEMBERS})" for m in range(1, MEMBERS + 1)} <= stages


def test_one_member_is_a_plain_model_and_members_must_match(tiny_data, members):
    config = make_config("smoke", {**OVERRIDES, "model_members": 1})
    single = train(tiny_data, "pandr-ce", config, member_seed(4, 0))
    assert single.spec.members == 1
    assert torch.equal(single.policy_centroids, members[0].policy_centroids)
    with pytest.raises(ValueError, match="at least 2"):
        combine_members(members[:1], "pandr-ce", config, 4)
    with pytest.raises(ValueError, match="model_members"):
        make_config("smoke", {"model_members": 0})
