"""benchmarks/model_ensemble.py: how the members' predictions become one pick, and what
the summary compares."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks import model_ensemble
from shared.value import ValueConfig, ValueFunction


def test_mean_and_rank_picks_can_differ_when_one_member_has_a_wider_scale() -> None:
    # Member 0 prefers column 0 by a wide margin, members 1 and 2 prefer column 1 narrowly:
    # the mean follows the wide member, the mean rank the majority.
    predicted = np.array([[10.0, 0.0, 1.0], [0.0, 0.2, 0.1], [0.0, 0.2, 0.1]])
    assert model_ensemble.picks(predicted) == {"mean": 0, "rank": 1}


def row(single: float, members: list[float], mean: float, rank: float) -> dict:
    return {
        "probe": 0.0,
        "single": single,
        "members": members,
        "mean": mean,
        "rank": rank,
        "perfect": 1.0,
        "spearman": [0.5, float("nan")],
        "spearman_mean": 0.25,
    }


def test_summary_gives_paired_differences_against_one_model() -> None:
    rows = [row(0.5, [0.4, 0.6], 0.7, 0.5), row(0.3, [0.2, 0.4], 0.5, 0.3)]
    out = model_ensemble.summary(rows, members_n=2)
    assert out["cases"] == 2
    assert out["single"] == pytest.approx(0.4) and out["perfect"] == 1.0
    assert out["mean-single"] == {"mean": pytest.approx(0.2), "se": pytest.approx(0.0)}
    assert out["rank-single"]["mean"] == pytest.approx(0.0)
    assert out["per_member"] == pytest.approx([0.3, 0.5])
    assert out["spearman_member"] == pytest.approx(0.5)  # an undefined correlation is skipped
    assert out["spearman_ensemble"] == pytest.approx(0.25)


def test_by_size_averages_the_pick_over_every_subset_of_members() -> None:
    # Two members: member 0 picks column 0 (return 1), member 1 column 1 (return 0); both
    # together average to column 0 (0.6 against 0.5).
    rows = [{"predicted": [[1.0, 0.0], [0.2, 0.5]], "realised": [1.0, 0.0]}]
    assert model_ensemble.by_size(rows, 2) == {"1": 0.5, "2": 1.0}


def peaked(peak: float) -> ValueFunction:
    """A real one-head V that is -|z_pi - peak| (two ReLU units: z - peak, peak - z)."""
    config = ValueConfig(
        heads=1, obs_dim=1, env_dim=1, policy_dim=1, hidden=(2,), return_low=0, return_high=1
    )
    tensors = {
        "heads.0.obs_mean": np.zeros(1),
        "heads.0.obs_std": np.ones(1),
        "heads.0.net.0.weight": np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]]),
        "heads.0.net.0.bias": np.array([-peak, peak]),
        "heads.0.net.2.weight": np.array([[-1.0, -1.0]]),
        "heads.0.net.2.bias": np.zeros(1),
    }
    return ValueFunction(config, tensors)


def test_the_mixture_weight_is_where_the_members_mean_value_is_highest() -> None:
    # The pair's centroids at 1 and 0, so the weight of the first is z itself: one member
    # peaked at 0.3 gives 0.3; with a second peaked at 0.6 the mean is flat in between.
    def member(peak: float) -> model_ensemble.Member:
        return model_ensemble.Member(
            value=peaked(peak),
            z_e=np.zeros(1),
            centroids={1: np.array([1.0]), 2: np.array([0.0])},
            predicted=np.zeros(2),
        )

    states = np.zeros((1, 1))
    assert model_ensemble.mixture_weight([member(0.3)], (1, 2), states) == pytest.approx(0.3)
    both = model_ensemble.mixture_weight([member(0.3), member(0.6)], (1, 2), states)
    assert 0.3 <= both <= 0.6
    far = model_ensemble.mixture_weight([member(1.5)], (1, 2), states)
    assert far == 1.0  # beyond the segment: its end, the first collector itself
