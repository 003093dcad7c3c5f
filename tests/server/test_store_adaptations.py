"""server/store/adaptations.py. The adaptation service's statements: the model row's
reference and config, the Adaptation row written and committed (read back as written, the
SQLite write lock taken up front), driver errors as SQLAlchemy's with nothing left
half-written; an outcome recorded on such a row, and the list by model."""

from __future__ import annotations

from collections.abc import Iterator
from datetime import UTC, datetime, timedelta, timezone

import pytest
import sqlalchemy.exc
from sqlalchemy import Engine, event, func, select
from sqlalchemy.orm import Session

from server.db import begin_write, make_engine
from server.schema import upgrade
from server.store.adaptations import (
    ModelRef,
    NewAdaptation,
    insert_adaptation,
    list_adaptations,
    model_config,
    model_ref,
    record_outcome,
)
from server.store.errors import NotFound
from server.store.tables import Adaptation, Dataset, Model
from shared.training_schemas import OutcomeIn

CONFIG = {"spec": {"obs_dim": 2, "hidden": [32, 32]}, "adapt_lr": 0.01, "name": "naïve ✓"}


@pytest.fixture
def engine(database_url: str) -> Iterator[Engine]:
    upgrade(database_url)
    engine = make_engine(database_url)
    try:
        yield engine
    finally:
        engine.dispose()


@pytest.fixture
def model_id(engine: Engine) -> int:
    with Session(engine) as session:
        dataset = Dataset(name="d", domain="spaceship-charge")
        session.add(dataset)
        session.flush()
        model = Model(
            dataset_id=dataset.id,
            domain="spaceship-charge",
            algorithm="pandr",
            seed=3,
            config=CONFIG,
            metrics={},
            weights_file="m.safetensors",
            weights_sha256="ab" * 32,
        )
        session.add(model)
        session.commit()
        return model.id


def new_adaptation(model_id: int, created: datetime) -> NewAdaptation:
    return NewAdaptation(
        model_id=model_id,
        request={"model": model_id, "steps": 100},
        z_e=[0.25, -1.5],
        z_pi=[1.0, 2.0, 3.0],
        predicted_value=0.75,
        candidates=[{"step": 0, "z_pi": [0.0, 0.0, 1.0], "predicted_value": 0.5}],
        created=created,
    )


def count_adaptations(engine: Engine) -> int:
    with Session(engine) as session:
        return session.scalar(select(func.count()).select_from(Adaptation))


def test_model_ref_and_config_read_the_row(engine: Engine, model_id: int) -> None:
    with Session(engine) as session:
        assert model_ref(session, model_id) == ModelRef(
            model_id, "spaceship-charge", "m.safetensors", "ab" * 32
        )
        assert model_config(session, model_id) == CONFIG
        assert model_ref(session, model_id + 1) is None


def test_an_inserted_adaptation_reads_back_as_written(engine: Engine, model_id: int) -> None:
    created = datetime(2026, 12, 12, 18, 30, 5, 123456, tzinfo=timezone(timedelta(hours=2)))
    row = new_adaptation(model_id, created)
    with Session(engine) as session:
        first = insert_adaptation(session, row)
        assert not session.in_transaction()  # committed
        second = insert_adaptation(session, row)
    assert second == first + 1
    with Session(engine) as session:
        stored = session.get(Adaptation, first)
        assert (stored.model_id, stored.request, stored.z_e, stored.z_pi) == (
            model_id,
            row.request,
            row.z_e,
            row.z_pi,
        )
        assert (stored.predicted_value, stored.candidates) == (0.75, row.candidates)
        assert stored.created == created and stored.created.tzinfo == UTC
        assert (stored.returns, stored.selection, stored.outcome_recorded) == (None, None, None)


def test_a_driver_error_is_sqlalchemys_and_writes_nothing(engine: Engine, model_id: int) -> None:
    with Session(engine) as session:
        with pytest.raises(sqlalchemy.exc.IntegrityError, match="(?i)foreign key"):
            insert_adaptation(session, new_adaptation(model_id + 7, datetime.now(UTC)))
        session.rollback()
    with Session(engine) as session:
        insert_adaptation(session, new_adaptation(model_id, datetime.now(UTC)))
    assert count_adaptations(engine) == 1


def test_the_insert_takes_the_write_lock_up_front(engine: Engine, model_id: int) -> None:
    if engine.dialect.name != "sqlite":
        pytest.skip("SQLite only: Postgres writers lock rows, not the database")
    impatient = make_engine(str(engine.url))
    event.listen(impatient, "connect", lambda dbapi, _: dbapi.execute("PRAGMA busy_timeout=50"))
    try:
        with Session(engine) as holder, Session(impatient) as other:
            begin_write(holder)
            with pytest.raises(sqlalchemy.exc.OperationalError, match="locked"):
                insert_adaptation(other, new_adaptation(model_id, datetime.now(UTC)))
    finally:
        impatient.dispose()
    assert count_adaptations(engine) == 0


def test_an_outcome_is_recorded_on_the_row_and_listed(engine: Engine, model_id: int) -> None:
    with Session(engine) as session:
        first, second = (
            insert_adaptation(session, new_adaptation(model_id, datetime.now(UTC)))
            for _ in range(2)
        )
    with Session(engine) as session:
        answer = record_outcome(session, second, OutcomeIn(returns=[1.0, 2.0], selection="online"))
    assert (answer.id, answer.returns, answer.return_mean) == (second, [1.0, 2.0], 1.5)
    assert answer.selection == "online" and answer.outcome_recorded is not None
    with Session(engine) as session, pytest.raises(NotFound, match="adaptation"):
        record_outcome(session, second + 1, OutcomeIn(returns=[0.0]))
    with Session(engine) as session:
        listed = list_adaptations(session, model_id)
        assert [(a.id, a.return_mean) for a in listed] == [(first, None), (second, 1.5)]
        assert list_adaptations(session, None) == listed
        assert list_adaptations(session, model_id + 1) == []
