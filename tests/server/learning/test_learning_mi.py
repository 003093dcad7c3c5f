from __future__ import annotations

import pytest
import torch

from server.learning.mi import (
    GaussianCLUB,
    GaussianCompleteness,
    club_mle_loss,
    club_upper_bound,
    completeness_loss,
    total_representation_loss,
)


def fitted_club_estimate(sample, steps: int = 300) -> float:
    """Fit q(x | y) by Eq. 4 on one draw of (x, y), evaluate Eq. 3 on a fresh draw (q
    fitted and scored on the same points overfits and reads high, about 0.7 here)."""
    torch.manual_seed(0)
    x, y = sample()
    q = GaussianCLUB(x.shape[1], y.shape[1])
    optimiser = torch.optim.Adam(q.parameters(), lr=0.005)
    for _ in range(steps):
        optimiser.zero_grad()
        club_mle_loss(q, x, y).backward()
        optimiser.step()
    with torch.no_grad():
        return float(club_upper_bound(q, *sample()))


def test_club_near_zero_for_independent_samples():
    generator = torch.Generator().manual_seed(1)

    def independent():
        return torch.randn(512, 4, generator=generator), torch.randn(512, 4, generator=generator)

    assert abs(fitted_club_estimate(independent)) < 0.1


def test_club_large_for_identical_samples():
    generator = torch.Generator().manual_seed(2)

    def identical():
        x = torch.randn(512, 4, generator=generator)
        return x, x.clone()

    assert fitted_club_estimate(identical) > 3.0


def test_club_matches_the_pairwise_definition():
    # The O(B d) form equals mean_i [log q(x_i|y_i) - mean_j log q(x_j|y_i)] literally.
    torch.manual_seed(3)
    q = GaussianCLUB(3, 2)
    x, y = torch.randn(7, 3), torch.randn(7, 2)
    mu, logvar = q(y)
    log_q = -((mu[:, None, :] - x[None, :, :]) ** 2 / (2 * logvar.exp()[:, None, :])).sum(-1)
    literal = (log_q.diagonal() - log_q.mean(dim=1)).mean()
    assert club_upper_bound(q, x, y).item() == pytest.approx(literal.item(), abs=1e-5)


def test_completeness_loss_is_the_gaussian_nll_and_trains():
    torch.manual_seed(4)
    q = GaussianCompleteness(2, 2, 3, hidden=(64, 64))
    z_e, z_pi = torch.randn(256, 2), torch.randn(256, 2)
    z_b = torch.cat([z_e, z_pi[:, :1]], dim=1)  # a function of (z_e, z_pi)
    mean, scale = q(z_e, z_pi)
    expected = -torch.distributions.Normal(mean, scale).log_prob(z_b).sum(-1).mean()
    first = completeness_loss(q, z_e, z_pi, z_b)
    assert first.item() == pytest.approx(expected.item(), rel=1e-5)
    optimiser = torch.optim.Adam(q.parameters(), lr=0.005)
    for _ in range(200):
        optimiser.zero_grad()
        completeness_loss(q, z_e, z_pi, z_b).backward()
        optimiser.step()
    assert completeness_loss(q, z_e, z_pi, z_b).item() < first.item() - 2.0


def test_total_loss_weights_terms():
    one = torch.tensor(1.0)
    assert float(total_representation_loss(one, 2 * one, 3 * one, 4 * one, 10.0, 0.5)) == 35.0
    assert float(total_representation_loss(one, 2 * one, None, None, 10.0, 0.5)) == 3.0
