"""Adaptations: the statements of the adaptation service's path, and the ORM queries of the
rows it leaves.

`ServingQueries` reads a model row's reference and config and writes the Adaptation row
`/adapt` answers with, on DBAPI connections (server/store/direct.py): the only SQL on
`/adapt`'s and `/infer-context`'s path. A client's outcome (`POST
/adaptations/{id}/outcome`) and the list (`GET /adaptations`) go through the ORM."""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime
from typing import Any, cast

import numpy as np
from sqlalchemy import Engine, Table, bindparam, select
from sqlalchemy.engine.interfaces import DBAPIConnection
from sqlalchemy.orm import Session

from server.db import begin_write
from server.store.direct import DirectStatement, write_transaction
from server.store.tables import Adaptation, Model, as_resource, find_row, utc_now
from shared.training_schemas import AdaptationOut, Candidate, OutcomeIn

# DeclarativeBase types __table__ as a FromClause; a mapped class's is a Table
_MODELS, _ADAPTATIONS = cast(Table, Model.__table__), cast(Table, Adaptation.__table__)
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


class ServingQueries:
    """The statements, compiled once for `engine`'s dialect."""

    def __init__(self, engine: Engine) -> None:
        self.dialect = engine.dialect
        ref_columns = [
            _MODELS.c.id,
            _MODELS.c.domain,
            _MODELS.c.weights_file,
            _MODELS.c.weights_sha256,
        ]
        by_id = {"id": _MODELS.c.id}
        self._model_ref = DirectStatement(
            select(*ref_columns).where(_MODELS.c.id == bindparam("id")),
            self.dialect,
            by_id,
            ref_columns,
        )
        self._model_config = DirectStatement(
            select(_MODELS.c.config).where(_MODELS.c.id == bindparam("id")),
            self.dialect,
            by_id,
            [_MODELS.c.config],
        )
        self._insert_adaptation = DirectStatement(
            _ADAPTATIONS.insert().returning(_ADAPTATIONS.c.id),
            self.dialect,
            {name: _ADAPTATIONS.c[name] for name in ADAPTATION_COLUMNS},
            [_ADAPTATIONS.c.id],
            column_keys=ADAPTATION_COLUMNS,
        )

    def model_ref(self, connection: DBAPIConnection, model_id: int) -> ModelRef | None:
        rows = self._model_ref.rows(connection, {"id": model_id})
        return ModelRef(*rows[0]) if rows else None

    def model_config(self, connection: DBAPIConnection, model_id: int) -> dict[str, Any]:
        return self._model_config.rows(connection, {"id": model_id})[0][0]

    def insert_adaptation(self, connection: DBAPIConnection, row: NewAdaptation) -> int:
        """Write and commit the row; its id."""
        values = {name: getattr(row, name) for name in ADAPTATION_COLUMNS}
        with write_transaction(connection, self.dialect):
            [(adaptation_id,)] = self._insert_adaptation.rows(connection, values)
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
