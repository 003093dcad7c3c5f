"""ORM models of the store. The schema itself is owned by migrations/ (Alembic).

Episode arrays are float64 little-endian blobs (lossless, so JSON floats round-trip
bit-exact). The blob columns come last in each row so that scans of the small
columns stay in a row's local page and do not walk blob overflow pages.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any, cast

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
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column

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


def import_all_models() -> None:
    """Import every module of server.store, so Base.metadata holds every table
    (migrations' autogenerate and the models-match-migrations test need them all)."""
    import importlib
    import pkgutil

    import server.store

    for module in pkgutil.iter_modules(server.store.__path__):
        importlib.import_module(f"server.store.{module.name}")
