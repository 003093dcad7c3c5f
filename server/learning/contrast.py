"""Context contrast (paper Eq. 1) and the context-behaviour joint contrast (Sec. 3.2).

CURL-style InfoNCE: logits = z_anchor W z_keys^T, keys from a momentum (EMA) copy of the
encoder, positives on the diagonal. Rows that share a group with the anchor (same variant
for Eq. 1, same (variant, policy) pair for the joint contrast) are masked out of the
negatives, so a batch may hold several anchors of one group without false negatives;
with one anchor per group this is exactly Eq. 1.
"""

from __future__ import annotations

import copy
from typing import TypeVar

import torch
import torch.nn.functional as F
from torch import nn

ModuleT = TypeVar("ModuleT", bound=nn.Module)


class BilinearCritic(nn.Module):
    """The free matrix W of Eq. 1, initialised uniformly at random as in CURL."""

    def __init__(self, dim: int):
        super().__init__()
        self.weight = nn.Parameter(torch.rand(dim, dim))

    def forward(self, anchors: torch.Tensor, keys: torch.Tensor) -> torch.Tensor:
        """(B, d), (B, d) -> (B, B) logits z_a^T W z_k, minus each row's maximum."""
        logits = anchors @ self.weight @ keys.T
        return logits - logits.max(dim=1, keepdim=True).values.detach()


def info_nce_loss(logits: torch.Tensor, groups: torch.Tensor | None = None) -> torch.Tensor:
    """Cross-entropy with the positive on the diagonal; same-group off-diagonal keys masked."""
    targets = torch.arange(logits.shape[0])
    if groups is not None:
        same = groups[:, None] == groups[None, :]
        same.fill_diagonal_(False)
        logits = logits.masked_fill(same, float("-inf"))
    return F.cross_entropy(logits, targets)


def context_contrast_loss(
    z_anchor: torch.Tensor,
    z_keys: torch.Tensor,
    critic: BilinearCritic,
    variants: torch.Tensor | None = None,
) -> torch.Tensor:
    """L_CC of Eq. 1: anchor and positive from D_{i,.}, negatives from other variants.

    z_anchor (B, d) from phi_e, z_keys (B, d) from its momentum copy (row j the positive of
    anchor j), variants (B,) the variant of each row.
    """
    return info_nce_loss(critic(z_anchor, z_keys), variants)


def joint_contrast_loss(
    z_anchor: torch.Tensor,
    z_keys: torch.Tensor,
    critic: BilinearCritic,
    pairs: torch.Tensor,
) -> torch.Tensor:
    """The phi_b pretraining loss (Sec. 3.2, "MI Maximization"): Eq. 1 with positives only
    from the same D_{i,k}; pairs (B,) labels each row's (variant, policy) pair."""
    return info_nce_loss(critic(z_anchor, z_keys), pairs)


def momentum_copy(encoder: ModuleT) -> ModuleT:
    """A frozen copy that only `momentum_update` changes (the keys' encoder of Eq. 1)."""
    target = copy.deepcopy(encoder)
    for parameter in target.parameters():
        parameter.requires_grad_(False)
    return target


@torch.no_grad()
def momentum_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """theta_target <- (1 - tau) theta_target + tau theta_source (EMA, every step)."""
    for target_param, source_param in zip(target.parameters(), source.parameters(), strict=True):
        target_param.lerp_(source_param, tau)
    for target_buffer, source_buffer in zip(target.buffers(), source.buffers(), strict=True):
        target_buffer.copy_(source_buffer)
