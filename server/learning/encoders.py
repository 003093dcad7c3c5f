"""Set encoders over transitions and the z-conditioned decoders (paper Sec. 3.1).

Every network here takes raw (unnormalised) inputs and holds its input normaliser as
buffers, so a checkpoint alone reproduces it. Batches are (B, K, features) tensors with a
(B, K) validity mask; padded steps never reach the output.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn


class SetEncoder(nn.Module):
    """linear -> ReLU -> one self-attention layer (residual) -> layer norm -> mean -> linear.

    The design PDVF uses for its embeddings. `normalize=True` puts the output on the unit
    sphere (PDVF's L2-normalised embeddings).
    """

    input_mean: torch.Tensor  # buffers
    input_std: torch.Tensor

    def __init__(self, in_dim: int, out_dim: int, hidden: int = 64, normalize: bool = False):
        super().__init__()
        self.normalize = normalize
        self.register_buffer("input_mean", torch.zeros(in_dim))
        self.register_buffer("input_std", torch.ones(in_dim))
        self.embed = nn.Linear(in_dim, hidden)
        self.qkv = nn.Linear(hidden, 3 * hidden)
        self.norm = nn.LayerNorm(hidden)
        self.out = nn.Linear(hidden, out_dim)

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """x (B, K, in_dim), mask (B, K) bool -> (B, out_dim)."""
        h = F.relu(self.embed((x - self.input_mean) / self.input_std))
        h = self.norm(h + self.attend(h, mask))
        if mask is None:
            pooled = h.mean(dim=1)
        else:
            weights = mask.to(h.dtype)[..., None]
            pooled = (h * weights).sum(dim=1) / weights.sum(dim=1).clamp_min(1.0)
        z = self.out(pooled)
        return F.normalize(z, dim=-1) if self.normalize else z

    def attend(self, h: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        """Single-head scaled dot-product self-attention; padded keys get no weight.

        Written out: scaled_dot_product_attention with a boolean mask spent more time
        validating the mask than attending on CPU here.
        """
        query, key, value = self.qkv(h).chunk(3, dim=-1)
        scores = query @ key.transpose(1, 2) * (query.shape[-1] ** -0.5)
        if mask is not None:
            scores = scores.masked_fill(~mask[:, None, :], float("-inf"))
        attended: torch.Tensor = torch.softmax(scores, dim=-1) @ value
        return attended

    def set_input_stats(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        self.input_mean.copy_(mean)
        self.input_std.copy_(std)


class EncoderStack(nn.Module):
    """M set encoders side by side (pandr-ce's members): the embedding is their outputs
    concatenated, member m's in columns [m * d, (m + 1) * d)."""

    def __init__(self, members: Sequence[SetEncoder]):
        super().__init__()
        if len(members) < 2:
            raise ValueError(f"members: a stack needs at least 2 encoders, got {len(members)}")
        self.members = nn.ModuleList(members)

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        return torch.cat([member(x, mask) for member in self.members], dim=-1)


Encoder = SetEncoder | EncoderStack


def renormalise_parts(z: torch.Tensor, parts: int) -> torch.Tensor:
    """Each member's part of z (..., parts * d) back on its unit sphere."""
    split = z.reshape(*z.shape[:-1], parts, -1)
    return F.normalize(split, dim=-1).reshape(z.shape)


def mlp(in_dim: int, hidden: Sequence[int], out_dim: int) -> nn.Sequential:
    """Linear/ReLU stack; parameters are named 0, 2, 4, ... (ReLUs hold none)."""
    layers: list[nn.Module] = []
    width = in_dim
    for size in hidden:
        layers += [nn.Linear(width, size), nn.ReLU()]
        width = size
    layers.append(nn.Linear(width, out_dim))
    return nn.Sequential(*layers)


class PolicyDecoder(nn.Module):
    """phi_pi^dec(s, z_pi) -> action, tanh-bounded to [action_low, action_high].

    State dict layout (the client's shared/policy.py mirrors it): `obs_mean`, `obs_std`
    (obs_dim,), then `net.0.weight` (h0, obs_dim + z_dim), `net.0.bias`, `net.2.*`, ...,
    `net.{2n}.*` the output layer. Input is cat[(s - obs_mean) / obs_std, z]; output is
    low + (tanh(net(x)) + 1) * (high - low) / 2. Bounds live in the JSON config.
    """

    obs_mean: torch.Tensor  # buffers
    obs_std: torch.Tensor
    action_mid: torch.Tensor
    action_half: torch.Tensor

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        z_dim: int,
        hidden: Sequence[int],
        action_low: Sequence[float],
        action_high: Sequence[float],
    ):
        super().__init__()
        self.config = {
            "obs_dim": obs_dim,
            "act_dim": act_dim,
            "z_dim": z_dim,
            "hidden": [int(h) for h in hidden],
            "action_low": [float(v) for v in action_low],
            "action_high": [float(v) for v in action_high],
        }
        self.register_buffer("obs_mean", torch.zeros(obs_dim))
        self.register_buffer("obs_std", torch.ones(obs_dim))
        low = torch.tensor(self.config["action_low"], dtype=torch.float32)
        high = torch.tensor(self.config["action_high"], dtype=torch.float32)
        self.register_buffer("action_mid", (high + low) / 2, persistent=False)
        self.register_buffer("action_half", (high - low) / 2, persistent=False)
        self.net = mlp(obs_dim + z_dim, hidden, act_dim)

    @classmethod
    def from_config(cls, config: dict[str, Any]) -> PolicyDecoder:
        return cls(**{key: config[key] for key in cls.config_keys()})

    @staticmethod
    def config_keys() -> tuple[str, ...]:
        return ("obs_dim", "act_dim", "z_dim", "hidden", "action_low", "action_high")

    def forward(self, states: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """states (..., obs_dim), z broadcastable to (..., z_dim) -> actions (..., act_dim)."""
        z = z.expand(*states.shape[:-1], z.shape[-1])
        x = torch.cat([(states - self.obs_mean) / self.obs_std, z], dim=-1)
        return self.action_mid + self.action_half * torch.tanh(self.net(x))


class DynamicsDecoder(nn.Module):
    """PDVF's dynamics model [z_e, s, a] -> 32 -> 32 -> s', predicting the normalised s' - s."""

    obs_mean: torch.Tensor  # buffers
    obs_std: torch.Tensor
    act_mean: torch.Tensor
    act_std: torch.Tensor
    delta_mean: torch.Tensor
    delta_std: torch.Tensor

    def __init__(self, obs_dim: int, act_dim: int, z_dim: int, hidden: Sequence[int] = (32, 32)):
        super().__init__()
        self.register_buffer("obs_mean", torch.zeros(obs_dim))
        self.register_buffer("obs_std", torch.ones(obs_dim))
        self.register_buffer("act_mean", torch.zeros(act_dim))
        self.register_buffer("act_std", torch.ones(act_dim))
        self.register_buffer("delta_mean", torch.zeros(obs_dim))
        self.register_buffer("delta_std", torch.ones(obs_dim))
        self.net = mlp(z_dim + obs_dim + act_dim, hidden, obs_dim)

    def forward(
        self, z_e: torch.Tensor, states: torch.Tensor, actions: torch.Tensor
    ) -> torch.Tensor:
        """Predicted normalised delta (..., obs_dim); z_e broadcastable to (..., z_dim)."""
        z_e = z_e.expand(*states.shape[:-1], z_e.shape[-1])
        s = (states - self.obs_mean) / self.obs_std
        a = (actions - self.act_mean) / self.act_std
        delta: torch.Tensor = self.net(torch.cat([z_e, s, a], dim=-1))
        return delta

    def normalised_delta(self, states: torch.Tensor, next_states: torch.Tensor) -> torch.Tensor:
        return (next_states - states - self.delta_mean) / self.delta_std
