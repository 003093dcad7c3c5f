"""Self-supervised representation losses other than the contrast: policy recovery (Eq. 2)
and, for the PDVF baseline, dynamics prediction.
"""

from __future__ import annotations

import torch

from server.learning.encoders import DynamicsDecoder, PolicyDecoder


def masked_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of values (B, K) over the steps where mask (B, K) is True."""
    weights = mask.to(values.dtype)
    return (values * weights).sum() / weights.sum().clamp_min(1.0)


def policy_recovery_loss(
    decoder: PolicyDecoder,
    z_pi: torch.Tensor,
    states: torch.Tensor,
    actions: torch.Tensor,
    mask: torch.Tensor,
) -> torch.Tensor:
    """L_PR of Eq. 2: E ||a - phi_pi^dec(s, phi_pi(b))||^2 over (s, a) of D_{.,k}.

    z_pi (B, d) is used as is (not detached): the gradient reaches the policy encoder,
    unlike the authors' code. states (B, K, obs), actions (B, K, act), mask (B, K).
    """
    predicted = decoder(states, z_pi[:, None, :])
    return masked_mean((predicted - actions).pow(2).sum(dim=-1), mask)


def dynamics_prediction_loss(
    decoder: DynamicsDecoder,
    z_e: torch.Tensor,
    states: torch.Tensor,
    actions: torch.Tensor,
    next_states: torch.Tensor,
    mask: torch.Tensor,
) -> torch.Tensor:
    """PDVF's env representation loss: MSE of s' predicted from [z_e, s, a] (normalised
    units), transitions drawn from the same variant as the context that gave z_e."""
    predicted = decoder(z_e[:, None, :], states, actions)
    target = decoder.normalised_delta(states, next_states)
    return masked_mean((predicted - target).pow(2).sum(dim=-1), mask)
