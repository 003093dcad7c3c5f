from __future__ import annotations

import json

import pytest

from server.learning.algorithms import ALGORITHMS, get_algorithm
from server.learning.presets import PRESETS, TrainConfig, make_config

NAMES = (
    "pandr", "pdvf", "pdvf-cer", "pdvf-naga",
    "pandr-no-mi", "pandr-qa", "pandr-no-min-mi", "pandr-no-max-mi", "pandr-c", "pandr-com",
    "pandr-ce", "pandr-cm",
)  # fmt: skip


def test_table_has_the_eight_paper_algorithms_and_ours():
    assert tuple(ALGORITHMS) == NAMES


def test_switches_follow_the_ablation_table():
    rows = {
        name: (s.env_representation, s.value, s.min_mi, s.max_mi) for name, s in ALGORITHMS.items()
    }
    assert rows["pandr"] == ("contrastive", "neural", True, True)
    assert rows["pdvf"] == ("dynamics", "quadratic", False, False)
    assert rows["pdvf-cer"] == ("contrastive", "quadratic", False, False)
    assert rows["pdvf-naga"] == ("dynamics", "neural", False, False)
    assert rows["pandr-no-mi"] == ("contrastive", "neural", False, False)
    assert rows["pandr-qa"] == ("contrastive", "quadratic", True, True)
    assert rows["pandr-no-min-mi"] == ("contrastive", "neural", False, True)
    assert rows["pandr-no-max-mi"] == ("contrastive", "neural", True, False)
    assert rows["pandr-cm"] == rows["pandr-ce"] == rows["pandr-com"] == rows["pandr-c"]
    assert rows["pandr-c"] == rows["pandr"]
    conservative = [n for n, s in ALGORITHMS.items() if s.conservative]
    assert conservative == ["pandr-c", "pandr-com", "pandr-ce", "pandr-cm"]
    assert [n for n, s in ALGORITHMS.items() if s.world_model] == ["pandr-cm"]
    assert [n for n, s in ALGORITHMS.items() if s.adversarial_value] == ["pandr-com"]
    assert [n for n, s in ALGORITHMS.items() if s.model_members] == ["pandr-ce"]
    assert get_algorithm("pdvf").adaptation == "closed_form"
    assert get_algorithm("pandr").adaptation == "gradient_ascent"


def test_unknown_algorithm_is_named_in_the_error():
    with pytest.raises(ValueError, match="unknown algorithm 'maml'"):
        get_algorithm("maml")


def test_paper_preset_carries_the_appendix_values():
    config = make_config("paper")
    assert (config.representation_steps, config.value_steps) == (3000, 3000)
    assert (config.lr_policy, config.lr_env, config.lr_club, config.lr_completeness) == (
        0.01, 0.001, 0.005, 0.005,
    )  # fmt: skip
    assert (config.alpha, config.beta) == (1000.0, 1.0)
    assert (config.env_dim, config.policy_dim, config.joint_dim) == (8, 8, 8)
    assert (config.lr_value, config.value_batch, config.adapt_steps) == (0.005, 128, 100)


def test_overrides_and_json_round_trip():
    config = make_config("smoke", {"alpha": 3.0, "decoder_hidden": [32, 16]})
    assert config.alpha == 3.0 and config.decoder_hidden == (32, 16)
    assert config.representation_steps == PRESETS["smoke"]["representation_steps"]
    text = json.dumps(config.to_json())
    assert TrainConfig.from_json(json.loads(text)) == config


def test_bad_overrides_are_rejected():
    with pytest.raises(ValueError, match="unknown keys"):
        make_config("smoke", {"learning_rate": 1.0})
    with pytest.raises(ValueError, match="gamma"):
        make_config("smoke", {"gamma": 0.0})
    with pytest.raises(ValueError, match="unknown preset"):
        make_config("huge")


def test_club_gradient_switch_is_validated():
    assert make_config("smoke", {"club_gradient": "env"}).club_gradient == "env"
    with pytest.raises(ValueError, match="club_gradient"):
        make_config("smoke", {"club_gradient": "policy"})
