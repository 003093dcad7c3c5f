from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from server.learning.algorithms import ALGORITHMS
from server.learning.data import OfflineData
from server.learning.presets import make_config
from server.learning.synthetic import synthetic_arrays
from server.learning.trainer import Cancelled, train
from tests.server.learning.budgets import SHORT

pytestmark = pytest.mark.slow

SMOKE = {"segment_length": 20}
METRICS = ("env_id_accuracy", "policy_id_accuracy", "club_mi", "value_r2", "value_spearman")


@pytest.mark.parametrize("algorithm", list(ALGORITHMS))
def test_every_algorithm_trains_end_to_end(tiny_data, algorithm):
    model = train(tiny_data, algorithm, make_config("smoke", SHORT), seed=0)
    assert set(model.metrics) == set(METRICS)
    assert all(math.isfinite(model.metrics[name]) for name in METRICS)
    spec = ALGORITHMS[algorithm]
    width = 8 * (model.config.model_members if spec.model_members else 1)
    assert model.env_centroids.shape == (tiny_data.num_variants, width)
    assert model.policy_centroids.shape == (tiny_data.num_policies, width)
    assert model.policy_ids == [100, 101, 102]
    losses = model.info["final_losses"]["representation"]
    assert all(math.isfinite(v) for v in losses.values())
    assert ("decoupling" in losses) == spec.min_mi
    assert ("completeness" in losses) == spec.max_mi


def weights(model) -> dict[str, torch.Tensor]:
    return {
        f"{name}.{key}": tensor
        for name, module in model.modules().items()
        for key, tensor in module.state_dict().items()
    }


def test_same_seed_same_weights_other_seed_other_weights(tiny_data):
    config = make_config("smoke", SHORT)
    first, second = (train(tiny_data, "pandr", config, seed=5) for _ in range(2))
    other = train(tiny_data, "pandr", config, seed=6)
    a, b, c = weights(first), weights(second), weights(other)
    assert all(torch.equal(a[key], b[key]) for key in a)
    assert first.metrics == second.metrics
    assert not torch.equal(a["value.net.0.weight"], c["value.net.0.weight"])


def test_training_leaves_the_global_rng_alone(tiny_data):
    torch.manual_seed(123)
    expected = torch.rand(3)
    torch.manual_seed(123)
    train(tiny_data, "pandr-no-mi", make_config("smoke", SHORT), seed=0)
    assert torch.equal(torch.rand(3), expected)


def test_progress_reports_every_stage_and_reaches_one(tiny_data):
    events: list[dict] = []
    train(tiny_data, "pandr", make_config("smoke", SHORT), seed=0, progress=events.append)
    assert {e["stage"] for e in events} == {"joint_pretraining", "representation", "value"}
    assert all(set(e) == {"stage", "step", "total", "fraction", "losses"} for e in events)
    fractions = [e["fraction"] for e in events]
    assert fractions == sorted(fractions) and fractions[-1] == pytest.approx(1.0)
    representation = [e for e in events if e["stage"] == "representation"]
    assert representation[-1]["step"] == representation[-1]["total"]
    assert "recovery" in representation[-1]["losses"]


def test_should_stop_cancels(tiny_data):
    calls = iter(range(1000))
    with pytest.raises(Cancelled, match="representation"):
        train(
            tiny_data,
            "pandr-no-mi",
            make_config("smoke", SMOKE),  # not SHORT: the 13th step is a representation one
            seed=0,
            should_stop=lambda: next(calls) >= 12,
        )


def test_pipeline_identifies_variants_and_policies():
    # A sanity check of the whole pipeline: env and policy are learnable here by design.
    data = OfflineData.from_arrays(
        synthetic_arrays(num_variants=5, num_policies=4, episodes_per_pair=6, episode_length=30)
    )
    overrides = {"segment_length": 30, "representation_steps": 300, "value_steps": 150}
    config = make_config("smoke", {**overrides, "batch_pairs": 32, "encoder_hidden": 32})
    model = train(data, "pandr-no-mi", config, seed=0)
    assert model.metrics["env_id_accuracy"] >= 0.9
    assert model.metrics["policy_id_accuracy"] >= 0.9
    assert model.metrics["value_r2"] > 0.5


def test_unknown_labels_are_left_out(tiny_arrays):
    arrays = dict(tiny_arrays)
    arrays["policy"] = arrays["policy"].copy()
    arrays["policy"][:3] = -1
    model = train(OfflineData.from_arrays(arrays), "pdvf", make_config("smoke", SHORT), seed=0)
    assert model.info["unusable_episodes"] == 3
    assert np.isfinite(model.metrics["env_id_accuracy"])


def test_env_only_club_gradient_trains(tiny_data):
    config = make_config("smoke", {**SHORT, "club_gradient": "env"})
    model = train(tiny_data, "pandr-no-max-mi", config, seed=0)
    assert math.isfinite(model.info["final_losses"]["representation"]["decoupling"])
