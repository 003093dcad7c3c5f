"""A throwaway Postgres cluster: initdb in a temporary directory, `pg_ctl start` on a free
loopback port, one fresh database per server, `pg_ctl stop` and removal at the end. The one
cluster harness that the tests (tests/postgres.py, tests/conftest.py) and the benchmarks
(ingest, serve) start Postgres with, as benchmarks/live_server.py is for servers.

    with cluster_or_note() as cluster:       # None, with a one-line note, without Postgres
        url = cluster.create_database()      # a SQLAlchemy URL

A benchmark's `--backends sqlite,postgres` (`add_backends_argument`) and the stores behind
them (`backend_clusters`: each backend that can run, with its cluster) come from here too.

The binaries come from `PANDR_PG_BIN` (only from there, when it is set), else
`pg_config --bindir`, else Debian's
/usr/lib/postgresql/<version>/bin, else PATH. initdb refuses to run as root, so as root
the cluster runs as the `postgres` system user (runuser). Nothing here touches a Postgres
the machine may already run.
"""

from __future__ import annotations

import argparse
import glob
import itertools
import os
import pwd
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

import psycopg

from benchmarks.live_server import HOST, free_port

BACKENDS = ("sqlite", "postgres")
SUPERUSER = "pandr"
START_TIMEOUT_S = 60
# A throwaway cluster: many short databases, servers with pools, no durability across an
# OS crash.
SERVER_OPTIONS = (
    "-c fsync=off -c synchronous_commit=off -c full_page_writes=off "
    "-c max_connections=400 -c shared_buffers=64MB"
)


class PostgresUnavailable(RuntimeError):
    """No Postgres server binaries here, or the cluster would not start."""


def find_bindir() -> Path:
    """PANDR_PG_BIN when set (and then only it), else the first place that has them."""
    chosen = os.environ.get("PANDR_PG_BIN")
    candidates = [chosen] if chosen else []
    if not chosen and shutil.which("pg_config"):
        done = subprocess.run(["pg_config", "--bindir"], capture_output=True, text=True)
        candidates.append(done.stdout.strip())
    if not chosen:
        candidates += sorted(glob.glob("/usr/lib/postgresql/*/bin"), reverse=True)
        initdb = shutil.which("initdb")
        candidates.append(str(Path(initdb).resolve().parent) if initdb else "")
    for candidate in candidates:
        if (
            candidate
            and (Path(candidate) / "initdb").is_file()
            and (Path(candidate) / "pg_ctl").is_file()
        ):
            return Path(candidate)
    raise PostgresUnavailable(
        "no Postgres server binaries (initdb, pg_ctl): install "
        "Debian's postgresql or set PANDR_PG_BIN"
    )


class PostgresCluster:
    def __init__(self, bindir: Path) -> None:
        self.bindir = bindir
        self.root = Path(tempfile.mkdtemp(prefix="pandr-pg-"))
        self.data = self.root / "data"
        self.port = free_port()
        self._as_user = os.geteuid() == 0
        self._names = itertools.count()

    def _run(self, *args: str, timeout: float = START_TIMEOUT_S) -> None:
        command = [str(self.bindir / args[0]), *args[1:]]
        if self._as_user:
            command = ["runuser", "-u", "postgres", "--", *command]
        done = subprocess.run(command, capture_output=True, text=True, timeout=timeout)
        if done.returncode != 0:
            raise PostgresUnavailable(
                f"{args[0]} failed ({done.returncode}): {done.stdout}{done.stderr}"
            )

    def start(self) -> PostgresCluster:
        if self._as_user:
            user = pwd.getpwnam("postgres")
            os.chown(self.root, user.pw_uid, user.pw_gid)
        self._run(
            "initdb",
            "-D",
            str(self.data),
            "-U",
            SUPERUSER,
            "--auth=trust",
            "--encoding=UTF8",
            "--no-sync",
        )
        options = f"-k {self.root} -h {HOST} -p {self.port} {SERVER_OPTIONS}"
        self._run(
            "pg_ctl",
            "start",
            "-D",
            str(self.data),
            "-w",
            "-t",
            str(START_TIMEOUT_S),
            "-l",
            str(self.root / "server.log"),
            "-o",
            options,
        )
        return self

    def stop(self) -> None:
        try:
            self._run("pg_ctl", "stop", "-D", str(self.data), "-m", "fast", "-w")
        finally:
            shutil.rmtree(self.root, ignore_errors=True)

    def url(self, database: str = "postgres") -> str:
        return f"postgresql+psycopg://{SUPERUSER}@{HOST}:{self.port}/{database}"

    def admin(self, database: str = "postgres") -> psycopg.Connection:
        return psycopg.connect(
            host=HOST, port=self.port, user=SUPERUSER, dbname=database, autocommit=True
        )

    def create_database(self, prefix: str = "pandr") -> str:
        """A new empty database; its SQLAlchemy URL."""
        name = f"{prefix}_{os.getpid()}_{next(self._names)}"
        with self.admin() as connection:
            connection.execute(f'CREATE DATABASE "{name}"')
        return self.url(name)


@contextmanager
def cluster_or_note() -> Iterator[PostgresCluster | None]:
    """A started cluster, stopped at the end; None where Postgres is missing or does not
    start, after a one-line note on stderr (a benchmark then skips its Postgres rows)."""
    try:
        cluster = PostgresCluster(find_bindir()).start()
    except PostgresUnavailable as error:
        print(f"postgres: skipped ({str(error).splitlines()[0]})", file=sys.stderr)
        yield None
        return
    try:
        yield cluster
    finally:
        cluster.stop()


@contextmanager
def backend_clusters(backends: Sequence[str]) -> Iterator[dict[str, PostgresCluster | None]]:
    """The `backends` that can run, in their order, each with its cluster (None for SQLite):
    postgres only where asked for and a cluster starts (else cluster_or_note's note)."""
    if "postgres" not in backends:
        yield dict.fromkeys(backends)
        return
    with cluster_or_note() as cluster:
        yield {
            backend: cluster if backend == "postgres" else None
            for backend in backends
            if backend != "postgres" or cluster is not None
        }


def parse_backends(text: str) -> list[str]:
    backends = [name.strip() for name in text.split(",") if name.strip()]
    if not backends or set(backends) - set(BACKENDS):
        raise argparse.ArgumentTypeError(f"backends are {', '.join(BACKENDS)}, not {text!r}")
    return list(dict.fromkeys(backends))


def add_backends_argument(parser: argparse.ArgumentParser, help_suffix: str = "") -> None:
    parser.add_argument(
        "--backends",
        type=parse_backends,
        default=list(BACKENDS),
        help=f"comma-separated: sqlite, postgres (default both){help_suffix}",
    )
