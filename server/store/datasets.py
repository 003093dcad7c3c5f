"""Datasets: create, find by name, get with its counts, list, summary per (variant, policy)."""

from __future__ import annotations

from typing import Any

import numpy as np
from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from server.db import begin_write
from server.store.checks import check_text, domain_spec, has_nul
from server.store.errors import Conflict, NotFound
from server.store.tables import Dataset, Episode, as_resource, utc_now
from shared.schemas import DatasetIn, DatasetOut, DatasetSummary, PairSummary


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
    return as_resource(DatasetOut, dataset, episodes=episodes, transitions=transitions)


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
