"""client.switching: at every state the member with the highest V(s, z_e, z_pi) acts."""

from __future__ import annotations

import numpy as np
import pytest

from client.switching import Member, SwitchingPolicy, pool
from shared.value import ValueConfig, ValueFunction


def distance_value() -> ValueFunction:
    """One head, V(s, z_e, z) = -|s - z| (z_e ignored): h = relu([s - z, z - s]), V = -sum."""
    config = ValueConfig(
        obs_dim=1, env_dim=1, policy_dim=1, hidden=(2,), heads=1, return_low=0.0, return_high=1.0
    )
    tensors = {
        "heads.0.obs_mean": np.zeros(1, np.float32),
        "heads.0.obs_std": np.ones(1, np.float32),
        # inputs [s, z_e, z]
        "heads.0.net.0.weight": np.array([[1.0, 0.0, -1.0], [-1.0, 0.0, 1.0]], np.float32),
        "heads.0.net.0.bias": np.zeros(2, np.float32),
        "heads.0.net.2.weight": np.array([[-1.0, -1.0]], np.float32),
        "heads.0.net.2.bias": np.zeros(1, np.float32),
    }
    return ValueFunction(config, tensors)


class Constant:
    def __init__(self, action: float) -> None:
        self.action = action

    def act(self, observations: np.ndarray) -> np.ndarray:
        return np.full((len(observations), 1), self.action)


def members() -> list[Member]:
    return [
        Member(10, np.array([1.0]), Constant(1.0)),
        Member(20, np.array([-1.0]), Constant(-1.0)),
    ]


def test_each_state_acts_with_the_member_v_rates_best_there() -> None:
    policy = SwitchingPolicy(distance_value(), np.zeros(1), members())
    actions = policy.act(np.array([[0.5], [-0.5], [2.0], [-3.0]]))
    assert actions.ravel().tolist() == [1.0, -1.0, 1.0, -1.0]
    policy.act(np.array([0.7]))  # one state
    assert policy.steps == {10: 3, 20: 2}
    assert policy.shares() == {"10": pytest.approx(0.6), "20": pytest.approx(0.4)}


def test_one_member_always_acts() -> None:
    policy = SwitchingPolicy(distance_value(), np.zeros(1), members()[1:])
    assert policy.act(np.array([[5.0], [-5.0]])).ravel().tolist() == [-1.0, -1.0]


def test_no_members_is_an_error() -> None:
    with pytest.raises(ValueError, match="at least one member"):
        SwitchingPolicy(distance_value(), np.zeros(1), [])


def test_pool_takes_the_highest_predicted_first() -> None:
    rows = [
        {"policy": p, "predicted_value": v} for p, v in ((1, 0.2), (2, 0.9), (3, 0.5), (4, 0.9))
    ]
    assert [r["policy"] for r in pool(rows, 3)] == [2, 4, 3]
    assert [r["policy"] for r in pool(rows, 10)] == [2, 4, 3, 1]
