"""shared.policy.ActorMixture: the weighted mean of collectors' actions, stored as one file."""

from __future__ import annotations

import json

import numpy as np
import pytest

from shared.policy import (
    MIXTURE_KIND,
    Actor,
    ActorConfig,
    ActorMixture,
    actor_from_safetensors,
    mixture_to_safetensors,
)


def _actor(seed: int, low: float = -1.0, high: float = 1.0) -> Actor:
    config = ActorConfig(obs_dim=3, act_dim=2, action_low=(low, low), action_high=(high, high))
    rng = np.random.default_rng(seed)
    tensors = {
        name: rng.normal(size=shape).astype(np.float32)
        for name, shape in config.layer_shapes().items()
    }
    return Actor(config, tensors)


def test_a_stored_mixture_acts_as_the_clipped_weighted_mean_of_its_members() -> None:
    members = [_actor(0), _actor(1)]
    blob, architecture = mixture_to_safetensors(members, [0.25, 0.75])
    assert architecture["kind"] == MIXTURE_KIND
    json.dumps(architecture)  # a policy's architecture is JSON
    loaded = actor_from_safetensors(blob, architecture)
    assert isinstance(loaded, ActorMixture)
    obs = np.random.default_rng(2).normal(size=(50, 3)) * 3
    expected = np.clip(0.25 * members[0].act(obs) + 0.75 * members[1].act(obs), -1, 1)
    np.testing.assert_allclose(loaded.act(obs), expected, rtol=0, atol=1e-12)
    # one observation keeps its shape, as an actor's does
    assert loaded.act(obs[0]).shape == members[0].act(obs[0]).shape == (2,)


def test_a_one_hot_mixture_is_its_member_and_bad_weights_are_refused() -> None:
    members = [_actor(3), _actor(4)]
    obs = np.random.default_rng(5).normal(size=(20, 3))
    low, high = np.full(2, -1.0), np.full(2, 1.0)
    vertex = ActorMixture(members, [0.0, 1.0], low, high)
    np.testing.assert_array_equal(vertex.act(obs), members[1].act(obs))
    with pytest.raises(ValueError, match="sum to 1"):
        ActorMixture(members, [0.5, 0.6], low, high)
    with pytest.raises(ValueError, match=">= 0"):
        ActorMixture(members, [1.5, -0.5], low, high)
    with pytest.raises(ValueError, match="one weight per member"):
        ActorMixture(members, [1.0], low, high)
