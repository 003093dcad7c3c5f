"""Policy-dynamics value functions (paper Sec. 3.3, Eq. 7): PAnDR's neural V, PDVF's
quadratic V, and pandr-c's ensemble of neural heads, all on normalised Monte-Carlo returns.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import torch
from torch import nn

from server.learning.encoders import mlp


@dataclass(frozen=True)
class ReturnNormaliser:
    """Fixed affine map of returns to [0, 1] on the training range (as PDVF/PAnDR do)."""

    low: float
    high: float

    @classmethod
    def fit(cls, returns: torch.Tensor) -> ReturnNormaliser:
        low, high = float(returns.min()), float(returns.max())
        return cls(low=low, high=high if high > low else low + 1.0)

    def normalise(self, returns: torch.Tensor) -> torch.Tensor:
        return (returns - self.low) / (self.high - self.low)

    def denormalise(self, values: torch.Tensor) -> torch.Tensor:
        return values * (self.high - self.low) + self.low

    def to_json(self) -> dict[str, float]:
        return {"low": self.low, "high": self.high}


class _StateValue(nn.Module):
    """A value network's dimensions and the observation statistics it standardises s with
    (buffers, measured on the data before training)."""

    obs_mean: torch.Tensor  # buffers
    obs_std: torch.Tensor

    def __init__(self, obs_dim: int, env_dim: int, policy_dim: int):
        super().__init__()
        self.obs_dim, self.env_dim, self.policy_dim = obs_dim, env_dim, policy_dim
        self.register_buffer("obs_mean", torch.zeros(obs_dim))
        self.register_buffer("obs_std", torch.ones(obs_dim))

    def standardise(self, states: torch.Tensor) -> torch.Tensor:
        return (states - self.obs_mean) / self.obs_std


class NeuralValue(_StateValue):
    """V_theta(s, z_e, z_pi): MLP [s, z_e, z_pi] -> 128 -> 128 (ReLU) -> 1."""

    def __init__(self, obs_dim: int, env_dim: int, policy_dim: int, hidden: int = 128):
        super().__init__(obs_dim, env_dim, policy_dim)
        self.net = mlp(obs_dim + env_dim + policy_dim, [hidden, hidden], 1)

    def forward(self, states: torch.Tensor, z_e: torch.Tensor, z_pi: torch.Tensor) -> torch.Tensor:
        """(N, obs), (N, d_e), (N, d_pi) -> (N,)."""
        s = self.standardise(states)
        values: torch.Tensor = self.net(torch.cat([s, z_e, z_pi], dim=-1)).squeeze(-1)
        return values

    @torch.no_grad()
    def context_part(self, states: torch.Tensor, z_e: torch.Tensor) -> torch.Tensor:
        """The first layer's pre-activation from [s, z_e] plus bias, (N, hidden): constant
        during adaptation, so gradient ascent only pays for the z_pi columns."""
        first = self.first_layer()
        s = self.standardise(states)
        context = torch.cat([s, z_e.expand(s.shape[0], -1)], dim=-1)
        return context @ first.weight[:, : self.obs_dim + self.env_dim].T + first.bias

    def from_context(self, context: torch.Tensor, z_pi: torch.Tensor) -> torch.Tensor:
        """context (N, hidden), z_pi (S, d) -> values (S, N), equal to forward()."""
        policy_weight = self.first_layer().weight[:, self.obs_dim + self.env_dim :]
        h = context[None, :, :] + (z_pi @ policy_weight.T)[:, None, :]
        values: torch.Tensor = self.net[1:](h).squeeze(-1)
        return values

    def first_layer(self) -> nn.Linear:
        return cast(nn.Linear, self.net[0])


class ValueEnsemble(nn.Module):
    """E neural heads V_1..V_E (own initialisations, own bootstrap samples of the episodes).

    `forward` is the heads' mean, so every caller of a single V works unchanged;
    `forward_heads` gives each head's prediction, whose spread is the epistemic
    uncertainty that conservative ascent (adaptation.EnsembleObjective) penalises.
    """

    def __init__(
        self, obs_dim: int, env_dim: int, policy_dim: int, hidden: int = 128, heads: int = 5
    ):
        super().__init__()
        if heads < 2:
            raise ValueError(f"value_heads: an ensemble needs at least 2 heads, got {heads}")
        self.obs_dim, self.env_dim, self.policy_dim = obs_dim, env_dim, policy_dim
        self.heads = nn.ModuleList(
            NeuralValue(obs_dim, env_dim, policy_dim, hidden) for _ in range(heads)
        )

    def forward_heads(
        self, states: torch.Tensor, z_e: torch.Tensor, z_pi: torch.Tensor
    ) -> torch.Tensor:
        """(N, obs), (N, d_e), (N, d_pi) -> (E, N)."""
        return torch.stack([head(states, z_e, z_pi) for head in self.heads])

    def forward(self, states: torch.Tensor, z_e: torch.Tensor, z_pi: torch.Tensor) -> torch.Tensor:
        return self.forward_heads(states, z_e, z_pi).mean(dim=0)


def value_heads(
    value: NeuralValue | QuadraticValue | ValueEnsemble,
) -> list[NeuralValue | QuadraticValue]:
    """The networks that hold the value's parameters and input statistics."""
    if isinstance(value, ValueEnsemble):  # its heads are NeuralValues
        return cast(list[NeuralValue | QuadraticValue], list(value.heads))
    return [value]


class QuadraticValue(_StateValue):
    """PDVF's V = z_pi^T A(s, z_e) z_pi with A = L L^T, L (d x d) from an MLP on [s, z_e]
    (128 ReLU, 128 tanh). V >= 0, matching returns normalised to [0, 1]."""

    def __init__(self, obs_dim: int, env_dim: int, policy_dim: int, hidden: int = 128):
        super().__init__(obs_dim, env_dim, policy_dim)
        self.net = nn.Sequential(
            nn.Linear(obs_dim + env_dim, hidden),
            nn.ReLU(),
            nn.Linear(hidden, hidden),
            nn.Tanh(),
            nn.Linear(hidden, policy_dim * policy_dim),
        )

    def factor(self, states: torch.Tensor, z_e: torch.Tensor) -> torch.Tensor:
        """L (N, d, d)."""
        s = self.standardise(states)
        out: torch.Tensor = self.net(torch.cat([s, z_e.expand(s.shape[0], -1)], dim=-1))
        return out.view(-1, self.policy_dim, self.policy_dim)

    def matrix(self, states: torch.Tensor, z_e: torch.Tensor) -> torch.Tensor:
        """A = L L^T (N, d, d), symmetric positive semi-definite."""
        factor = self.factor(states, z_e)
        return factor @ factor.transpose(1, 2)

    def forward(self, states: torch.Tensor, z_e: torch.Tensor, z_pi: torch.Tensor) -> torch.Tensor:
        projected = (self.factor(states, z_e).transpose(1, 2) @ z_pi[:, :, None]).squeeze(-1)
        return projected.pow(2).sum(dim=-1)


def value_mse_loss(
    value: NeuralValue | QuadraticValue | ValueEnsemble,
    states: torch.Tensor,
    z_e: torch.Tensor,
    z_pi: torch.Tensor,
    targets: torch.Tensor,
) -> torch.Tensor:
    """L_V of Eq. 7: E (G(s) - V(s, z_e, z_pi))^2, targets the normalised MC returns."""
    loss: torch.Tensor = (value(states, z_e, z_pi) - targets).pow(2).mean()
    return loss


def value_ranking_loss(
    predictions: torch.Tensor,
    targets: torch.Tensor,
    variants: torch.Tensor,
    policies: torch.Tensor,
) -> torch.Tensor:
    """Within-variant pairwise term (ours, beside Eq. 7): over every pair of rows of the
    same variant and different policies, the predicted difference regresses on the
    realised one, E ((V_i - V_j) - (G_i - G_j))^2.

    Eq. 7 is dominated by the variance between variants (swimmer's drift, the ant's
    wind); adaptation needs the order of policies inside one variant, which this term
    weighs on its own. 0 (with a gradient) when a batch holds no such pair.
    """
    pairs = (variants[:, None] == variants[None, :]) & (policies[:, None] != policies[None, :])
    if not bool(pairs.any()):
        return predictions.sum() * 0.0
    predicted = predictions[:, None] - predictions[None, :]
    realised = targets[:, None] - targets[None, :]
    return (predicted - realised)[pairs].pow(2).mean()


def adversarial_embeddings(
    head: NeuralValue | QuadraticValue,
    states: torch.Tensor,
    z_e: torch.Tensor,
    z_pi: torch.Tensor,
    scale: torch.Tensor,
    steps: int,
    step: float,
) -> torch.Tensor:
    """z_pi moved `steps` times by `step` up the head's gradient, steepest ascent in the
    metric ||dz / scale|| (the adaptation trust region's): where ascent at adaptation time
    would go from these embeddings. Detached: the head is not trained through the path."""
    z = z_pi.detach().clone()
    for _ in range(steps):
        z.requires_grad_(True)
        (grad,) = torch.autograd.grad(head(states, z_e, z).sum(), z)
        direction = grad * scale
        norm = direction.norm(dim=-1, keepdim=True).clamp_min(1e-8)
        z = (z + step * scale * direction / norm).detach()
    return z


def conservative_objective_loss(
    head: NeuralValue | QuadraticValue,
    states: torch.Tensor,
    z_e: torch.Tensor,
    predictions: torch.Tensor,
    adversarial: torch.Tensor,
) -> torch.Tensor:
    """E V(s, z_e, z_adv) - E V(s, z_e, z_pi): the conservative objective models' term
    (Trabucco et al., 2021, COMs), ours beside Eq. 7. It lowers the head where ascent from
    the data leads and raises it at the data, so that V's gradient stops promising gains
    off the collectors' embeddings that no episode supports."""
    gap: torch.Tensor = head(states, z_e, adversarial).mean() - predictions.mean()
    return gap
