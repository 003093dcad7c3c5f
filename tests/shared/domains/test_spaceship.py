"""spaceship-charge: exact field, clipping, theta sampling, termination rules, reward."""

from __future__ import annotations

import math

import numpy as np
import pytest

from shared.domains import make_env
from shared.domains.spaceship import SpaceshipChargeEnv, charge_field, end_reason

CHARGES = np.array([[0.0, 0.0], [0.0, 5.0]])
DOOR = np.array([2.5, 5.0])


def fixed_theta_env(theta_deg: float) -> SpaceshipChargeEnv:
    env = make_env(
        "spaceship-charge", charge_angle_low_deg=theta_deg, charge_angle_high_deg=theta_deg
    )
    env.reset(seed=0)
    return env.unwrapped


def expected_next_position(position: np.ndarray, action: np.ndarray, theta: float) -> np.ndarray:
    strengths = 1.5 * np.array([np.cos(theta), np.sin(theta)])
    offsets = position - CHARGES
    distances = np.linalg.norm(offsets, axis=1)
    field = (strengths[:, None] * offsets / (distances**3 + 0.1)[:, None]).sum(axis=0)
    return position + (np.clip(action, -3, 3) + 5.0 * field) * 0.3**2 / 2


@pytest.mark.parametrize(
    ("position", "action", "theta_deg"),
    [((2.5, 0.2), (0.0, 3.0), 10.0), ((1.0, 4.0), (-1.0, 0.5), 200.0), ((0.5, 0.5), (9, -9), 45.0)],
)
def test_step_matches_the_exact_field(
    position: tuple[float, float], action: tuple[float, float], theta_deg: float
) -> None:
    env = fixed_theta_env(theta_deg)
    env.set_position(*position)
    observation, *_ = env.step(np.array(action, dtype=np.float32))
    expected = expected_next_position(np.array(position), np.array(action), math.radians(theta_deg))
    np.testing.assert_allclose(observation, expected, rtol=1e-12)


def test_action_is_clipped_to_three() -> None:
    clipped = fixed_theta_env(30.0).step(np.array([3.0, -3.0]))[0]
    huge = fixed_theta_env(30.0).step(np.array([100.0, -100.0]))[0]
    np.testing.assert_array_equal(clipped, huge)


def test_two_variants_move_the_ship_differently() -> None:
    action = np.array([0.5, 1.0], dtype=np.float32)
    first, second = fixed_theta_env(30.0), fixed_theta_env(120.0)
    for env in (first, second):
        env.set_position(1.0, 2.0)
    assert np.abs(first.step(action)[0] - second.step(action)[0]).max() > 1e-3


def test_theta_is_drawn_per_reset_within_the_variant_range() -> None:
    env = make_env("spaceship-charge", 4)  # [72, 90) degrees
    env.reset(seed=3)
    angles = [env.reset()[1]["charge_angle_deg"] for _ in range(200)]
    assert min(angles) >= 72.0 and max(angles) < 90.0
    assert max(angles) - min(angles) > 15.0
    again = make_env("spaceship-charge", 4)
    again.reset(seed=3)
    assert angles == [again.reset()[1]["charge_angle_deg"] for _ in range(200)]


def test_reset_starts_at_the_fixed_point_for_every_variant() -> None:
    for variant in (0, 9, 19):
        observation, info = make_env("spaceship-charge", variant).reset(seed=variant)
        np.testing.assert_array_equal(observation, [2.5, 0.2])
        assert info["params"] == make_env("spaceship-charge", variant).unwrapped._params


def test_same_seed_same_trajectory() -> None:
    def trajectory() -> list[np.ndarray]:
        env = make_env("spaceship-charge", 12)
        env.reset(seed=8)
        return [env.step(np.array([0.3, 2.5]))[0] for _ in range(10)]

    np.testing.assert_array_equal(trajectory(), trajectory())


@pytest.mark.parametrize(
    ("x", "y", "steps", "reason"),
    [
        (2.5, 5.01, 3, "door"),
        (0.0 - 1e-9, 2.0, 3, "wall"),
        (5.01, 2.0, 3, "wall"),
        (2.0, -0.01, 3, "wall"),
        (0.1, 0.1, 3, "charge"),
        (0.1, 4.9, 3, "charge"),
        (2.5, 2.5, 50, "time"),
        (2.5, 2.5, 49, None),
        (0.15, 0.15, 3, None),
    ],
)
def test_end_rules(x: float, y: float, steps: int, reason: str | None) -> None:
    assert end_reason(x, y, steps) == reason


def test_hovering_runs_out_the_clock_as_terminated_with_the_paid_reward() -> None:
    env = fixed_theta_env(30.0)
    position = np.array([2.5, 0.2])
    rewards = []
    for _ in range(50):
        hover = -5.0 * np.array(charge_field(*position, env.theta))
        position, reward, terminated, truncated, info = env.step(hover)
        rewards.append(reward)
        if terminated:
            break
    assert len(rewards) == 50 and not truncated and info["end_reason"] == "time"
    np.testing.assert_allclose(position, [2.5, 0.2], atol=1e-9)
    assert rewards[:-1] == [0.0] * 49
    assert rewards[-1] == pytest.approx(math.exp(-3 * 4.8))


def test_flying_out_through_the_door_pays_exp_minus_three_distance() -> None:
    env = fixed_theta_env(0.0)
    position, rewards = np.array([2.5, 0.2]), []
    terminated = False
    while not terminated:
        thrust = np.clip(-5.0 * np.array(charge_field(*position, env.theta)) + [0, 3], -3, 3)
        position, reward, terminated, truncated, info = env.step(thrust)
        rewards.append(reward)
    assert info["end_reason"] == "door" and not truncated and len(rewards) < 50
    assert rewards[-1] == pytest.approx(math.exp(-3 * np.linalg.norm(position - DOOR)))
    assert rewards[-1] == pytest.approx(math.exp(-3 * info["distance_to_door"]))
    assert rewards[-1] > 0.5 and sum(rewards[:-1]) == 0.0


def test_observations_stay_in_the_declared_box_under_extreme_actions() -> None:
    env = make_env("spaceship-charge", charge_angle_low_deg=0.0, charge_angle_high_deg=360.0)
    rng = np.random.default_rng(0)
    for episode in range(300):
        env.reset(seed=episode)
        terminated = False
        while not terminated:
            action = rng.choice([-3.0, 0.0, 3.0], size=2)
            observation, _, terminated, truncated, _ = env.step(action)
            assert env.observation_space.contains(observation)
            assert not truncated
