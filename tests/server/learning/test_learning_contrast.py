from __future__ import annotations

import math

import pytest
import torch

from server.learning.contrast import (
    BilinearCritic,
    context_contrast_loss,
    joint_contrast_loss,
    momentum_copy,
    momentum_update,
)


def critic_with(weight: torch.Tensor) -> BilinearCritic:
    critic = BilinearCritic(weight.shape[0])
    with torch.no_grad():
        critic.weight.copy_(weight)
    return critic


def test_unrelated_embeddings_give_log_batch():
    torch.manual_seed(0)
    batch = 16
    anchors, keys = torch.randn(batch, 8), torch.randn(batch, 8)
    loss = context_contrast_loss(anchors, keys, critic_with(torch.zeros(8, 8)))
    assert loss.item() == pytest.approx(math.log(batch), abs=1e-6)
    # Independent embeddings with a small random W: still about log B.
    small = critic_with(0.01 * torch.randn(8, 8))
    assert context_contrast_loss(anchors, keys, small).item() == pytest.approx(
        math.log(batch), abs=0.05
    )


def test_perfect_match_gives_zero():
    z = 10.0 * torch.eye(8)  # large-norm, mutually orthogonal, identical anchor and key
    loss = context_contrast_loss(z, z.clone(), critic_with(torch.eye(8)))
    assert loss.item() < 1e-6


def test_same_group_keys_are_not_negatives():
    # Rows 0 and 1 share a variant: with masking, row 0 competes only with rows 2, 3.
    anchors = torch.zeros(4, 8)
    keys = torch.zeros(4, 8)
    critic = critic_with(torch.zeros(8, 8))
    variants = torch.tensor([0, 0, 1, 2])
    loss = context_contrast_loss(anchors, keys, critic, variants)
    expected = (2 * math.log(3) + 2 * math.log(4)) / 4  # rows 0, 1: 3 candidates; 2, 3: 4
    assert loss.item() == pytest.approx(expected, abs=1e-6)
    assert joint_contrast_loss(anchors, keys, critic, variants).item() == pytest.approx(expected)


def test_contrast_gradients_reach_anchor_and_critic():
    torch.manual_seed(1)
    anchors = torch.randn(6, 8, requires_grad=True)
    critic = BilinearCritic(8)
    context_contrast_loss(anchors, torch.randn(6, 8), critic).backward()
    assert anchors.grad.abs().sum() > 0 and critic.weight.grad.abs().sum() > 0


def test_momentum_update_moves_tau_of_the_way():
    source = torch.nn.Linear(3, 2)
    target = momentum_copy(source)
    assert not any(p.requires_grad for p in target.parameters())
    with torch.no_grad():
        target.weight.zero_()
        source.weight.fill_(1.0)
    momentum_update(target, source, tau=0.01)
    assert torch.allclose(target.weight, torch.full((2, 3), 0.01))
