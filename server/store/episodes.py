"""Episodes, reading: a dataset's page of episode metadata, one episode with its arrays.
Writing them is server/store/ingest.py."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from server.store.datasets import find_dataset
from server.store.errors import NotFound
from server.store.tables import Dataset, Episode, as_resource
from shared.domains import get_domain
from shared.schemas import EpisodeMeta, EpisodePage

MAX_PAGE = 10_000
DEFAULT_PAGE = 1_000


@dataclass(frozen=True)
class StoredEpisode:
    meta: EpisodeMeta
    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray

    def episode_dict(self) -> dict[str, Any]:
        """EPISODE fields, arrays included, as shared.codec expects them."""
        return {
            "variant": self.meta.variant,
            "params": self.meta.params,
            "policy": self.meta.policy,
            "seed": self.meta.seed,
            "observations": self.observations,
            "actions": self.actions,
            "rewards": self.rewards,
            "terminated": self.meta.terminated,
            "truncated": self.meta.truncated,
        }


def list_episodes(
    session: Session,
    name: str,
    variant: int | None,
    policy: int | None,
    limit: int | None,
    offset: int | None,
) -> EpisodePage:
    dataset = find_dataset(session, name)
    limit = DEFAULT_PAGE if limit is None else limit
    offset = offset or 0
    where = [Episode.dataset_id == dataset.id]
    if variant is not None:
        where.append(Episode.variant == variant)
    if policy is not None:
        where.append(Episode.policy_id == policy)
    total = session.scalar(select(func.count(Episode.id)).where(*where)) or 0
    episodes = session.scalars(
        select(Episode).where(*where).order_by(Episode.id).limit(limit).offset(offset)
    )
    return EpisodePage(
        total=total,
        limit=limit,
        offset=offset,
        episodes=[_episode_meta(e, dataset.name) for e in episodes],
    )


def get_episode(session: Session, episode_id: int) -> StoredEpisode:
    row = session.execute(
        select(
            Episode,
            Dataset.name,
            Dataset.domain,
            Episode.observations,
            Episode.actions,
            Episode.rewards,
        )
        .join(Dataset, Dataset.id == Episode.dataset_id)
        .where(Episode.id == episode_id)
    ).one_or_none()
    if row is None:
        raise NotFound(f"episode: no episode with id {episode_id}")
    episode, dataset_name, domain, observations, actions, rewards = row
    spec = get_domain(domain)
    return StoredEpisode(
        meta=_episode_meta(episode, dataset_name),
        observations=np.frombuffer(observations, "<f8").reshape(-1, spec.observation_dim),
        actions=np.frombuffer(actions, "<f8").reshape(-1, spec.action_dim),
        rewards=np.frombuffer(rewards, "<f8"),
    )


def _episode_meta(episode: Episode, dataset_name: str) -> EpisodeMeta:
    return as_resource(
        EpisodeMeta,
        episode,
        dataset=dataset_name,
        policy=episode.policy_id,
        return_=episode.episode_return,
    )
