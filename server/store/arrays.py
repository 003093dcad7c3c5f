"""A whole dataset as training arrays, in one query path (docs/architecture.md).

One aggregate query sizes the arrays, one streamed query fills them in episode-id
order: no request or query per episode, and no second copy of the blobs in memory.
"""

from __future__ import annotations

import numpy as np
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from server.store.datasets import find_dataset
from server.store.tables import Episode
from shared.domains import get_domain

STREAM_ROWS = 256


def load_dataset_arrays(session: Session, dataset_name: str) -> dict[str, np.ndarray]:
    """observations/actions/rewards (float32, concatenated), lengths, variant, policy,
    episode_id, terminated, per docs/architecture.md; raises NotFound for an unknown name."""
    dataset = find_dataset(session, dataset_name)
    spec = get_domain(dataset.domain)
    episodes, steps = session.execute(
        select(func.count(Episode.id), func.coalesce(func.sum(Episode.length), 0)).where(
            Episode.dataset_id == dataset.id
        )
    ).one()
    arrays = _empty_arrays(episodes, steps, spec.observation_dim, spec.action_dim)
    rows = session.execute(
        select(
            Episode.id,
            Episode.length,
            Episode.variant,
            Episode.policy_id,
            Episode.terminated,
            Episode.observations,
            Episode.actions,
            Episode.rewards,
        )
        .where(Episode.dataset_id == dataset.id)
        .order_by(Episode.id)
        .execution_options(yield_per=STREAM_ROWS)
    )
    step = 0
    for i, row in enumerate(rows):
        if i >= episodes:
            raise RuntimeError("load_dataset_arrays: episodes were added while reading")
        length = row.length
        arrays["episode_id"][i] = row.id
        arrays["lengths"][i] = length
        arrays["variant"][i] = -1 if row.variant is None else row.variant
        arrays["policy"][i] = -1 if row.policy_id is None else row.policy_id
        arrays["terminated"][i] = row.terminated
        arrays["observations"][step + i : step + i + length + 1] = decode_floats(
            row.observations, length + 1, spec.observation_dim
        )
        arrays["actions"][step : step + length] = decode_floats(
            row.actions, length, spec.action_dim
        )
        arrays["rewards"][step : step + length] = decode_floats(row.rewards, length, None)
        step += length
    return arrays


def _empty_arrays(episodes: int, steps: int, obs_dim: int, act_dim: int) -> dict[str, np.ndarray]:
    return {
        "observations": np.empty((steps + episodes, obs_dim), np.float32),
        "actions": np.empty((steps, act_dim), np.float32),
        "rewards": np.empty((steps,), np.float32),
        "lengths": np.empty((episodes,), np.int64),
        "variant": np.empty((episodes,), np.int64),
        "policy": np.empty((episodes,), np.int64),
        "episode_id": np.empty((episodes,), np.int64),
        "terminated": np.empty((episodes,), np.bool_),
    }


def decode_floats(blob: bytes, rows: int, width: int | None) -> np.ndarray:
    """A stored episode array (little-endian float64) as `rows` x `width` (or `rows`)."""
    values = np.frombuffer(blob, "<f8")
    shape = (rows,) if width is None else (rows, width)
    if values.size != int(np.prod(shape)):
        raise RuntimeError(
            f"load_dataset_arrays: a stored blob has {values.size} values, expected {shape}"
        )
    return values.reshape(shape)
