from __future__ import annotations

import pytest
import torch

from server.learning.value import NeuralValue, QuadraticValue, ReturnNormaliser, value_mse_loss


def test_quadratic_value_is_z_a_z_with_a_psd():
    torch.manual_seed(0)
    value = QuadraticValue(obs_dim=3, env_dim=4, policy_dim=5, hidden=16)
    states, z_e, z_pi = torch.randn(6, 3), torch.randn(6, 4), torch.randn(6, 5)
    matrix = value.matrix(states, z_e)
    expected = torch.einsum("ni,nij,nj->n", z_pi, matrix, z_pi)
    assert torch.allclose(value(states, z_e, z_pi), expected, atol=1e-5)
    assert torch.allclose(matrix, matrix.transpose(1, 2))
    assert torch.linalg.eigvalsh(matrix).min() > -1e-5


def test_neural_value_context_split_equals_forward():
    torch.manual_seed(1)
    value = NeuralValue(obs_dim=3, env_dim=4, policy_dim=5, hidden=16)
    states, z_e, z_pi = torch.randn(7, 3), torch.randn(1, 4), torch.randn(2, 5)
    split = value.from_context(value.context_part(states, z_e), z_pi)  # (2, 7)
    direct = torch.stack([value(states, z_e.expand(7, -1), z.expand(7, -1)) for z in z_pi])
    assert torch.allclose(split, direct, atol=1e-5)


def test_value_mse_and_normaliser():
    value = NeuralValue(obs_dim=1, env_dim=1, policy_dim=1, hidden=4)
    with torch.no_grad():
        for p in value.net.parameters():
            p.zero_()
        value.net[4].bias.fill_(0.5)
    x = torch.zeros(4, 1)
    targets = torch.tensor([0.5, 1.5, 0.5, -0.5])
    assert value_mse_loss(value, x, x, x, targets).item() == pytest.approx(0.5)
    normaliser = ReturnNormaliser.fit(torch.tensor([-200.0, 1000.0, 400.0]))
    assert float(normaliser.normalise(torch.tensor(400.0))) == pytest.approx(0.5)
    assert float(normaliser.denormalise(torch.tensor(1.0))) == pytest.approx(1000.0)
