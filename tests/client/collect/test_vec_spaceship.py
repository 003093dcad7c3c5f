"""The batched numpy spaceship gives the gymnasium env's transitions."""

from __future__ import annotations

import math

import numpy as np

from client.collect.vec_spaceship import SpaceshipVecEnv
from shared.domains import make_env


def _compare_episode(variant: int, seed: int, rng: np.random.Generator) -> tuple[int, str]:
    env = make_env("spaceship-charge", variant)
    vec = SpaceshipVecEnv(1, variant)
    observation, _ = env.reset(seed=seed)
    np.testing.assert_array_equal(vec.reset()[0], observation)
    vec.thetas[0] = env.unwrapped.theta
    for step in range(1, 60):
        # Upward-biased thrust beyond the box: episodes reach the door, walls and clipping.
        action = (rng.uniform(-4.0, 4.0, size=2) + (0.0, 2.0)).astype(np.float32)
        observation, reward, terminated, truncated, info = env.step(action)
        vec.step_async(action[None])
        vec_observation, vec_reward, vec_done, vec_info = vec.step_wait()
        assert not truncated
        assert bool(vec_done[0]) == terminated, (variant, seed, step)
        if terminated:
            np.testing.assert_allclose(
                vec_info[0]["terminal_observation"], observation, rtol=0, atol=1e-12
            )
            assert math.isclose(vec_reward[0], reward, rel_tol=1e-6, abs_tol=1e-12)
            return step, info["end_reason"]
        np.testing.assert_allclose(vec_observation[0], observation, rtol=0, atol=1e-12)
        assert vec_reward[0] == 0.0 == reward
    raise AssertionError("episode did not end in 60 steps")


def test_same_transitions_as_the_gymnasium_env() -> None:
    rng = np.random.default_rng(0)
    reasons = set()
    for variant in (0, 4, 9, 13, 17):
        for seed in range(12):
            _, reason = _compare_episode(variant, seed, rng)
            reasons.add(reason)
    assert {"door", "wall"} <= reasons


def test_shaped_reward_is_minus_three_times_the_distance_and_ships_restart() -> None:
    vec = SpaceshipVecEnv(4, 2, shaped=True, seed=1)
    vec.reset()
    vec.positions[:] = (2.5, 0.05)
    down = np.tile([0.0, -3.0], (4, 1))  # into the floor
    observations, rewards, dones, infos = vec.step(down)
    assert dones.all()
    ends = np.stack([info["terminal_observation"] for info in infos])
    distance = np.hypot(ends[:, 0] - 2.5, ends[:, 1] - 5.0)
    np.testing.assert_allclose(rewards, -3.0 * distance, rtol=1e-6)
    np.testing.assert_array_equal(observations, np.tile([2.5, 0.2], (4, 1)))
    assert (vec.steps == 0).all()


def test_fifty_steps_end_the_episode_as_terminal() -> None:
    vec = SpaceshipVecEnv(2, 0, seed=0)
    vec.reset()
    vec.positions[:] = (2.5, 2.5)
    vec.thetas[:] = 0.0
    dones = np.zeros(2, dtype=bool)
    for _ in range(50):
        vec.positions[:] = (2.5, 2.5)  # hold the ships mid-room
        _, rewards, dones, infos = vec.step(np.zeros((2, 2)))
    assert dones.all()
    assert all("TimeLimit.truncated" not in info for info in infos)
    assert (rewards > 0).all()  # the paper's end reward is paid at the time limit
