"""Adaptations: the adaptation service's statements (a model row's reference and config,
the Adaptation row `/adapt` answers with), a client's outcome (`POST
/adaptations/{id}/outcome`) and the list (`GET /adaptations`), all on ORM sessions."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from server.db import begin_write
from server.store.tables import Adaptation, Model, Policy, as_resource, find_row, utc_now
from shared.training_schemas import AdaptationOut, Candidate, OutcomeIn

ADAPTATION_COLUMNS = (
    "model_id",
    "request",
    "z_e",
    "z_pi",
    "predicted_value",
    "candidates",
    "created",
)  # returns, selection, outcome_recorded: SQL NULL until then


@dataclass(frozen=True)
class ModelRef:
    """What serving needs of a model row (its config is read only to load it)."""

    id: int
    domain: str
    weights_file: str
    weights_sha256: str


@dataclass(frozen=True)
class NewAdaptation:
    model_id: int
    request: dict[str, Any]
    z_e: list[float]
    z_pi: list[float]
    predicted_value: float
    candidates: list[dict[str, Any]]
    created: datetime


def model_ref(session: Session, model_id: int) -> ModelRef | None:
    """The serving fields of model `model_id` (not its config), or None."""
    row = session.execute(
        select(Model.id, Model.domain, Model.weights_file, Model.weights_sha256).where(
            Model.id == model_id
        )
    ).one_or_none()
    return None if row is None else ModelRef(*row)


def model_config(session: Session, model_id: int) -> dict[str, Any]:
    return session.execute(select(Model.config).where(Model.id == model_id)).scalar_one()


def collector_homes(session: Session, policy_ids: Sequence[int]) -> dict[int, int]:
    """variant -> the lowest id among `policy_ids` of a collector trained on that variant
    (stats role "collector", or no role: imported data); snapshots, mixtures and policies
    without a variant have no home."""
    rows = session.execute(
        select(Policy.id, Policy.variant, Policy.stats)
        .where(Policy.id.in_(list(policy_ids)), Policy.variant.is_not(None))
        .order_by(Policy.id)
    )
    homes: dict[int, int] = {}
    for policy_id, variant, stats in rows:
        if (stats or {}).get("role", "collector") == "collector":
            homes.setdefault(variant, policy_id)
    return homes


def policy_files(
    session: Session, policy_ids: Sequence[int]
) -> dict[int, tuple[dict[str, Any], bytes]]:
    """policy id -> (architecture, safetensors weights) of those of `policy_ids` stored."""
    rows = session.execute(
        select(Policy.id, Policy.architecture, Policy.weights).where(
            Policy.id.in_(list(policy_ids))
        )
    )
    return {policy_id: (architecture, weights) for policy_id, architecture, weights in rows}


def insert_adaptation(session: Session, row: NewAdaptation) -> int:
    """Write and commit the row (the session must have no transaction open); its id."""
    begin_write(session)
    adaptation = Adaptation(**{name: getattr(row, name) for name in ADAPTATION_COLUMNS})
    session.add(adaptation)
    session.flush()
    adaptation_id = adaptation.id  # read before the commit, which may expire the row
    session.commit()
    return adaptation_id


def record_outcome(session: Session, adaptation_id: int, outcome: OutcomeIn) -> AdaptationOut:
    begin_write(session)
    adaptation = find_row(session, Adaptation, adaptation_id, "adaptation")
    adaptation.returns = list(outcome.returns)
    adaptation.selection = outcome.selection
    adaptation.outcome_recorded = utc_now()
    session.commit()
    return adaptation_out(adaptation)


def list_adaptations(session: Session, model_id: int | None) -> list[AdaptationOut]:
    query = select(Adaptation).order_by(Adaptation.id)
    if model_id is not None:
        query = query.where(Adaptation.model_id == model_id)
    return [adaptation_out(a) for a in session.scalars(query)]


def adaptation_out(adaptation: Adaptation) -> AdaptationOut:
    returns = adaptation.returns
    return as_resource(
        AdaptationOut,
        adaptation,
        model=adaptation.model_id,
        candidates=[Candidate(**c) for c in adaptation.candidates],
        return_mean=float(np.mean(returns)) if returns else None,
    )
