from __future__ import annotations

import numpy as np
import pytest
import torch

from server.learning.data import (
    OfflineData,
    SegmentSampler,
    TransitionTable,
    heldout_split,
    policy_segments,
)


def hand_arrays() -> dict[str, np.ndarray]:
    # Episodes of 2, 0 and 4 steps; obs rows = sum(T + 1) = 9.
    return {
        "observations": np.arange(18, dtype=np.float32).reshape(9, 2),
        "actions": np.zeros((6, 1), np.float32),
        "rewards": np.array([1, 2, 3, 4, 5, 6], np.float32),
        "lengths": np.array([2, 0, 4]),
        "variant": np.array([7, 3, 7]),
        "policy": np.array([5, 5, -1]),
        "episode_id": np.array([10, 11, 12]),
        "terminated": np.array([True, False, True]),
    }


def test_index_maps_and_initial_states():
    data = OfflineData.from_arrays(hand_arrays())
    assert data.variant_ids == (3, 7)
    assert data.variant_index.tolist() == [1, 0, 1]
    assert data.policy_ids == (5,)
    assert data.policy_index.tolist() == [0, 0, -1]
    # Episode 1's s_0 is observation row offsets[1] + 1 = 3; episode 2's is 2 + 2 = 4.
    assert data.initial_states().tolist() == [[0, 1], [6, 7], [8, 9]]
    assert data.usable_episodes().tolist() == [0]


def test_monte_carlo_returns():
    data = OfflineData.from_arrays(hand_arrays())
    assert data.episode_returns(1.0).tolist() == [3.0, 0.0, 18.0]
    assert data.returns_to_go(1.0).tolist() == [3.0, 2.0, 18.0, 15.0, 11.0, 6.0]
    # 3 + 0.5 * 4 + 0.25 * 5 + 0.125 * 6 = 7
    np.testing.assert_allclose(data.returns_to_go(0.5), [2.0, 2.0, 7.0, 8.0, 8.0, 6.0])


def test_shape_mismatch_is_rejected():
    arrays = hand_arrays()
    arrays["observations"] = arrays["observations"][:-1]
    with pytest.raises(ValueError, match="observations has 8 rows"):
        OfflineData.from_arrays(arrays)
    arrays = hand_arrays()
    del arrays["terminated"]
    with pytest.raises(ValueError, match="missing arrays"):
        OfflineData.from_arrays(arrays)


def test_heldout_split_is_per_pair_disjoint_and_seeded(tiny_data):
    train, held = heldout_split(tiny_data, 0.2, seed=3)
    again_train, again_held = heldout_split(tiny_data, 0.2, seed=3)
    assert np.array_equal(train, again_train) and np.array_equal(held, again_held)
    assert not set(train) & set(held)
    assert len(train) + len(held) == tiny_data.num_episodes
    pair = tiny_data.variant_index * 10 + tiny_data.policy_index
    # 5 episodes per pair -> one held out from each of the 9 pairs.
    assert sorted(np.unique(pair[held], return_counts=True)[1].tolist()) == [1] * 9


def test_segments_stay_in_one_episode_and_mask_padding(tiny_data):
    sampler = SegmentSampler(tiny_data, tiny_data.usable_episodes(), segment_length=20, seed=0)
    table = TransitionTable(tiny_data)
    episodes = np.arange(tiny_data.num_episodes)
    rows, mask = sampler.segment_rows(episodes)
    segments = table.gather(rows, mask)
    lengths = tiny_data.lengths
    assert segments.states.shape == (len(episodes), 20, tiny_data.obs_dim)
    assert mask.sum(axis=1).tolist() == np.minimum(lengths, 20).tolist()
    step_episode = tiny_data.step_episode()
    assert np.all(step_episode[rows] == episodes[:, None])
    # Within a segment, s' of step j is s of step j + 1 (valid steps only).
    valid_pairs = mask[:, 1:]
    np.testing.assert_allclose(
        segments.next_states[:, :-1][valid_pairs], segments.states[:, 1:][valid_pairs], atol=1e-5
    )


def test_positive_comes_from_same_variant_other_policy(tiny_data):
    sampler = SegmentSampler(tiny_data, tiny_data.usable_episodes(), segment_length=20, seed=1)
    pairs = sampler.random_pairs(200)
    positives = sampler.from_variants_other_policy(pairs)
    assert np.all(tiny_data.variant_index[positives] == sampler.pair_variant[pairs])
    assert np.all(tiny_data.policy_index[positives] != sampler.pair_policy[pairs])
    behaviour = sampler.from_pairs(pairs)
    recovery = sampler.from_policies_other_episode(pairs, behaviour)
    assert np.all(tiny_data.policy_index[recovery] == sampler.pair_policy[pairs])
    assert np.all(recovery != behaviour)


def test_policy_segments_are_each_policys_own_states_and_leave_the_sampler_alone(tiny_data):
    episodes = tiny_data.usable_episodes()
    without_last = episodes[tiny_data.policy_index[episodes] != tiny_data.num_policies - 1]
    sampler = SegmentSampler(tiny_data, without_last, segment_length=20, seed=3)
    state = sampler.rng.bit_generator.state
    table = TransitionTable(tiny_data)
    states, mask = policy_segments(sampler, table, per_policy=3, seed=0)
    assert sampler.rng.bit_generator.state == state  # training's draws are unchanged
    assert states.shape == (tiny_data.num_policies, 3, 20, tiny_data.obs_dim)
    assert mask.shape == (tiny_data.num_policies, 3, 20)
    assert not mask[-1].any()  # no training episode of that policy: nothing to encode
    for policy in range(tiny_data.num_policies - 1):
        own = np.flatnonzero(tiny_data.policy_index == policy)
        visited = np.concatenate(
            [
                tiny_data.observations[tiny_data.offsets[e] + e : tiny_data.offsets[e + 1] + e]
                for e in own
            ]
        )
        rows = states[policy][mask[policy]].numpy()
        assert rows.shape[0] > 0
        assert all(np.isclose(visited, row).all(axis=1).any() for row in rows)
    again = policy_segments(sampler, table, per_policy=3, seed=0)
    assert torch.equal(again[0], states) and torch.equal(again[1], mask)
