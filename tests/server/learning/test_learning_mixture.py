"""Mixture ascent: projected gradient ascent on the weights of the V-ranked collectors
(pandr-c's adapt_act "mixture"), and /adapt's answer for it."""

from __future__ import annotations

import numpy as np
import pytest
import safetensors.torch
import torch

from server.learning.adaptation import (
    EncodedMixture,
    Objective,
    _embedded_value_and_weight_grad,
    mixture_ascent,
    simplex_projection,
    value_objective,
)
from server.learning.checkpoint import model_from_safetensors, model_to_safetensors
from server.learning.inference import adapt
from server.learning.presets import make_config
from server.learning.trainer import train
from server.learning.value import ValueEnsemble


def test_simplex_projection_lands_on_the_simplex_and_keeps_its_points():
    w = torch.randn(50, 5, dtype=torch.float64) * 3
    projected = simplex_projection(w)
    assert torch.all(projected >= 0)
    assert torch.allclose(projected.sum(dim=-1), torch.ones(50, dtype=torch.float64))
    on = torch.distributions.Dirichlet(torch.ones(5)).sample((20,)).double()
    on = on / on.sum(dim=-1, keepdim=True)
    assert torch.allclose(simplex_projection(on), on, atol=1e-12)
    # the nearest point: no other simplex point is closer (checked against random ones)
    others = torch.distributions.Dirichlet(torch.ones(5)).sample((500,)).double()
    for row, point in zip(w[:5], projected[:5], strict=True):
        assert (row - point).norm() <= (row - others).norm(dim=-1).min() + 1e-9


def _linear_objective(direction: torch.Tensor) -> Objective:
    class Linear(Objective):
        def __init__(self) -> None:
            super().__init__(lambda z: z @ direction)

        def value_and_grad(self, z):
            return z @ direction, direction.expand_as(z).clone()

    return Linear()


def test_mixture_ascent_starts_at_the_vertices_and_climbs_to_the_best_one():
    vertices = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 2.0]])
    objective = _linear_objective(torch.tensor([0.0, 1.0]))
    trace = mixture_ascent(objective, vertices, steps=40, lr=0.05)
    assert torch.equal(trace.weights[0], torch.eye(3))
    assert torch.allclose(trace.iterates[0], vertices)
    assert torch.allclose(trace.weights.sum(dim=-1), torch.ones(41, 3))
    assert torch.all(trace.weights >= 0)
    # the hull's best point is vertex 2 (z = (0, 2)); each start moves towards it, and a
    # step moves the largest weight by at most lr
    assert torch.allclose(trace.iterates[-1], vertices[2].expand(3, -1), atol=1e-6)
    steps = (trace.weights[1:] - trace.weights[:-1]).abs().amax(dim=-1)
    assert float(steps.max()) <= 0.05 * 2 + 1e-6  # + the projection's shift of the others
    assert torch.all(trace.values[1:] >= trace.values[:-1] - 1e-6)
    assert trace.best()[1] in (0, 1, 2) and float(trace.values.max()) == pytest.approx(2.0)


def test_mixture_iterates_stay_in_the_hull_of_a_learned_value():
    torch.manual_seed(0)
    value = ValueEnsemble(obs_dim=3, env_dim=2, policy_dim=4, hidden=16, heads=3)
    objective = value_objective(value, torch.randn(6, 3), torch.randn(1, 2), kappa=1.0)
    vertices = torch.randn(4, 4)
    trace = mixture_ascent(objective, vertices, steps=30, lr=0.1)
    recovered = trace.weights @ vertices
    assert torch.allclose(recovered, trace.iterates, atol=1e-6)
    assert torch.all(trace.weights >= -1e-9)


@pytest.fixture(scope="module")
def conservative(tiny_data):
    config = make_config("smoke", {"segment_length": 20, "value_heads": 3, "adapt_act": "mixture"})
    return train(tiny_data, "pandr-c", config, seed=0)


def test_adapt_answers_a_mixture_of_the_top_collectors(conservative, tiny_data):
    model = conservative
    states = np.zeros((4, model.spec.obs_dim), np.float32)
    z_e = np.zeros(model.spec.env_dim, np.float32)
    answer = adapt(model, z_e, states, steps=10, lr=0.1, pool=2, kappa=0.0)
    top = sorted(answer["policies"], key=lambda r: -r["predicted_value"])[:2]
    mixture = answer["mixture"]
    assert set(mixture["policies"]) <= {r["policy"] for r in top}
    assert sum(mixture["weights"]) == pytest.approx(1.0)
    assert all("mixture" in c for c in answer["candidates"])
    first = answer["candidates"][0]
    assert first["step"] == 0 and len(first["mixture"]["policies"]) == 1
    # step 0 is the V-ranked collector itself: its embedding, and no confident gain
    assert first["z_pi"] == pytest.approx(answer["ranked"]["z_pi"], abs=1e-6)
    still = adapt(model, z_e, states, steps=0, pool=2, kappa=0.0)
    assert still["mixture"]["policies"] == [answer["ranked"]["policy"]]
    assert still["gain_confident"] is False
    decoded = adapt(model, z_e, states, steps=10, lr=0.1, act="decoded")
    assert "mixture" not in decoded


def _encoded(model, members: list[int]) -> EncodedMixture:
    states = model.policy_states[members].flatten(0, 1)
    mask = model.policy_states_mask[members].flatten(0, 1)
    return EncodedMixture(
        model.policy_centroids[members], states, mask, model.policy_encoder, model.policy_decoder
    )


def test_the_model_keeps_segments_of_every_policys_training_states(conservative, tiny_data):
    model = conservative
    policies, segments = len(model.policy_ids), model.config.mixture_segments
    assert model.policy_states.shape == (
        policies,
        segments,
        model.config.segment_length,
        model.spec.obs_dim,
    )
    assert model.policy_states_mask.shape == model.policy_states.shape[:3]
    assert bool(model.policy_states_mask.any(dim=-1).all())  # every segment has steps
    # each policy's rows are states its own episodes visited
    for k, policy in enumerate(model.policy_ids[:3]):
        rows = model.policy_states[k][model.policy_states_mask[k]]
        visited = _visited_states(tiny_data, policy)
        assert all(any(np.allclose(row, v) for v in visited) for row in rows.numpy()[:10])


def _visited_states(data, policy: int) -> np.ndarray:
    index = data.policy_ids.index(policy)
    episodes = np.flatnonzero(data.policy_index == index)
    return np.concatenate(
        [data.observations[data.offsets[e] + e : data.offsets[e + 1] + e] for e in episodes]
    )


def test_an_encoded_mixture_is_its_collector_at_a_vertex(conservative):
    model = conservative
    members = [0, 1, 2]
    embed = _encoded(model, members)
    with torch.no_grad():
        at_vertices = embed(torch.eye(3))
    assert torch.allclose(at_vertices, model.policy_centroids[members], atol=1e-5)
    # between vertices it is not the interpolation: the encoder is not linear in actions
    w = torch.tensor([[0.5, 0.5, 0.0], [0.2, 0.3, 0.5]])
    with torch.no_grad():
        inside = embed(w)
    assert not torch.allclose(inside, w @ model.policy_centroids[members], atol=1e-4)


def test_the_encoded_ascent_follows_the_chain_rule(conservative):
    model = conservative
    members = [1, 2]
    embed = _encoded(model, members)
    objective = value_objective(
        model.value, torch.randn(4, model.spec.obs_dim), torch.randn(1, model.spec.env_dim), 0.0
    )
    w = torch.tensor([[0.3, 0.7]], dtype=torch.float32)
    _, value, grad = _embedded_value_and_weight_grad(objective, embed, w)
    eps = 1e-3
    direction = torch.tensor([[1.0, -1.0]])
    numeric = (objective(embed(w + eps * direction)) - objective(embed(w - eps * direction))) / (
        2 * eps
    )
    assert float((grad * direction).sum()) == pytest.approx(float(numeric), rel=0.05, abs=1e-4)
    trace = mixture_ascent(objective, model.policy_centroids[members], 10, 0.1, embed)
    assert torch.all(trace.weights >= 0)
    assert torch.allclose(trace.weights.sum(dim=-1), torch.ones(11, 2))
    with torch.no_grad():
        assert torch.allclose(
            trace.iterates, embed(trace.weights.flatten(0, 1)).view_as(trace.iterates), atol=1e-5
        )


def test_adapt_ascends_on_encoded_mixtures_where_asked(conservative):
    model = conservative
    states = np.zeros((4, model.spec.obs_dim), np.float32)
    z_e = np.zeros(model.spec.env_dim, np.float32)
    options = {"steps": 10, "lr": 0.1, "pool": 3, "kappa": 0.0, "record_every": 1}
    plain = adapt(model, z_e, states, **options)
    encoded = adapt(model, z_e, states, **options, mixture_embedding="encoded")
    assert encoded["candidates"][0]["z_pi"] == pytest.approx(
        plain["candidates"][0]["z_pi"], abs=1e-5
    )
    # every candidate's z_pi is the encoded embedding of its mixture (its members' order
    # does not matter: a permutation of the vertices is the same map)
    for c in encoded["candidates"]:
        members = [model.policy_ids.index(p) for p in c["mixture"]["policies"]]
        with torch.no_grad():
            expected = _encoded(model, members)(torch.tensor([c["mixture"]["weights"]]))
        assert c["z_pi"] == pytest.approx(expected[0].tolist(), abs=1e-4)


def test_a_checkpoint_keeps_the_segments_and_an_old_one_interpolates(conservative):
    model = conservative
    blob, config = model_to_safetensors(model)
    again = model_from_safetensors(blob, config)
    assert torch.equal(again.policy_states, model.policy_states)
    assert torch.equal(again.policy_states_mask, model.policy_states_mask)
    tensors = {
        k: v for k, v in safetensors.torch.load(blob).items() if not k.startswith("policy_states")
    }
    old = model_from_safetensors(safetensors.torch.save(tensors), config)
    assert old.policy_states is None
    states = np.zeros((4, model.spec.obs_dim), np.float32)
    z_e = np.zeros(model.spec.env_dim, np.float32)
    asked = adapt(old, z_e, states, steps=5, lr=0.1, pool=2, kappa=0.0, mixture_embedding="encoded")
    plain = adapt(old, z_e, states, steps=5, lr=0.1, pool=2, kappa=0.0)
    assert asked["z_pi"] == pytest.approx(plain["z_pi"])
