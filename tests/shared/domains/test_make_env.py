"""make_env and variant_params: resolving variants and params, rejecting bad input by name."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import pytest

from shared.domains import DOMAINS, get_domain, make_env, register_domains, variant_params


def test_no_variant_no_params_gives_the_catalogue_defaults(domain: str) -> None:
    assert variant_params(domain) == get_domain(domain).param_defaults


def test_angle_domain_defaults_are_variant_zero() -> None:
    for name in ("spaceship-charge", "ant-wind", "swimmer-fluid"):
        assert variant_params(name) == get_domain(name).variant(0).params


def test_variant_gives_its_grid_params(domain: str) -> None:
    for variant in get_domain(domain).variants:
        assert variant_params(domain, variant.id) == variant.params


def test_explicit_params_override_the_variant() -> None:
    params = variant_params("halfcheetah-mass", 2, mass_scale=1.5)
    assert params == {"damping_scale": 0.7, "mass_scale": 1.5}
    env = make_env("halfcheetah-mass", 2, mass_scale=1.5)
    assert env.reset(seed=0)[1]["params"] == params


def test_off_grid_param_reaches_the_env() -> None:
    env = make_env("swimmer-fluid", fluid_angle_deg=33.0)
    assert env.unwrapped.model.opt.wind[1] == pytest.approx(0.1 * math.sin(math.radians(33.0)))
    assert env.reset(seed=0)[1]["params"] == {"fluid_angle_deg": 33.0}


def test_halfcheetah_partial_params_default_the_rest() -> None:
    assert variant_params("halfcheetah-mass", damping_scale=0.3) == {
        "damping_scale": 0.3,
        "mass_scale": 1.0,
    }


@pytest.mark.parametrize(
    ("args", "kwargs", "named"),
    [
        (("pong",), {}, "domain"),
        (("ant-wind", 20), {}, "variant"),
        (("ant-wind", -1), {}, "variant"),
        (("ant-wind", "3"), {}, "variant"),
        (("ant-wind", True), {}, "variant"),
        (("halfcheetah-mass", 13), {}, "variant"),
        (("ant-wind",), {"wind_speed": 3.0}, "wind_speed"),
        (("ant-wind",), {"fluid_angle_deg": 3.0}, "fluid_angle_deg"),
        (("swimmer-fluid",), {"fluid_angle_deg": math.nan}, "fluid_angle_deg"),
        (("swimmer-fluid",), {"fluid_angle_deg": math.inf}, "fluid_angle_deg"),
        (("swimmer-fluid",), {"fluid_angle_deg": "33"}, "fluid_angle_deg"),
        (("swimmer-fluid",), {"fluid_angle_deg": 1e6}, "fluid_angle_deg"),
        (("halfcheetah-mass",), {"mass_scale": 0.0}, "mass_scale"),
        (("halfcheetah-mass",), {"damping_scale": -1.0}, "damping_scale"),
        (("halfcheetah-mass",), {"damping_scale": True}, "damping_scale"),
        (("spaceship-charge", 5), {"charge_angle_high_deg": 10.0}, "charge_angle_high_deg"),
    ],
)
def test_bad_input_raises_value_error_naming_the_field(
    args: tuple[object, ...], kwargs: dict[str, object], named: str
) -> None:
    with pytest.raises(ValueError, match=named):
        variant_params(*args, **kwargs)
    with pytest.raises(ValueError, match=named):
        make_env(*args, **kwargs)


def test_registration_is_idempotent_and_uses_the_catalogue_lengths() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        register_domains()
        register_domains()
    for name, spec in DOMAINS.items():
        registered = gym.spec(spec.env_id)
        expected = None if name == "spaceship-charge" else spec.episode_length
        assert registered.max_episode_steps == expected


def test_gym_make_by_id_builds_the_same_env() -> None:
    register_domains()
    env = gym.make("pandr/AntWind-v0", wind_angle_deg=54.0)
    assert env.reset(seed=0)[1]["params"] == variant_params("ant-wind", 3)
    assert env.spec is not None and env.spec.max_episode_steps == 256
