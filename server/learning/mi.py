"""Mutual-information refinement (paper Sec. 3.2): CLUB decoupling (Eq. 3, 4),
completeness (Eq. 5) and the total representation loss (Eq. 6).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from server.learning.encoders import mlp


class GaussianCLUB(nn.Module):
    """q_psi1(x | y) = N(mu(y), exp(logvar(y))), the CLUB variational network.

    Two heads y -> hidden -> ReLU -> x; the log-variance head ends in tanh (so the
    variance lies in [e^-1, e]), as in CLUB's and the authors' code (hidden 15).
    """

    def __init__(self, x_dim: int, y_dim: int, hidden: int = 15):
        super().__init__()
        self.mu = mlp(y_dim, [hidden], x_dim)
        self.logvar = nn.Sequential(mlp(y_dim, [hidden], x_dim), nn.Tanh())

    def forward(self, y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.mu(y), self.logvar(y)


def club_upper_bound(q: GaussianCLUB, z_e: torch.Tensor, z_pi: torch.Tensor) -> torch.Tensor:
    """L_RD of Eq. 3, the CLUB estimate of I(z_e; z_pi) on B joint samples (row i a pair
    from one D_{i,k}); every other row j supplies the product-of-marginals samples.

    mean_i sum_d [-(mu_i - x_i)^2 + mean_j (mu_i - x_j)^2] / (2 var_i), using
    mean_j (mu - x_j)^2 = (mu - mean x)^2 + var x, exactly, in O(B d).
    """
    mu, logvar = q(z_pi)
    inverse_var = torch.exp(-logvar)
    positive = (mu - z_e).pow(2)
    x_mean = z_e.mean(dim=0, keepdim=True)
    x_var = z_e.var(dim=0, unbiased=False, keepdim=True)
    negative = (mu - x_mean).pow(2) + x_var
    bound: torch.Tensor = ((negative - positive) * inverse_var).sum(dim=-1).mean() / 2
    return bound


def club_mle_loss(q: GaussianCLUB, z_e: torch.Tensor, z_pi: torch.Tensor) -> torch.Tensor:
    """L_MLE of Eq. 4: -E log q_psi1(z_e | z_pi) on joint samples (constants dropped).

    Train q with it on detached embeddings, alternating with the encoder step on Eq. 3.
    """
    mu, logvar = q(z_pi)
    loss: torch.Tensor = (((mu - z_e).pow(2) * torch.exp(-logvar) + logvar).sum(dim=-1)).mean() / 2
    return loss


def standardise_batch(z: torch.Tensor) -> torch.Tensor:
    """(z - batch mean) / batch std per dimension, differentiable.

    Applied to z_e and z_pi before Eq. 3 and 4 (config `club_standardize`): q's
    log-variance is tanh-bounded, so on raw embeddings the encoders can lower the CLUB
    estimate just by rescaling, without removing any information.
    """
    return (z - z.mean(dim=0)) / z.std(dim=0, unbiased=False).clamp_min(1e-6)


class GaussianCompleteness(nn.Module):
    """q_psi2(z_b | z_e, z_pi): a 64-64 ReLU trunk, a mean head and a softplus scale head
    (plus `min_scale`, which bounds how sharp, and so how steep, the likelihood gets)."""

    def __init__(
        self,
        env_dim: int,
        policy_dim: int,
        joint_dim: int,
        hidden: Sequence[int],
        min_scale: float = 1e-4,
    ):
        super().__init__()
        self.min_scale = min_scale
        width = hidden[-1]
        self.trunk = nn.Sequential(mlp(env_dim + policy_dim, hidden[:-1], width), nn.ReLU())
        self.mean = nn.Linear(width, joint_dim)
        self.scale = nn.Linear(width, joint_dim)

    def forward(self, z_e: torch.Tensor, z_pi: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.trunk(torch.cat([z_e, z_pi], dim=-1))
        return self.mean(h), F.softplus(self.scale(h)) + self.min_scale


def completeness_loss(
    q: GaussianCompleteness, z_e: torch.Tensor, z_pi: torch.Tensor, z_b: torch.Tensor
) -> torch.Tensor:
    """L_RC of Eq. 5: -E log q_psi2(z_b | z_e, z_pi), z_b from the pretrained (frozen) phi_b.

    The full Gaussian negative log-likelihood; it trains psi2 and both encoders at once.
    """
    mean, scale = q(z_e, z_pi)
    z_b = z_b.detach()
    nll = 0.5 * ((z_b - mean) / scale).pow(2) + torch.log(scale) + 0.5 * math.log(2 * math.pi)
    loss: torch.Tensor = nll.sum(dim=-1).mean()
    return loss


def total_representation_loss(
    contrast: torch.Tensor,
    recovery: torch.Tensor,
    decoupling: torch.Tensor | None,
    completeness: torch.Tensor | None,
    alpha: float,
    beta: float,
) -> torch.Tensor:
    """L_Total of Eq. 6: L_CC + L_PR + alpha L_RD + beta L_RC (a term that is off is None).

    `contrast` is the env representation loss: Eq. 1, or dynamics prediction for PDVF.
    alpha is a constant weight (the authors' code also multiplies it by the epoch number;
    we do not).
    """
    total = contrast + recovery
    if decoupling is not None:
        total = total + alpha * decoupling
    if completeness is not None:
        total = total + beta * completeness
    return total
