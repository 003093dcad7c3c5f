"""Server settings, read from `PANDR_*` environment variables."""

from __future__ import annotations

from pathlib import Path

from pydantic import SecretStr, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

MIB = 1024 * 1024
DATABASE_FILENAME = "pandr.sqlite3"


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="PANDR_", extra="ignore")

    data_dir: Path = Path("./pandr-data")
    """Holds the SQLite file (unless `database_url` says otherwise), checkpoint files and job
    logs. Servers sharing one Postgres database must share this directory too (a shared
    volume): a model's checkpoint is read by whichever server answers for it."""
    database_url: str | None = None
    """An SQLAlchemy URL overriding `<data_dir>/pandr.sqlite3`; `postgresql://user@host/db`
    (psycopg 3) lets several servers share one store (docs/operations.md, "The store")."""
    max_body_bytes: int = 64 * MIB
    """Requests with a larger body are refused with 413."""
    max_jobs: int = 1
    """Training jobs run at the same time (each in its own worker process, or Ray task)."""
    cancel_grace_s: float = 10.0
    """A cancelled job's worker that has not stopped this long after the request (a Ray task
    still waiting for a CPU, a worker still loading its dataset) is stopped by the runner."""
    ray_address: str | None = None
    """Run training jobs as Ray tasks on the cluster at this address (`HOST:PORT`, `auto`,
    `ray://HOST:10001`) instead of local worker processes; needs the [ray] extra. Empty =
    unset. The tasks reach the store by its URL and write checkpoints to `data_dir`: on
    more than one node, Postgres and a shared data dir (docs/operations.md, "Training on
    Ray")."""
    run_jobs: bool = True
    """Start the job runner; off only for processes that serve reads (tests, tools)."""
    model_cache_size: int = 8
    """Trained models kept loaded for /infer-context and /adapt."""
    inline_adapt_work: int = 3200
    """/adapt requests of at most this many steps x starts x states (about 12 ms of work
    here) run on the event loop itself; larger ones, and every request when 0, in a worker
    thread, so the loop stays free for other requests while they compute."""
    token: SecretStr | None = None
    """When set, writes need `Authorization: Bearer <token>` (server/auth.py); empty = unset."""
    read_requires_token: bool = False
    """With a token set, reads (GET) need it too; /health and /ready stay open."""

    @field_validator("token", "ray_address", mode="before")
    @classmethod
    def _empty_is_none(cls, value: object) -> object:
        return None if value in ("", None) else value

    @property
    def resolved_database_url(self) -> str:
        if self.database_url:
            return self.database_url
        return f"sqlite:///{(self.data_dir / DATABASE_FILENAME).resolve()}"

    @property
    def checkpoints_dir(self) -> Path:
        return self.data_dir / "checkpoints"

    def ensure_dirs(self) -> None:
        self.data_dir.mkdir(parents=True, exist_ok=True)
        self.checkpoints_dir.mkdir(parents=True, exist_ok=True)
