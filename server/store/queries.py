"""Store queries: datasets, policies, episode listing and summaries (no ingestion here)."""

from __future__ import annotations

import base64
import binascii
import hashlib
from dataclasses import dataclass
from typing import Any

import numpy as np
import safetensors
from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from server.db import begin_write
from server.store.errors import Conflict, Invalid, NotFound
from server.store.tables import Dataset, Episode, Policy, utc_now
from shared.domains import DomainSpec, get_domain
from shared.schemas import (
    DatasetIn,
    DatasetOut,
    DatasetSummary,
    EpisodeMeta,
    EpisodePage,
    PairSummary,
    PolicyIn,
    PolicyOut,
)

MAX_PAGE = 10_000
DEFAULT_PAGE = 1_000


def has_nul(*values: str | None) -> bool:
    """Postgres text cannot hold NUL (SQLite's can): such a name matches nothing stored,
    and free text with one is refused on both backends alike (`check_text`)."""
    return any(value is not None and "\x00" in value for value in values)


def check_text(value: str | None, field: str) -> None:
    if has_nul(value):
        raise Invalid(f"{field}: must not contain the NUL character (U+0000)")


def domain_spec(name: str, field: str = "domain") -> DomainSpec:
    try:
        return get_domain(name)
    except ValueError:
        raise Invalid(f"{field}: unknown domain {name!r}") from None


def check_variant(spec: DomainSpec, variant: int | None, field: str) -> None:
    if variant is None:
        return
    known = {v.id for v in spec.variants}
    if variant not in known:
        raise Invalid(
            f"{field}: unknown variant {variant} for domain {spec.name} "
            f"(known: {min(known)}..{max(known)})"
        )


# Datasets


def create_dataset(session: Session, request: DatasetIn) -> DatasetOut:
    domain_spec(request.domain)
    check_text(request.description, "description")
    begin_write(session)
    dataset = Dataset(
        name=request.name, domain=request.domain, description=request.description, created=utc_now()
    )
    session.add(dataset)
    try:
        session.commit()
    except IntegrityError:
        session.rollback()
        raise Conflict(f"name: a dataset named {request.name!r} already exists") from None
    return _dataset_out(dataset, 0, 0)


def find_dataset(session: Session, name: str) -> Dataset:
    dataset = None if has_nul(name) else session.scalar(select(Dataset).where(Dataset.name == name))
    if dataset is None:
        raise NotFound(f"dataset: no dataset named {name!r}")
    return dataset


def get_dataset(session: Session, name: str) -> DatasetOut:
    dataset = find_dataset(session, name)
    episodes, transitions = session.execute(
        select(func.count(Episode.id), func.coalesce(func.sum(Episode.length), 0)).where(
            Episode.dataset_id == dataset.id
        )
    ).one()
    return _dataset_out(dataset, episodes, transitions)


def list_datasets(session: Session) -> list[DatasetOut]:
    counts = (
        select(
            Episode.dataset_id,
            func.count(Episode.id).label("episodes"),
            func.sum(Episode.length).label("transitions"),
        )
        .group_by(Episode.dataset_id)
        .subquery()
    )
    rows = session.execute(
        select(Dataset, counts.c.episodes, counts.c.transitions)
        .outerjoin(counts, counts.c.dataset_id == Dataset.id)
        .order_by(Dataset.id)
    )
    return [
        _dataset_out(dataset, episodes or 0, transitions or 0)
        for dataset, episodes, transitions in rows
    ]


def _dataset_out(dataset: Dataset, episodes: int, transitions: int) -> DatasetOut:
    return DatasetOut(
        id=dataset.id,
        name=dataset.name,
        domain=dataset.domain,
        description=dataset.description,
        created=dataset.created,
        episodes=episodes,
        transitions=transitions,
    )


def dataset_summary(session: Session, name: str) -> DatasetSummary:
    """Counts, and per (variant, policy) pair the return's mean and population std."""
    dataset = find_dataset(session, name)
    rows = session.execute(
        select(Episode.variant, Episode.policy_id, Episode.length, Episode.episode_return).where(
            Episode.dataset_id == dataset.id
        )
    ).all()
    groups: dict[tuple[int | None, int | None], list[float]] = {}
    for variant, policy, _length, episode_return in rows:
        groups.setdefault((variant, policy), []).append(episode_return)
    pairs = [
        PairSummary(
            variant=variant,
            policy=policy,
            episodes=len(returns),
            return_mean=float(np.mean(returns)),
            return_std=float(np.std(returns)),
        )
        for (variant, policy), returns in sorted(groups.items(), key=_pair_order)
    ]
    return DatasetSummary(
        dataset=dataset.name,
        episodes=len(rows),
        transitions=sum(row.length for row in rows),
        pairs=pairs,
    )


def _pair_order(item: tuple[tuple[int | None, int | None], Any]) -> tuple[int, int, int, int]:
    (variant, policy), _ = item
    return (variant is not None, variant or 0, policy is not None, policy or 0)


# Episodes (reading)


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
    variant: int | None = None,
    policy: int | None = None,
    limit: int | None = None,
    offset: int | None = None,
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
    return EpisodeMeta(
        id=episode.id,
        dataset=dataset_name,
        variant=episode.variant,
        params=episode.params,
        policy=episode.policy_id,
        seed=episode.seed,
        length=episode.length,
        return_=episode.episode_return,
        terminated=episode.terminated,
        truncated=episode.truncated,
        created=episode.created,
    )


# Policies


def create_policy(session: Session, request: PolicyIn) -> int:
    spec = domain_spec(request.domain)
    check_variant(spec, request.variant, "variant")
    check_text(request.name, "name")
    weights = _decode_weights(request.weights)
    begin_write(session)
    policy = Policy(
        domain=request.domain,
        variant=request.variant,
        name=request.name,
        architecture=request.architecture,
        stats=request.stats,
        weights=weights,
        weights_bytes=len(weights),
        weights_sha256=hashlib.sha256(weights).hexdigest(),
        created=utc_now(),
    )
    session.add(policy)
    session.commit()
    return policy.id


def _decode_weights(encoded: str) -> bytes:
    try:
        weights = base64.b64decode(encoded, validate=True)
    except (binascii.Error, ValueError) as error:
        raise Invalid(f"weights: not valid base64 ({error})") from None
    try:
        tensors = safetensors.deserialize(weights)
    except Exception as error:  # SafetensorError, or others on odd bytes
        raise Invalid(f"weights: not a valid safetensors file ({error})") from None
    if not tensors:
        raise Invalid("weights: the safetensors file holds no tensors")
    return weights


def find_policy(session: Session, policy_id: int) -> Policy:
    policy = session.get(Policy, policy_id)
    if policy is None:
        raise NotFound(f"policy: no policy with id {policy_id}")
    return policy


def get_policy(session: Session, policy_id: int) -> PolicyOut:
    return _policy_out(find_policy(session, policy_id))


def list_policies(session: Session, domain: str | None = None) -> list[PolicyOut]:
    query = select(Policy).order_by(Policy.id)
    if domain is not None:
        domain_spec(domain)
        query = query.where(Policy.domain == domain)
    return [_policy_out(policy) for policy in session.scalars(query)]


def get_policy_weights(session: Session, policy_id: int) -> bytes:
    weights = session.scalar(select(Policy.weights).where(Policy.id == policy_id))
    if weights is None:
        raise NotFound(f"policy: no policy with id {policy_id}")
    return weights


def _policy_out(policy: Policy) -> PolicyOut:
    return PolicyOut(
        id=policy.id,
        domain=policy.domain,
        variant=policy.variant,
        name=policy.name,
        architecture=policy.architecture,
        stats=policy.stats,
        weights_bytes=policy.weights_bytes,
        weights_sha256=policy.weights_sha256,
        created=policy.created,
    )
