"""Ingesting a batch of episodes: check it against the dataset's domain, then insert it.

Everything is checked before the write transaction opens, and the whole batch goes in
with one Core executemany in one write transaction (BEGIN IMMEDIATE on SQLite): a rejected
batch stores nothing, and the write lock is held only for the insert itself. With an
Idempotency-Key, the key and the answer are stored in that same transaction.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from sqlalchemy import func, insert, select
from sqlalchemy.orm import Session

from server.db import begin_write
from server.store.checks import check_variant, domain_spec
from server.store.datasets import find_dataset
from server.store.errors import Invalid
from server.store.idempotency import Answer, Claim, write_once
from server.store.tables import Policy, episodes_table, utc_now
from shared.codec import CodecError, EpisodeBatch, batch_from_episodes
from shared.domains import DomainSpec
from shared.schemas import EpisodeIds


def insert_episodes(
    session: Session, dataset_name: str, episodes: EpisodeBatch | Sequence[Mapping[str, Any]]
) -> list[int]:
    """Store a batch (decoded binary, or EPISODE dicts) in a dataset; returns the new ids."""
    rows = checked_rows(session, dataset_name, episodes)
    begin_write(session)
    ids = _insert(session, rows)
    session.commit()
    return ids


def store_batch(
    session: Session,
    dataset_name: str,
    episodes: EpisodeBatch | Sequence[Mapping[str, Any]],
    claim: Claim | None = None,
) -> Answer:
    """`POST /datasets/{name}/episodes`: insert_episodes, answered as 201 `{"ids": [...]}`;
    with a claim (an Idempotency-Key), its key and answer go in the batch's transaction,
    and a key answered already returns that answer with nothing stored
    (server/store/idempotency.py)."""
    rows = checked_rows(session, dataset_name, episodes)

    def write() -> Answer:
        return Answer(201, EpisodeIds(ids=_insert(session, rows)).model_dump_json().encode())

    return write_once(session, claim, write)


def checked_rows(
    session: Session, dataset_name: str, episodes: EpisodeBatch | Sequence[Mapping[str, Any]]
) -> list[dict[str, Any]]:
    """The batch checked against its dataset, as insert parameters; the read transaction
    is ended, so that the write can start afresh (BEGIN IMMEDIATE on SQLite)."""
    dataset = find_dataset(session, dataset_name)
    spec = domain_spec(dataset.domain)
    batch = _as_batch(episodes, spec)
    check_against_domain(batch, spec)
    _check_policies(session, batch, spec)
    rows = episode_rows(batch, dataset.id)
    session.rollback()
    return rows


def _insert(session: Session, rows: list[dict[str, Any]]) -> list[int]:
    if session.get_bind().dialect.name == "sqlite":
        return _insert_numbered(session, rows)
    return _insert_returning(session, rows)


def _insert_numbered(session: Session, rows: list[dict[str, Any]]) -> list[int]:
    """SQLite: the write lock is held, so max(id) + 1 onwards is ours; a plain executemany."""
    last_id = session.execute(select(func.coalesce(func.max(episodes_table.c.id), 0))).scalar_one()
    first_id = last_id + 1
    ids = list(range(first_id, first_id + len(rows)))
    for episode_id, row in zip(ids, rows, strict=True):
        row["id"] = episode_id
    session.execute(insert(episodes_table), rows)
    return ids


def _insert_returning(session: Session, rows: list[dict[str, Any]]) -> list[int]:
    """Postgres: writers run side by side, so the ids come from the table's sequence, in
    the batch's order (SQLAlchemy's batched INSERT ... RETURNING)."""
    statement = insert(episodes_table).returning(episodes_table.c.id, sort_by_parameter_order=True)
    return list(session.scalars(statement, rows))


def _as_batch(
    episodes: EpisodeBatch | Sequence[Mapping[str, Any]], spec: DomainSpec
) -> EpisodeBatch:
    if isinstance(episodes, EpisodeBatch):
        return episodes
    try:
        return batch_from_episodes(episodes, spec.observation_dim, spec.action_dim)
    except CodecError as error:
        raise Invalid(str(error)) from None


def check_against_domain(batch: EpisodeBatch, spec: DomainSpec) -> None:
    """Array widths, variant ids and parameter names/bounds of the dataset's domain."""
    for name, expected in (("observations", spec.observation_dim), ("actions", spec.action_dim)):
        width = getattr(batch, name).shape[1]
        if width != expected:
            raise Invalid(
                f"{name}: width {width}, expected {expected} "
                f"({name[:-1]} dimension of domain {spec.name})"
            )
    for i, meta in enumerate(batch.meta):
        check_variant(spec, meta["variant"], f"episodes[{i}].variant")
        _check_params(spec, meta["params"], f"episodes[{i}].params")


def _check_params(spec: DomainSpec, params: Mapping[str, float], field: str) -> None:
    for name, value in params.items():
        bounds = spec.param_bounds.get(name)
        if bounds is None:
            raise Invalid(
                f"{field}.{name}: unknown parameter for domain {spec.name} "
                f"(known: {', '.join(spec.param_bounds)})"
            )
        low, high = bounds
        if not low <= value <= high:
            raise Invalid(f"{field}.{name}: {value} lies outside [{low}, {high}]")


def _check_policies(session: Session, batch: EpisodeBatch, spec: DomainSpec) -> None:
    wanted = {meta["policy"] for meta in batch.meta if meta["policy"] is not None}
    if not wanted:
        return
    domains = dict(
        session.execute(select(Policy.id, Policy.domain).where(Policy.id.in_(wanted))).all()
    )
    for i, meta in enumerate(batch.meta):
        policy = meta["policy"]
        if policy is None:
            continue
        if policy not in domains:
            raise Invalid(f"episodes[{i}].policy: unknown policy {policy}")
        if domains[policy] != spec.name:
            raise Invalid(
                f"episodes[{i}].policy: policy {policy} belongs to domain "
                f"{domains[policy]}, the dataset to {spec.name}"
            )


def episode_rows(batch: EpisodeBatch, dataset_id: int) -> list[dict[str, Any]]:
    """Insert parameters for `episodes_table`; blobs are zero-copy views of the batch."""
    created = utc_now()
    returns = np.add.reduceat(batch.rewards, batch.offsets[:-1])
    rows = []
    for i, (meta, (obs_rows, step_rows)) in enumerate(
        zip(batch.meta, batch.episode_slices(), strict=True)
    ):
        rows.append(
            {
                "dataset_id": dataset_id,
                "variant": meta["variant"],
                "params": meta["params"],
                "policy_id": meta["policy"],
                "seed": meta["seed"],
                "length": int(batch.lengths[i]),
                "episode_return": float(returns[i]),
                "terminated": meta["terminated"],
                "truncated": meta["truncated"],
                "created": created,
                "observations": _blob(batch.observations[obs_rows]),
                "actions": _blob(batch.actions[step_rows]),
                "rewards": _blob(batch.rewards[step_rows]),
            }
        )
    return rows


def _blob(rows: np.ndarray) -> memoryview:
    # an ndarray is a buffer; numpy's stubs declare its __buffer__ only from Python 3.12
    return memoryview(np.ascontiguousarray(rows, dtype="<f8")).cast("B")  # type: ignore[arg-type]
