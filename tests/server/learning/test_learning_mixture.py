"""Mixture ascent: projected gradient ascent on the weights of the V-ranked collectors
(pandr-c's adapt_act "mixture"), and /adapt's answer for it."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from server.learning.adaptation import (
    Objective,
    mixture_ascent,
    simplex_projection,
    value_objective,
)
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
