"""The three MuJoCo domains: physics set from the parameters, determinism, observation shape."""

from __future__ import annotations

import pickle
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from domain_helpers import MUJOCO_DOMAINS, STOCK_ENVS, rollout

from shared.domains import get_domain, make_env

# Stock HalfCheetah-v5 appends MuJoCo's settotalmass warning to MUJOCO_LOG.TXT in the
# working directory: keep that out of the checkout.
pytestmark = pytest.mark.usefixtures("in_tmp_dir")

# Two grid variants per domain whose physics differ.
DIFFERENT_VARIANTS = {"ant-wind": (0, 10), "swimmer-fluid": (0, 10), "halfcheetah-mass": (0, 7)}


def stock_env(domain_name: str) -> gym.Env:
    env_id, kwargs = STOCK_ENVS[domain_name]
    return gym.make(env_id, **kwargs)


def step_from(env: gym.Env, qpos: np.ndarray, qvel: np.ndarray, action: np.ndarray) -> np.ndarray:
    env.reset(seed=0)
    env.unwrapped.set_state(qpos, qvel)
    return env.step(action)[0]


@pytest.mark.parametrize("domain_name", MUJOCO_DOMAINS)
def test_two_variants_step_differently_from_the_same_state(domain_name: str) -> None:
    first, second = (make_env(domain_name, v) for v in DIFFERENT_VARIANTS[domain_name])
    first.reset(seed=1)
    qpos, qvel = first.unwrapped.data.qpos.copy(), first.unwrapped.data.qvel.copy()
    action = np.full(first.action_space.shape, 0.5, dtype=np.float32)
    after_first = step_from(first, qpos, qvel, action)
    after_second = step_from(second, qpos, qvel, action)
    assert np.abs(after_first - after_second).max() > 1e-4


@pytest.mark.parametrize("domain_name", MUJOCO_DOMAINS)
def test_same_variant_and_seed_give_identical_trajectories(domain_name: str) -> None:
    first = rollout(make_env(domain_name, 3), seed=5, max_steps=200)
    second = rollout(make_env(domain_name, 3), seed=5, max_steps=200)
    np.testing.assert_array_equal(first[0], second[0])
    np.testing.assert_array_equal(first[1], second[1])


@pytest.mark.parametrize(
    ("domain_name", "stock_dim"), [("ant-wind", 27), ("swimmer-fluid", 8), ("halfcheetah-mass", 17)]
)
def test_observation_is_the_stock_observation(domain_name: str, stock_dim: int) -> None:
    env = make_env(domain_name, 2)
    assert env.observation_space.shape == stock_env(domain_name).observation_space.shape
    assert env.observation_space.shape == (stock_dim,) == (get_domain(domain_name).observation_dim,)
    observation, info = env.reset(seed=0)
    assert observation.shape == (stock_dim,)
    assert info["params"] == get_domain(domain_name).variant(2).params


@pytest.mark.parametrize("domain_name", MUJOCO_DOMAINS)
def test_variants_share_the_initial_state_distribution(domain_name: str) -> None:
    spec = get_domain(domain_name)
    first, last = make_env(domain_name, 0), make_env(domain_name, spec.variants[-1].id)
    for seed in (0, 11):
        np.testing.assert_array_equal(first.reset(seed=seed)[0], last.reset(seed=seed)[0])
    assert not np.array_equal(first.reset(seed=0)[0], first.reset(seed=11)[0])


@pytest.mark.parametrize("wind_angle_deg", [0.0, 90.0, 33.0])
def test_ant_wind_and_viscosity(wind_angle_deg: float) -> None:
    model = make_env("ant-wind", wind_angle_deg=wind_angle_deg).unwrapped.model
    angle = np.radians(wind_angle_deg)
    expected = [4 * np.cos(angle), 4 * np.sin(angle), 0.0]
    np.testing.assert_allclose(model.opt.wind, expected, atol=1e-12)
    assert model.opt.viscosity == 0.05
    assert model.opt.density == stock_env("ant-wind").unwrapped.model.opt.density


def test_swimmer_fluid() -> None:
    model = make_env("swimmer-fluid", 5).unwrapped.model  # 5 * 18 = 90 degrees
    np.testing.assert_allclose(model.opt.wind, [0.0, 0.1, 0.0], atol=1e-12)
    assert (model.opt.density, model.opt.viscosity) == (4000.0, 0.1)


def test_halfcheetah_damping_and_mass_scaling() -> None:
    stock = stock_env("halfcheetah-mass").unwrapped.model
    model = make_env("halfcheetah-mass", damping_scale=0.5, mass_scale=2.0).unwrapped.model
    np.testing.assert_array_equal(model.dof_damping[:3], stock.dof_damping[:3])
    np.testing.assert_allclose(model.dof_damping[3:], 0.5 * stock.dof_damping[3:])
    np.testing.assert_allclose(model.body_mass, 2.0 * stock.body_mass)
    np.testing.assert_allclose(model.body_inertia, 2.0 * stock.body_inertia)
    # mj_setConst ran: derived constants follow the new masses.
    np.testing.assert_allclose(model.body_subtreemass, 2.0 * stock.body_subtreemass)


def test_neutral_halfcheetah_is_bitwise_stock_halfcheetah() -> None:
    model = make_env("halfcheetah-mass").unwrapped.model
    stock = stock_env("halfcheetah-mass").unwrapped.model
    for name in ("body_mass", "body_inertia", "body_subtreemass", "dof_damping", "actuator_acc0"):
        np.testing.assert_array_equal(getattr(model, name), getattr(stock, name), err_msg=name)
    ours = rollout(make_env("halfcheetah-mass"), seed=2, max_steps=100)
    theirs = rollout(stock_env("halfcheetah-mass"), seed=2, max_steps=100)
    np.testing.assert_array_equal(ours[0], theirs[0])
    np.testing.assert_array_equal(ours[1], theirs[1])


def test_halfcheetah_writes_no_mujoco_log(tmp_path: Path) -> None:
    make_env("halfcheetah-mass", 1)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("domain_name", MUJOCO_DOMAINS)
def test_pickled_env_keeps_its_physics(domain_name: str) -> None:
    env = make_env(domain_name, 6).unwrapped
    copy = pickle.loads(pickle.dumps(env))
    assert copy._params == env._params
    for name in ("dof_damping", "body_mass"):
        np.testing.assert_array_equal(getattr(copy.model, name), getattr(env.model, name))
    np.testing.assert_array_equal(copy.model.opt.wind, env.model.opt.wind)


def test_mass_scale_changes_the_motion() -> None:
    light = rollout(make_env("halfcheetah-mass", mass_scale=0.5), seed=3, max_steps=50)
    heavy = rollout(make_env("halfcheetah-mass", mass_scale=2.0), seed=3, max_steps=50)
    assert np.abs(light[0][-1] - heavy[0][-1]).max() > 1e-3
