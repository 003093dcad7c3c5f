from __future__ import annotations

import torch

from server.learning.encoders import DynamicsDecoder, PolicyDecoder, SetEncoder
from server.learning.representations import dynamics_prediction_loss, policy_recovery_loss


def test_policy_recovery_gradients_reach_the_policy_encoder():
    torch.manual_seed(0)
    encoder = SetEncoder(in_dim=6, out_dim=8, hidden=16)
    decoder = PolicyDecoder(4, 2, 8, hidden=(16, 16), action_low=[-1, -1], action_high=[1, 1])
    behaviour = torch.randn(5, 10, 6)
    mask = torch.ones(5, 10, dtype=torch.bool)
    z_pi = encoder(behaviour, mask)
    loss = policy_recovery_loss(decoder, z_pi, torch.randn(5, 10, 4), torch.rand(5, 10, 2), mask)
    loss.backward()
    gradients = {name: p.grad for name, p in encoder.named_parameters()}
    assert all(g is not None for g in gradients.values())
    assert gradients["embed.weight"].abs().sum() > 0
    assert gradients["out.weight"].abs().sum() > 0


def test_policy_recovery_ignores_padded_steps():
    decoder = PolicyDecoder(1, 1, 2, hidden=(4,), action_low=[-1], action_high=[1])
    with torch.no_grad():
        for p in decoder.net.parameters():
            p.zero_()
    states, z = torch.zeros(1, 3, 1), torch.zeros(1, 2)
    actions = torch.tensor([[[0.5], [0.5], [100.0]]])
    mask = torch.tensor([[True, True, False]])
    # The decoder outputs 0 (midpoint of [-1, 1]); the padded 100 must not count.
    assert policy_recovery_loss(decoder, z, states, actions, mask).item() == 0.25


def test_decoder_respects_action_bounds():
    torch.manual_seed(1)
    decoder = PolicyDecoder(3, 2, 4, hidden=(8,), action_low=[-3, 0], action_high=[3, 1])
    actions = decoder(100 * torch.randn(64, 3), 100 * torch.randn(64, 4))
    assert torch.all(actions[:, 0].abs() <= 3) and torch.all(
        (actions[:, 1] >= 0) & (actions[:, 1] <= 1)
    )


def test_dynamics_prediction_learns_a_linear_system():
    torch.manual_seed(2)
    decoder = DynamicsDecoder(obs_dim=3, act_dim=2, z_dim=4)
    matrix = torch.randn(2, 3)
    states, actions = torch.randn(8, 16, 3), torch.randn(8, 16, 2)
    next_states = states + actions @ matrix
    z = torch.zeros(8, 4)
    mask = torch.ones(8, 16, dtype=torch.bool)
    optimiser = torch.optim.Adam(decoder.parameters(), lr=0.01)
    first = dynamics_prediction_loss(decoder, z, states, actions, next_states, mask).item()
    for _ in range(300):
        optimiser.zero_grad()
        dynamics_prediction_loss(decoder, z, states, actions, next_states, mask).backward()
        optimiser.step()
    last = dynamics_prediction_loss(decoder, z, states, actions, next_states, mask).item()
    assert last < 0.1 * first


def test_set_encoder_ignores_padding_and_normalises():
    torch.manual_seed(3)
    encoder = SetEncoder(in_dim=5, out_dim=8, hidden=16, normalize=True)
    x = torch.randn(2, 6, 5)
    mask = torch.tensor([[True] * 4 + [False] * 2] * 2)
    garbage = x.clone()
    garbage[:, 4:] = 1e3
    with torch.no_grad():
        a, b = encoder(x, mask), encoder(garbage, mask)
        c = encoder(x[:, :4])
    assert torch.allclose(a, b, atol=1e-6) and torch.allclose(a, c, atol=1e-6)
    assert torch.allclose(a.norm(dim=-1), torch.ones(2))
