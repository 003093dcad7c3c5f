"""Acting by switching among training collectors (ours, pandr-c's `adapt_act="switching"`).

At every state the client acts with the own policy of the member whose V(s, z_e, z_pi_k)
is highest: generalised policy improvement (Barreto et al., 2017, "Successor features
for transfer in reinforcement learning"). If V were each member's exact value in this
variant, the switching policy would return at least as much as the best member from every
state; with a learned V it is the value function's state-by-state judgement rather than
one pick at s_0. The members are the `pool` collectors V ranks highest at the initial
states for the probe's z_e: their own networks act, so no decoder error enters.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from shared.value import ValueFunction


@dataclass
class Member:
    policy_id: int
    z_pi: np.ndarray
    policy: Any  # anything with act(observations (N, obs)) -> (N, act)


@dataclass
class SwitchingPolicy:
    """`act(observations)` for a batch of states: each row acts with its best member."""

    value: ValueFunction
    z_e: np.ndarray
    members: list[Member]
    kappa: float = 0.0
    # how many rows each member acted for, over the policy's life (reported by client run)
    steps: dict[int, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.members:
            raise ValueError("switching: at least one member policy is needed")
        self._z = np.stack([np.asarray(m.z_pi, dtype=np.float64) for m in self.members])

    def choose(self, observations: np.ndarray) -> np.ndarray:
        """(N,) index of the best member at each row of observations (N, obs)."""
        bound = self.value.bound(observations, self.z_e, self._z, self.kappa)
        return np.argmax(bound, axis=1)

    def act(self, observations: np.ndarray) -> np.ndarray:
        observations = np.atleast_2d(np.asarray(observations, dtype=np.float64))
        best = self.choose(observations)
        actions: np.ndarray | None = None
        for index in np.unique(best):
            rows = best == index
            member = self.members[int(index)]
            chosen = np.asarray(member.policy.act(observations[rows]), dtype=np.float64)
            if actions is None:
                actions = np.zeros((observations.shape[0], chosen.shape[1]))
            actions[rows] = chosen
            self.steps[member.policy_id] = self.steps.get(member.policy_id, 0) + int(rows.sum())
        assert actions is not None
        return actions

    def shares(self) -> dict[str, float]:
        """Each member's share of the steps acted so far (policy id -> fraction)."""
        total = sum(self.steps.values())
        return {str(k): v / total for k, v in sorted(self.steps.items())} if total else {}


def pool(policies: Sequence[dict[str, Any]], size: int) -> list[dict[str, Any]]:
    """The `size` rows of /adapt's `policies` with the highest predicted value (the first is
    the V-ranked collector); ties keep the server's order."""
    order = sorted(range(len(policies)), key=lambda i: (-policies[i]["predicted_value"], i))
    return [policies[i] for i in order[:size]]
