"""Every ORM table of the store, in one module. The schema itself is owned by migrations/
(Alembic); tests/server/test_migrations.py checks that these tables and the migrations agree.

The offline experience (datasets, collector policies, episodes), training (jobs and the
models they produce), serving (an adaptation per `/adapt` answer) and the idempotency keys
of the writes that take one (server/store/idempotency.py).

Episode arrays are float64 little-endian blobs (lossless, so JSON floats round-trip
bit-exact). The blob columns come last in each row so that scans of the small
columns stay in a row's local page and do not walk blob overflow pages.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any, TypeVar, cast

from pydantic import BaseModel
from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    MetaData,
    String,
    Table,
    Text,
    TypeDecorator,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, Session, mapped_column

from server.store.errors import NotFound

NAMING_CONVENTION = {  # stable constraint names, which Alembic's batch mode needs on SQLite
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING_CONVENTION)


class UTCDateTime(TypeDecorator[datetime]):
    """Stored naive in UTC (SQLite has no time zones), read back as aware UTC."""

    impl = DateTime
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Any) -> datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            raise ValueError("UTCDateTime: naive datetimes are ambiguous; pass an aware one")
        return value.astimezone(UTC).replace(tzinfo=None)

    def process_result_value(self, value: datetime | None, dialect: Any) -> datetime | None:
        return None if value is None else value.replace(tzinfo=UTC)


def utc_now() -> datetime:
    return datetime.now(UTC)


# The offline experience


class Dataset(Base):
    __tablename__ = "datasets"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(128), unique=True)
    domain: Mapped[str] = mapped_column(String(64))
    description: Mapped[str | None] = mapped_column(Text)
    created: Mapped[datetime] = mapped_column(UTCDateTime, default=utc_now)


class Policy(Base):
    """A collector policy: the network that produced a dataset's episodes."""

    __tablename__ = "policies"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    domain: Mapped[str] = mapped_column(String(64), index=True)
    variant: Mapped[int | None] = mapped_column(Integer)
    name: Mapped[str | None] = mapped_column(String(200))
    architecture: Mapped[dict[str, Any]] = mapped_column(JSON)
    stats: Mapped[dict[str, Any]] = mapped_column(JSON)
    weights_bytes: Mapped[int] = mapped_column(Integer)
    weights_sha256: Mapped[str] = mapped_column(String(64))
    created: Mapped[datetime] = mapped_column(UTCDateTime, default=utc_now)
    weights: Mapped[bytes] = mapped_column(LargeBinary, deferred=True)


class Episode(Base):
    __tablename__ = "episodes"
    # Covers counts and summaries (length, return) without touching the blob-heavy rows.
    __table_args__ = (
        Index(
            "ix_episodes_dataset_variant_policy",
            "dataset_id",
            "variant",
            "policy_id",
            "length",
            "episode_return",
        ),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    dataset_id: Mapped[int] = mapped_column(ForeignKey("datasets.id", ondelete="CASCADE"))
    variant: Mapped[int | None] = mapped_column(Integer)
    params: Mapped[dict[str, float]] = mapped_column(JSON)
    policy_id: Mapped[int | None] = mapped_column(ForeignKey("policies.id"))
    seed: Mapped[int | None] = mapped_column(BigInteger)
    length: Mapped[int] = mapped_column(Integer)
    episode_return: Mapped[float] = mapped_column(Float)
    terminated: Mapped[bool] = mapped_column(Boolean)
    truncated: Mapped[bool] = mapped_column(Boolean)
    created: Mapped[datetime] = mapped_column(UTCDateTime, default=utc_now)
    observations: Mapped[bytes] = mapped_column(LargeBinary, deferred=True)
    actions: Mapped[bytes] = mapped_column(LargeBinary, deferred=True)
    rewards: Mapped[bytes] = mapped_column(LargeBinary, deferred=True)


episodes_table = cast(Table, Episode.__table__)  # typed a FromClause by DeclarativeBase


# Training and serving

UNFINISHED_STATES = ("queued", "running")


class Job(Base):
    __tablename__ = "jobs"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    dataset_id: Mapped[int] = mapped_column(ForeignKey("datasets.id", ondelete="CASCADE"))
    algorithm: Mapped[str] = mapped_column(String(64))
    seed: Mapped[int] = mapped_column(Integer)
    preset: Mapped[str] = mapped_column(String(64))
    config: Mapped[dict[str, Any]] = mapped_column(JSON)
    state: Mapped[str] = mapped_column(String(16), index=True)
    progress: Mapped[dict[str, Any]] = mapped_column(JSON)
    losses: Mapped[dict[str, Any]] = mapped_column(JSON)
    error: Mapped[str | None] = mapped_column(Text)
    cancel_requested: Mapped[bool] = mapped_column(Boolean, default=False)
    worker_pid: Mapped[int | None] = mapped_column(Integer)
    model_id: Mapped[int | None] = mapped_column(Integer)
    created: Mapped[datetime] = mapped_column(UTCDateTime, default=utc_now)
    started: Mapped[datetime | None] = mapped_column(UTCDateTime)
    finished: Mapped[datetime | None] = mapped_column(UTCDateTime)


class Model(Base):
    """A trained model: its weights live in a safetensors file under the checkpoints dir."""

    __tablename__ = "models"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    job_id: Mapped[int | None] = mapped_column(ForeignKey("jobs.id", ondelete="SET NULL"))
    dataset_id: Mapped[int] = mapped_column(ForeignKey("datasets.id", ondelete="CASCADE"))
    domain: Mapped[str] = mapped_column(String(64), index=True)
    algorithm: Mapped[str] = mapped_column(String(64))
    seed: Mapped[int] = mapped_column(Integer)
    config: Mapped[dict[str, Any]] = mapped_column(JSON)
    metrics: Mapped[dict[str, Any]] = mapped_column(JSON)
    weights_file: Mapped[str] = mapped_column(String(255))
    weights_sha256: Mapped[str] = mapped_column(String(64))
    created: Mapped[datetime] = mapped_column(UTCDateTime, default=utc_now)


class Adaptation(Base):
    """One `/adapt` answer, and what the client later measured with it."""

    __tablename__ = "adaptations"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    model_id: Mapped[int] = mapped_column(ForeignKey("models.id", ondelete="CASCADE"), index=True)
    request: Mapped[dict[str, Any]] = mapped_column(JSON)
    z_e: Mapped[list[float]] = mapped_column(JSON)
    z_pi: Mapped[list[float]] = mapped_column(JSON)
    predicted_value: Mapped[float] = mapped_column(Float)
    candidates: Mapped[list[dict[str, Any]]] = mapped_column(JSON)
    returns: Mapped[list[float] | None] = mapped_column(JSON)
    selection: Mapped[str | None] = mapped_column(String(32))
    created: Mapped[datetime] = mapped_column(UTCDateTime, default=utc_now)
    outcome_recorded: Mapped[datetime | None] = mapped_column(UTCDateTime)


# Idempotency keys

MAX_KEY_LENGTH = 255


class IdempotencyKey(Base):
    __tablename__ = "idempotency_keys"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    key: Mapped[str] = mapped_column(String(MAX_KEY_LENGTH), unique=True)
    route: Mapped[str] = mapped_column(String(64))
    target: Mapped[str | None] = mapped_column(String(128))
    """The dataset of an episode upload; null for a job (its dataset is in the body)."""
    request_sha256: Mapped[str] = mapped_column(String(64))
    status: Mapped[int] = mapped_column(Integer)
    answer: Mapped[str] = mapped_column(Text)
    """The first answer's JSON body, as sent."""
    created: Mapped[datetime] = mapped_column(UTCDateTime, default=utc_now)


idempotency_keys_table = cast(Table, IdempotencyKey.__table__)  # typed a FromClause


R = TypeVar("R", bound=BaseModel)
T = TypeVar("T", bound=Base)


def find_row(session: Session, table: type[T], row_id: int, what: str) -> T:
    """The row of `table` whose id is `row_id`; NotFound (`<what>: no <what> with id N`)
    if there is none."""
    row = session.get(table, row_id)
    if row is None:
        raise NotFound(f"{what}: no {what} with id {row_id}")
    return row


def as_resource(schema: type[R], row: Base, **fields: Any) -> R:
    """The response model `schema` of an ORM row: each of its fields the row's column of
    that name, unless given here (renamed, derived or joined fields)."""
    columns = {name: getattr(row, name) for name in schema.model_fields if name not in fields}
    return schema(**columns, **fields)
