"""Shared fixtures: real `server serve` processes on free loopback ports.

- `live_server` (session): one server for the whole run; tests share it, so give
  datasets unique names (`unique_name`).
- `server_factory` (function): `server_factory(env={...})` starts a fresh server with
  its own data dir; all are stopped when the test ends.
- `backend` (session, parametrised "sqlite" / "postgres"): the store a test's servers use;
  `store_server` (session, per backend: `live_server` itself on SQLite) and
  `backend_factory` (function: a `server_factory` whose servers each get a fresh Postgres
  database) build on it. `postgres` (session) is the throwaway cluster (benchmarks/postgres.py):
  without Postgres binaries its tests skip, unless CI or PANDR_REQUIRE_POSTGRES=1 is set,
  where they fail.
- `smoke_dataset`, `smoke_models` (session): a smoke collection of spaceship-charge on
  `live_server` and one smoke model each of pandr, pdvf and pandr-c (seed 0), shared by every test
  that asks (helpers in tests/integration/conftest.py). Under xdist they are built once per
  run, in a data dir every worker's `live_server` starts on a copy of (_smoke_template).

Under xdist (`-n 2`), tests/scheduling.py hands each worker whole test modules, longest
first (`pytest_xdist_make_scheduler` below).

LiveServer (benchmarks/live_server.py, shared with the benchmarks) has `.url`, `.data_dir`,
`.env`, `.client()`, `.stop()`, `.kill()` (SIGKILL), `.start()`, `.restart()` (same port and
data dir) and `.log()`.
"""

from __future__ import annotations

import re
import shutil
import sqlite3
import uuid
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

import pytest
from filelock import FileLock

from benchmarks.live_server import LiveServer
from benchmarks.postgres import PostgresCluster, PostgresUnavailable, find_bindir
from client.api import PandrClient
from tests.integration.conftest import DOMAIN, SMOKE_DATASET, run_client, wait_for_job
from tests.postgres import check_integrity as check_postgres_integrity
from tests.postgres import skip_or_fail

SMOKE_ALGORITHMS = ("pandr", "pdvf", "pandr-c", "pandr-ce", "pandr-cm")
# the Postgres variant starts a cluster (a server process): slow, left out of `make test-fast`
BACKENDS = ("sqlite", pytest.param("postgres", marks=pytest.mark.slow))


@dataclass(frozen=True)
class Backend:
    """The store behind a test's servers: SQLite in the data dir, or a Postgres database."""

    name: str
    cluster: PostgresCluster | None = None

    def server_env(self) -> dict[str, str]:
        """Environment for one new server: a fresh database of its own on Postgres."""
        if self.cluster is None:
            return {}
        return {"PANDR_DATABASE_URL": self.cluster.create_database()}

    def check_integrity(self, server: LiveServer) -> None:
        """The server's database is sound: SQLite's integrity and foreign key checks, or
        amcheck's index checks and the foreign keys on Postgres."""
        if self.cluster is not None:
            check_postgres_integrity(self.cluster, server.env["PANDR_DATABASE_URL"])
            return
        with sqlite3.connect(server.data_dir / "pandr.sqlite3") as db:
            assert db.execute("PRAGMA integrity_check").fetchone() == ("ok",)
            assert db.execute("PRAGMA foreign_key_check").fetchall() == []


class ServerFactory:
    def __init__(self, root: Path, backend: Backend | None = None) -> None:
        self.root = root
        self.backend = backend
        self.servers: list[LiveServer] = []

    def __call__(self, env: Mapping[str, str] | None = None, start: bool = True) -> LiveServer:
        data_dir = self.root / f"server-{len(self.servers)}"
        if self.backend is not None:
            env = {**self.backend.server_env(), **(env or {})}
        server = LiveServer(data_dir, env)
        self.servers.append(server)
        return server.start() if start else server

    def stop_all(self) -> None:
        for server in self.servers:
            server.stop()
            server.close_clients()


def one_server(
    root: Path, env: Mapping[str, str], backend: Backend | None = None
) -> Iterator[LiveServer]:
    """A module fixture's body: one server with `env` (a token, say), stopped afterwards."""
    factory = ServerFactory(root, backend)
    try:
        yield factory(env=env)
    finally:
        factory.stop_all()


@pytest.hookimpl(optionalhook=True)
def pytest_xdist_make_scheduler(config: pytest.Config, log):
    """Whole modules to a worker, longest first (tests/scheduling.py), for `--dist load`
    and `--dist worksteal` (make test's); other modes keep xdist's own."""
    if config.getvalue("dist") not in ("load", "worksteal"):
        return None
    from tests.scheduling import LongestGroupFirst

    return LongestGroupFirst(config, log)


def pytest_collection_modifyitems(session: pytest.Session, items: list[pytest.Item]) -> None:
    """Under xdist, name the groups that wait for the smoke template (tests/scheduling.py)."""
    if not hasattr(session.config, "workerinput") or not any(
        "smoke_dataset" in getattr(item, "fixturenames", ()) for item in items
    ):
        return
    from tests.scheduling import group_of, write_smoke_groups

    root = session.config._tmp_path_factory.getbasetemp().parent  # type: ignore[attr-defined]
    groups = [group_of(item.nodeid) for item in items]
    write_smoke_groups(
        root, (group for group, item in zip(groups, items, strict=True) if _waits(item, group))
    )


def _waits(item: pytest.Item, group: str) -> bool:
    """Whether the test's server starts on the smoke data: `live_server`, also as the
    SQLite `store_server` (which asks for it at run time)."""
    names = getattr(item, "fixturenames", ())
    return "live_server" in names or ("store_server" in names and group.endswith("[sqlite]"))


@pytest.fixture(scope="session")
def live_server(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[LiveServer]:
    factory = ServerFactory(tmp_path_factory.mktemp("live-server"))
    server = factory(start=False)
    if _shares_smoke_data(request):
        shutil.copytree(_smoke_template(tmp_path_factory), server.data_dir)
    try:
        yield server.start()
    finally:
        factory.stop_all()


def _shares_smoke_data(request: pytest.FixtureRequest) -> bool:
    """Under xdist, where some collected test needs the smoke data: every worker's
    `live_server` then starts on a copy of one data dir that holds it (_smoke_template)."""
    return hasattr(request.config, "workerinput") and any(
        "smoke_dataset" in getattr(item, "fixturenames", ()) for item in request.session.items
    )


def _smoke_template(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The smoke dataset and models in the data dir of a stopped server, built once per run
    by whichever xdist worker gets there first (the others wait on the lock), so the PPO
    collection and the trainings run once, not once per worker."""
    root = tmp_path_factory.getbasetemp().parent / "smoke-template"
    data = root / "data"
    with FileLock(f"{root}.lock"):
        if not (root / "done").exists():
            shutil.rmtree(root, ignore_errors=True)
            # one training at a time: the models' ids follow SMOKE_ALGORITHMS' order
            server = LiveServer(data).start()
            try:
                train_smoke_models(server.client(), collect_smoke_dataset(server.url))
            finally:
                server.stop()
                server.close_clients()
            (root / "done").touch()
    return data


def collect_smoke_dataset(url: str) -> str:
    done = run_client(
        "collect",
        "--domain",
        DOMAIN,
        "--preset",
        "smoke",
        "--dataset",
        SMOKE_DATASET,
        "--server",
        url,
        "--quiet",
    )
    assert done.returncode == 0, done.stdout + done.stderr
    return SMOKE_DATASET


def train_smoke_models(client: PandrClient, dataset: str) -> dict[str, dict]:
    """One finished smoke model (seed 0, default config) per SMOKE_ALGORITHMS, by job:
    the dataset's succeeded jobs of that kind where there are (training is deterministic),
    new jobs for the rest."""
    found = {
        job["algorithm"]: client.get_job(job["id"])
        for job in client.list_jobs(state="succeeded")
        if (job["dataset"], job["seed"], job["preset"], job["config"]) == (dataset, 0, "smoke", {})
    }
    submitted = {
        algo: client.submit_job(dataset, algo, seed=0, preset="smoke")
        for algo in SMOKE_ALGORITHMS
        if algo not in found
    }
    finished = {algo: wait_for_job(client, job["id"]) for algo, job in submitted.items()}
    return {algo: found.get(algo) or finished[algo] for algo in SMOKE_ALGORITHMS}


@pytest.fixture
def server_factory(tmp_path: Path) -> Iterator[ServerFactory]:
    factory = ServerFactory(tmp_path)
    try:
        yield factory
    finally:
        factory.stop_all()


@pytest.fixture(scope="session")
def postgres() -> Iterator[PostgresCluster]:
    """A throwaway Postgres cluster for the whole run; skips (fails in CI) without one."""
    try:
        cluster = PostgresCluster(find_bindir()).start()
    except PostgresUnavailable as error:
        skip_or_fail(error)
    try:
        yield cluster
    finally:
        cluster.stop()


@pytest.fixture(scope="session", params=BACKENDS)
def backend(request: pytest.FixtureRequest) -> Backend:
    if request.param == "sqlite":
        return Backend("sqlite")
    return Backend("postgres", request.getfixturevalue("postgres"))


@pytest.fixture(scope="session")
def store_server(
    backend: Backend, request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[LiveServer]:
    """A shared server per backend: `live_server` on SQLite, its twin on Postgres."""
    if backend.cluster is None:
        yield request.getfixturevalue("live_server")
        return
    factory = ServerFactory(tmp_path_factory.mktemp("store-server-pg"), backend)
    try:
        yield factory()
    finally:
        factory.stop_all()


@pytest.fixture
def backend_factory(backend: Backend, tmp_path: Path) -> Iterator[ServerFactory]:
    """`server_factory` on the test's backend."""
    factory = ServerFactory(tmp_path, backend)
    try:
        yield factory
    finally:
        factory.stop_all()


@pytest.fixture
def database_url(backend: Backend, tmp_path: Path) -> str:
    """An empty database on the test's backend (not migrated): a file, or a new database."""
    if backend.cluster is None:
        return f"sqlite:///{tmp_path / 'store.sqlite3'}"
    return backend.cluster.create_database()


@pytest.fixture
def unique_name(request: pytest.FixtureRequest):
    """unique_name("prefix") -> a dataset name no other test uses."""

    def make(prefix: str = "ds") -> str:
        test = re.sub(r"[^A-Za-z0-9._-]+", "-", request.node.name)[:40]
        return f"{prefix}-{test}-{uuid.uuid4().hex[:8]}"

    return make


@pytest.fixture(scope="session")
def smoke_dataset(live_server) -> str:
    names = {d["name"] for d in live_server.client().list_datasets()}
    return SMOKE_DATASET if SMOKE_DATASET in names else collect_smoke_dataset(live_server.url)


@pytest.fixture(scope="session")
def smoke_models(live_server, smoke_dataset) -> dict[str, dict]:
    """One finished smoke model per algorithm name in SMOKE_ALGORITHMS, by job."""
    return train_smoke_models(live_server.client(), smoke_dataset)
