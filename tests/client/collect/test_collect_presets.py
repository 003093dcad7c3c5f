"""The preset table keeps the paper's structure and the promised scales."""

from __future__ import annotations

import pytest

from client.collect.presets import PPO_SETTINGS, PRESETS, get_preset, ppo_settings
from shared.domains import DOMAINS


def test_every_preset_covers_every_domain_with_positive_budgets() -> None:
    assert list(PRESETS) == [
        "smoke",
        "quick",
        "bench",
        "bench-snapshots",
        "bench-mixtures",
        "paper",
    ]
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


def test_mujoco_collectors_normalise_and_spaceship_keeps_its_settings() -> None:
    for domain in ("swimmer-fluid", "halfcheetah-mass", "ant-wind"):
        assert ppo_settings(domain).normalize and ppo_settings(domain).to_json()["normalize"]
    # The JSON spaceship collectors were stored with: the resume check compares it as is.
    assert ppo_settings("spaceship-charge").to_json() == {
        "n_envs": 256,
        "n_steps": 32,
        "batch_size": 4096,
        "n_epochs": 2,
        "learning_rate": 0.004,
        "linear_decay": True,
        "gamma": 0.999,
        "gae_lambda": 0.95,
        "clip_range": 0.2,
        "ent_coef": 0.0,
        "vf_coef": 0.5,
        "max_grad_norm": 0.5,
        "log_std_init": 0.0,
        "hidden": [32, 32],
        "vec_env": "spaceship",
        "shaped_reward": True,
        "kernels": "lean",
    }


def test_bench_snapshots_keeps_bench_collectors_and_its_episode_budget() -> None:
    bench, snaps = get_preset("bench"), get_preset("bench-snapshots")
    assert snaps.ppo_steps == bench.ppo_steps and bench.snapshots == 0 and snaps.snapshots == 3
    for spec in DOMAINS.values():
        train = len(spec.train_variants)
        episodes = train * train * bench.episodes_per_pair
        assert train * train * (1 + snaps.snapshots) * snaps.episodes_per_pair == episodes
    assert bench.gate_fraction == 0.5 and get_preset("smoke").gate_fraction == 0.0
