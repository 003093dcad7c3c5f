from __future__ import annotations

import pytest
import torch

from server.learning.adaptation import (
    Objective,
    gradient_ascent,
    initial_embeddings,
    quadratic_optimum,
    value_objective,
)
from server.learning.value import NeuralValue, QuadraticValue


def test_quadratic_optimum_is_the_top_eigenvector():
    torch.manual_seed(0)
    value = QuadraticValue(obs_dim=3, env_dim=4, policy_dim=6, hidden=16)
    states, z_e = torch.randn(5, 3), torch.randn(1, 4)
    candidates, values = quadratic_optimum(value, states, z_e)
    mean_matrix = value.matrix(states, z_e).mean(dim=0).detach()
    eigenvalues, eigenvectors = torch.linalg.eigh(mean_matrix)
    top = eigenvectors[:, -1]
    assert torch.allclose(candidates[0].abs(), top.abs(), atol=1e-5)
    assert torch.allclose(candidates[0], -candidates[1])
    assert values[0] == pytest.approx(float(eigenvalues[-1]), rel=1e-4)
    # No unit vector does better under the model.
    random_units = torch.nn.functional.normalize(torch.randn(500, 6), dim=1)
    assert value_objective(value, states, z_e)(random_units).max() <= values[0] + 1e-5


def test_gradient_ascent_raises_the_value():
    torch.manual_seed(1)
    value = NeuralValue(obs_dim=3, env_dim=4, policy_dim=8, hidden=32)
    objective = value_objective(value, torch.randn(4, 3), torch.randn(1, 4))
    trace = gradient_ascent(objective, torch.randn(16, 8), steps=50, lr=0.5)
    assert trace.iterates.shape == (51, 16, 8) and trace.values.shape == (51, 16)
    assert torch.all(trace.values[-1] > trace.values[0])
    step, start = trace.best()
    assert trace.values[step, start] == trace.values.max()
    # The recorded values are the objective at the recorded iterates.
    assert torch.allclose(objective(trace.iterates[10]), trace.values[10], atol=1e-6)


@pytest.mark.parametrize("kind", [NeuralValue, QuadraticValue])
def test_written_out_gradients_equal_autograd(kind):
    torch.manual_seed(2)
    value = kind(obs_dim=3, env_dim=4, policy_dim=8, hidden=32)
    states, z_e, z = torch.randn(5, 3), torch.randn(1, 4), torch.randn(7, 8)
    fast = value_objective(value, states, z_e)
    reference = Objective(
        lambda zz: torch.stack(
            [value(states, z_e.expand(5, -1), row.expand(5, -1)).mean() for row in zz]
        )
    )
    fast_values, fast_gradient = fast.value_and_grad(z)
    slow_values, slow_gradient = reference.value_and_grad(z)
    assert torch.allclose(fast_values, slow_values, atol=1e-5)
    assert torch.allclose(fast_gradient, slow_gradient, atol=1e-5)


def test_initial_embeddings():
    policies = torch.tensor([[0.0, 1.0], [2.0, 3.0], [4.0, 5.0]])
    generator = torch.Generator().manual_seed(0)
    assert initial_embeddings("policies", 4, generator, policies)[3].tolist() == [0.0, 1.0]
    a = initial_embeddings("random", 5, torch.Generator().manual_seed(3), policies)
    b = initial_embeddings("random", 5, torch.Generator().manual_seed(3), policies)
    assert a.shape == (5, 2) and torch.equal(a, b)
    with pytest.raises(ValueError, match="unknown init"):
        initial_embeddings("zeros", 2, generator, policies)
