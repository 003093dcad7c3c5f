"""The preset table keeps the paper's structure and the promised scales."""

from __future__ import annotations

import pytest

from client.collect.presets import PPO_SETTINGS, PRESETS, get_preset, ppo_settings
from shared.domains import DOMAINS


def test_every_preset_covers_every_domain_with_positive_budgets() -> None:
    assert list(PRESETS) == ["smoke", "quick", "bench", "paper"]
    for preset in PRESETS.values():
        assert set(preset.ppo_steps) == set(DOMAINS), preset.name
        assert min(preset.ppo_steps.values()) > 0 and preset.episodes_per_pair >= 1


def test_presets_grow_and_paper_has_the_paper_scale() -> None:
    for domain in DOMAINS:
        steps = [PRESETS[name].steps_for(domain) for name in ("smoke", "quick", "bench", "paper")]
        assert steps == sorted(steps), domain
    paper = get_preset("paper")
    assert paper.episodes_per_pair == 50 and min(paper.ppo_steps.values()) >= 1_000_000
    assert get_preset("smoke").episodes_per_pair <= 2


def test_domain_specific_ppo_settings() -> None:
    assert set(PPO_SETTINGS) == set(DOMAINS)
    assert ppo_settings("swimmer-fluid").gamma == pytest.approx(0.9999)
    ship = ppo_settings("spaceship-charge")
    assert ship.vec_env == "spaceship" and ship.shaped_reward
    assert not any(ppo_settings(d).shaped_reward for d in DOMAINS if d != "spaceship-charge")
    for settings in PPO_SETTINGS.values():
        assert (settings.n_envs * settings.n_steps) % settings.batch_size == 0
    with pytest.raises(ValueError, match="preset"):
        get_preset("huge")
