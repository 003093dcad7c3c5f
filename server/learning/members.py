"""pandr-ce (ours): one model made of M pandr-c models that differ only by their seed.

The value heads of one pandr-c model share its z_e and z_pi encoders, so where the probe's
variant lies off the train variants their errors are shared, not spread (docs/learner.md,
pandr-c item 3). Members trained from their own seeds have their own encoders. The
combined model is an ordinary TrainedModel, so the service, the checkpoint and the client
need nothing new:

- z_e and z_pi are the members' embeddings concatenated (member m in columns
  [m * d, (m + 1) * d));
- V's heads are all members' heads, each reading only its member's columns (the other
  columns of its first layer are zero) and rescaled to one return range, so V (the heads'
  mean) is the mean of the members' predictions and the heads' spread includes the
  members' disagreement;
- the decoder is one MLP of the members' decoders side by side (block-diagonal, each
  member's input normalisation folded into its first layer), its output the tanh of the
  mean of their output pre-activations.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import cast

import torch
from torch import nn

from server.learning.encoders import EncoderStack, PolicyDecoder, SetEncoder
from server.learning.model import ModelSpec, TrainedModel
from server.learning.presets import TrainConfig
from server.learning.value import NeuralValue, ReturnNormaliser, ValueEnsemble, value_heads

SEED_STRIDE = 10_007
"""Member m of a job of seed s trains with seed s + m * SEED_STRIDE: member 0 is the plain
pandr-c model of seed s, and the members of seeds s and s + 1 share none."""


def member_seed(seed: int, member: int) -> int:
    return seed + member * SEED_STRIDE


def combine_members(
    members: Sequence[TrainedModel], algorithm: str, config: TrainConfig, seed: int
) -> TrainedModel:
    """One model whose embeddings, value and decoder are the members' side by side (it
    takes over the members' encoders; their value heads and decoders are copied)."""
    first = members[0]
    _check_compatible(members)
    count = len(members)
    normaliser = ReturnNormaliser(
        low=min(m.normaliser.low for m in members), high=max(m.normaliser.high for m in members)
    )
    spec = dataclasses.replace(
        first.spec,
        env_dim=first.spec.env_dim * count,
        policy_dim=first.spec.policy_dim * count,
        decoder_hidden=tuple(width * count for width in first.spec.decoder_hidden),
        value_heads=first.spec.value_heads * count,
        members=count,
    )
    return TrainedModel(
        algorithm=algorithm,
        config=config,
        spec=spec,
        env_encoder=EncoderStack([cast(SetEncoder, m.env_encoder) for m in members]),
        policy_encoder=EncoderStack([cast(SetEncoder, m.policy_encoder) for m in members]),
        policy_decoder=combined_decoder([m.policy_decoder for m in members], spec),
        value=combined_value(members, normaliser),
        normaliser=normaliser,
        variant_ids=list(first.variant_ids),
        policy_ids=list(first.policy_ids),
        env_centroids=torch.cat([m.env_centroids for m in members], dim=1),
        policy_centroids=torch.cat([m.policy_centroids for m in members], dim=1),
        metrics=_mean_metrics(members),
        info=_info(members, seed),
        policy_states=first.policy_states,
        policy_states_mask=first.policy_states_mask,
    ).eval()


def _check_compatible(members: Sequence[TrainedModel]) -> None:
    if len(members) < 2:
        raise ValueError(f"members: a combined model needs at least 2, got {len(members)}")
    first = members[0]
    for member in members[1:]:
        if member.spec.members != 1 or first.spec.members != 1:
            raise ValueError("members: each member is one trained model (members: 1)")
        if dataclasses.replace(member.spec, action_low=(), action_high=()) != dataclasses.replace(
            first.spec, action_low=(), action_high=()
        ):
            raise ValueError("members: every member must have the same architecture")
        if member.variant_ids != first.variant_ids or member.policy_ids != first.policy_ids:
            raise ValueError(
                "members: every member must be trained on the same variants and policies"
            )


def _linears(module: nn.Sequential) -> list[nn.Linear]:
    return [layer for layer in module if isinstance(layer, nn.Linear)]


@torch.no_grad()
def combined_value(members: Sequence[TrainedModel], normaliser: ReturnNormaliser) -> ValueEnsemble:
    """Every member's heads in one ensemble over the concatenated embeddings, each head
    predicting the return normalised on the common range."""
    first = value_heads(members[0].value)[0]
    obs, d_e, d_pi = first.obs_dim, first.env_dim, first.policy_dim
    count = len(members)
    hidden = _linears(cast(NeuralValue, first).net)[0].out_features
    heads = [
        (m, cast(NeuralValue, h))
        for m, model in enumerate(members)
        for h in value_heads(model.value)
    ]
    ensemble = ValueEnsemble(obs, d_e * count, d_pi * count, hidden, heads=len(heads))
    span = normaliser.high - normaliser.low
    for target, (m, head) in zip(ensemble.heads, heads, strict=True):
        target = cast(NeuralValue, target)
        target.load_state_dict(_padded_head(head, m, count))
        member = members[m].normaliser
        scale = (member.high - member.low) / span
        out = _linears(target.net)[-1]
        out.weight.mul_(scale)
        out.bias.mul_(scale).add_((member.low - normaliser.low) / span)
    return ensemble


def _padded_head(head: NeuralValue, member: int, count: int) -> dict[str, torch.Tensor]:
    """The head's state dict with its first layer widened to the concatenated inputs."""
    obs, d_e, d_pi = head.obs_dim, head.env_dim, head.policy_dim
    state = {key: value.clone() for key, value in head.state_dict().items()}
    weight = state["net.0.weight"]
    wide = weight.new_zeros(weight.shape[0], obs + count * (d_e + d_pi))
    wide[:, :obs] = weight[:, :obs]
    env_at, policy_at = obs + member * d_e, obs + count * d_e + member * d_pi
    wide[:, env_at : env_at + d_e] = weight[:, obs : obs + d_e]
    wide[:, policy_at : policy_at + d_pi] = weight[:, obs + d_e :]
    state["net.0.weight"] = wide
    return state


@torch.no_grad()
def combined_decoder(decoders: Sequence[PolicyDecoder], spec: ModelSpec) -> PolicyDecoder:
    """The members' decoders side by side (`spec`: the combined model's): hidden layers
    block-diagonal, the output the mean of their pre-activations (bounds: the first
    member's)."""
    count = len(decoders)
    combined = PolicyDecoder.from_config(spec.decoder_config())
    layers = [_linears(decoder.net) for decoder in decoders]
    target = _linears(combined.net)
    _first_layer(target[0], [d.obs_mean for d in decoders], [d.obs_std for d in decoders], layers)
    for depth in range(1, len(target) - 1):
        _block_diagonal(target[depth], [member[depth] for member in layers])
    out = target[-1]
    out.weight.copy_(torch.cat([member[-1].weight for member in layers], dim=1) / count)
    out.bias.copy_(torch.stack([member[-1].bias for member in layers]).mean(dim=0))
    return combined


def _first_layer(
    target: nn.Linear,
    means: Sequence[torch.Tensor],
    stds: Sequence[torch.Tensor],
    layers: Sequence[Sequence[nn.Linear]],
) -> None:
    """Member m's rows read the raw state (its normalisation folded in) and its z part."""
    obs = means[0].shape[0]
    target.weight.zero_()
    row = 0
    for m, member in enumerate(layers):
        weight, bias = member[0].weight, member[0].bias
        width, z = weight.shape[0], weight.shape[1] - obs
        state_weight = weight[:, :obs] / stds[m]
        target.weight[row : row + width, :obs] = state_weight
        target.weight[row : row + width, obs + m * z : obs + (m + 1) * z] = weight[:, obs:]
        target.bias[row : row + width] = bias - state_weight @ means[m]
        row += width


def _block_diagonal(target: nn.Linear, parts: Sequence[nn.Linear]) -> None:
    target.weight.zero_()
    row = col = 0
    for part in parts:
        rows, cols = part.weight.shape
        target.weight[row : row + rows, col : col + cols] = part.weight
        target.bias[row : row + rows] = part.bias
        row, col = row + rows, col + cols


def _mean_metrics(members: Sequence[TrainedModel]) -> dict[str, float]:
    """Each held-out metric as the members' mean: each member was scored on its own
    held-out episodes, which the other members may have trained on."""
    keys = members[0].metrics.keys()
    return {key: sum(m.metrics[key] for m in members) / len(members) for key in keys}


def _info(members: Sequence[TrainedModel], seed: int) -> dict[str, object]:
    first = members[0].info
    timings: dict[str, float] = {}
    steps: dict[str, float] = {}
    for member in members:
        for key, value in member.info.get("timings_s", {}).items():
            timings[key] = timings.get(key, 0.0) + value
        for key, value in member.info.get("step_s", {}).items():
            steps[key] = steps.get(key, 0.0) + value
    return {
        **{key: first[key] for key in ("excluded_variants", "excluded_policies") if key in first},
        "seed": seed,
        "member_seeds": [m.info.get("seed") for m in members],
        "members": [
            {
                key: m.info[key]
                for key in ("seed", "train_episodes", "heldout_episodes")
                if key in m.info
            }
            | {"metrics": {k: v if math.isfinite(v) else None for k, v in m.metrics.items()}}
            for m in members
        ],
        "final_losses": _mean_losses([m.info.get("final_losses", {}) for m in members]),
        "timings_s": timings,
        "step_s": steps,
    }


def _mean_losses(losses: Sequence[dict[str, dict[str, float]]]) -> dict[str, dict[str, float]]:
    """Per stage, each final loss as the members' mean."""
    return {
        stage: {key: sum(m[stage][key] for m in losses) / len(losses) for key in values}
        for stage, values in losses[0].items()
    }
