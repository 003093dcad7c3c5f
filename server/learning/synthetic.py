"""A synthetic offline dataset in the array contract of docs/architecture.md.

Linear dynamics s' = 0.8 s + B_v a + c_v + noise per variant v, policies
a = clip(tanh(K_k s + b_k) + noise, -1, 1) per collector k, reward r = s'_0 - 0.1 |a|^2.
Variant and policy are identifiable from (s, a, s') and (s, a): a check of the whole
pipeline (tests, benchmarks/train.py) without MuJoCo.
"""

from __future__ import annotations

import numpy as np


def synthetic_arrays(
    num_variants: int = 4,
    num_policies: int = 3,
    episodes_per_pair: int = 6,
    episode_length: int = 40,
    obs_dim: int = 4,
    act_dim: int = 2,
    min_length: int | None = None,
    seed: int = 0,
    policy_id_offset: int = 100,
) -> dict[str, np.ndarray]:
    """Every collector in every variant, `episodes_per_pair` episodes each.

    With `min_length`, each episode ends (terminated) after a length drawn uniformly in
    [min_length, episode_length], like spaceship episodes that end early.
    """
    rng = np.random.default_rng(seed)
    dynamics = [
        (rng.normal(0, 0.5, (obs_dim, act_dim)), rng.normal(0, 0.2, obs_dim))
        for _ in range(num_variants)
    ]
    policies = [
        (rng.normal(0, 0.8, (act_dim, obs_dim)), rng.normal(0, 0.6, act_dim))
        for _ in range(num_policies)
    ]
    episodes = []
    for variant in range(num_variants):
        for policy in range(num_policies):
            for _ in range(episodes_per_pair):
                length = episode_length
                if min_length is not None:
                    length = int(rng.integers(min_length, episode_length + 1))
                episodes.append(
                    (
                        variant,
                        policy,
                        length,
                        _rollout(dynamics[variant], policies[policy], length, rng),
                    )
                )
    return _pack(episodes, episode_length, policy_id_offset)


Pair = tuple[np.ndarray, np.ndarray]  # (matrix, drift) of a variant, (gain, bias) of a policy
Rollout = tuple[np.ndarray, np.ndarray, np.ndarray]  # observations, actions, rewards


def _rollout(dynamics: Pair, policy: Pair, length: int, rng: np.random.Generator) -> Rollout:
    matrix, drift = dynamics
    gain, bias = policy
    state = rng.normal(0, 0.1, (matrix.shape[0],))
    observations, actions, rewards = [state], [], []
    for _ in range(length):
        action = np.clip(np.tanh(gain @ state + bias) + rng.normal(0, 0.1, bias.shape), -1, 1)
        state = 0.8 * state + matrix @ action + drift + rng.normal(0, 0.01, state.shape)
        observations.append(state)
        actions.append(action)
        rewards.append(state[0] - 0.1 * float(action @ action))
    return np.array(observations), np.array(actions), np.array(rewards)


def _pack(
    episodes: list[tuple[int, int, int, Rollout]], full_length: int, policy_id_offset: int
) -> dict[str, np.ndarray]:
    return {
        "observations": np.concatenate([e[3][0] for e in episodes]).astype(np.float32),
        "actions": np.concatenate([e[3][1] for e in episodes]).astype(np.float32),
        "rewards": np.concatenate([e[3][2] for e in episodes]).astype(np.float32),
        "lengths": np.array([e[2] for e in episodes], dtype=np.int64),
        "variant": np.array([e[0] for e in episodes], dtype=np.int64),
        "policy": np.array([e[1] + policy_id_offset for e in episodes], dtype=np.int64),
        "episode_id": np.arange(1, len(episodes) + 1, dtype=np.int64),
        "terminated": np.array([e[2] < full_length for e in episodes], dtype=bool),
    }
