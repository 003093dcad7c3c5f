"""client.adaptation.verify_choice: switch away from the probe collector only where the
choice measures higher than the probe collector on the check's own episodes."""

from __future__ import annotations

import numpy as np

from client import rollout
from client.adaptation import Choice, RunOptions, select_online, verify_choice
from shared.domains import make_env

DOMAIN = "spaceship-charge"


class Constant:
    def __init__(self, *action: float) -> None:
        self.action = np.asarray(action, np.float32)

    def act(self, observations: np.ndarray) -> np.ndarray:
        return np.tile(self.action, (len(observations), 1))


def make():
    return make_env(DOMAIN, 15)


def check(chosen, probe, episodes: int = 2) -> tuple[Choice, dict | None]:
    return verify_choice(
        make,
        Choice(chosen, "collector", 7, 0, 0),
        (probe, 3),
        RunOptions(verify_episodes=episodes, seed=1),
    )


def test_the_check_keeps_whichever_of_the_two_measures_higher() -> None:
    east, west = Constant(3.0, 0.0), Constant(-3.0, 0.0)
    # the two policies differ on this variant, so one order switches and the other keeps
    assert rollout.evaluate(make, east, [0, 1]) != rollout.evaluate(make, west, [0, 1])
    one, first = check(east, west)
    other, second = check(west, east)
    assert first is not None and second is not None
    assert first["switched"] != second["switched"]
    for choice, record, chosen, probe in ((one, first, east, west), (other, second, west, east)):
        assert record["episodes"] == 2 and record["chosen"] == "collector"
        assert choice.extra_episodes == 4  # both rolled out twice
        if record["switched"]:
            assert record["chosen_return"] > record["probe_return"]
            assert choice.policy is chosen and choice.acted_with == "collector"
            assert choice.acting_policy == 7
        else:
            assert record["chosen_return"] <= record["probe_return"]
            assert choice.policy is probe and choice.acted_with == "probe"
            assert choice.acting_policy == 3


def test_a_tie_keeps_the_probe_collector() -> None:
    same = Constant(1.0, 1.0)
    choice, record = check(Constant(1.0, 1.0), same)
    assert record is not None and record["chosen_return"] == record["probe_return"]
    assert choice.policy is same and choice.acted_with == "probe"


def test_no_check_without_episodes_or_when_the_probe_collector_acts_already() -> None:
    chosen = Choice(Constant(3.0, 0.0), "collector", 7, 0, 5)
    untouched, record = verify_choice(make, chosen, (Constant(0.0, 0.0), 3), RunOptions())
    assert untouched is chosen and record is None
    kept = Choice(Constant(0.0, 0.0), "probe", 3, 0, 0)
    options = RunOptions(verify_episodes=3)
    assert verify_choice(make, kept, (kept.policy, 3), options) == (kept, None)


def test_online_selection_rolls_out_the_incumbent_beside_the_candidates() -> None:
    incumbent = Constant(-3.0, 0.0)
    other = Constant(3.0, 0.0)
    options = RunOptions(select="online", online_episodes=2)
    with_it = select_online(make, None, [], options, other, 7, incumbent=(incumbent, 3))
    without = select_online(make, None, [], options, other, 7)
    assert with_it.extra_episodes == 4 and without.extra_episodes == 2
    assert without.policy is other
    seeds = [900, 901]  # online selection's seeds at seed 0
    better = np.mean(rollout.evaluate(make, incumbent, seeds)) > np.mean(
        rollout.evaluate(make, other, seeds)
    )
    assert with_it.acted_with == ("probe" if better else "collector")
