"""A throwaway Postgres cluster for the tests: initdb in a temporary directory, `pg_ctl start`
on a free loopback port, one fresh database per server, `pg_ctl stop` and removal at the end.

The binaries come from `PANDR_PG_BIN` (only from there, when it is set), else
`pg_config --bindir`, else Debian's
/usr/lib/postgresql/<version>/bin, else PATH. initdb refuses to run as root, so as root
the cluster runs as the `postgres` system user (runuser). Nothing here touches a Postgres
the machine may already run.
"""

from __future__ import annotations

import glob
import itertools
import os
import pwd
import shutil
import socket
import subprocess
import tempfile
from pathlib import Path

import psycopg

HOST = "127.0.0.1"
SUPERUSER = "pandr"
REQUIRE_ENV = "PANDR_REQUIRE_POSTGRES"
START_TIMEOUT_S = 60
# A test cluster: many short databases, servers with pools, no durability across an OS crash.
SERVER_OPTIONS = (
    "-c fsync=off -c synchronous_commit=off -c full_page_writes=off "
    "-c max_connections=400 -c shared_buffers=64MB"
)


class PostgresUnavailable(RuntimeError):
    """No Postgres server binaries here, or the cluster would not start."""


def postgres_required() -> bool:
    """CI (`CI` set) or PANDR_REQUIRE_POSTGRES=1: a missing Postgres fails, not skips."""
    return os.environ.get(REQUIRE_ENV, "") not in ("", "0") or bool(os.environ.get("CI"))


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


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind((HOST, 0))
        return sock.getsockname()[1]


class PostgresCluster:
    def __init__(self, bindir: Path) -> None:
        self.bindir = bindir
        self.root = Path(tempfile.mkdtemp(prefix="pandr-pg-"))
        self.data = self.root / "data"
        self.port = _free_port()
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


def database_name(url: str) -> str:
    return url.rsplit("/", 1)[1]


def check_integrity(cluster: PostgresCluster, url: str) -> None:
    """amcheck's B-tree checks on every index (heap included), and no row whose foreign
    key points nowhere: Postgres' counterpart of `PRAGMA integrity_check` + foreign_key_check."""
    with cluster.admin(database_name(url)) as connection:
        connection.execute("CREATE EXTENSION IF NOT EXISTS amcheck")
        indexes = connection.execute(
            "SELECT c.oid::regclass::text FROM pg_index i JOIN pg_class c ON c.oid = i.indexrelid "
            "JOIN pg_am a ON a.oid = c.relam JOIN pg_namespace n ON n.oid = c.relnamespace "
            "WHERE a.amname = 'btree' AND n.nspname = 'public'"
        ).fetchall()
        for (index,) in indexes:
            connection.execute("SELECT bt_index_check(%s::regclass, true)", (index,))
        orphans = connection.execute(
            "SELECT (SELECT count(*) FROM episodes e LEFT JOIN datasets d ON d.id = e.dataset_id"
            " WHERE d.id IS NULL) + (SELECT count(*) FROM episodes e LEFT JOIN policies p"
            " ON p.id = e.policy_id WHERE e.policy_id IS NOT NULL AND p.id IS NULL)"
        ).fetchone()[0]
        assert indexes and orphans == 0, (indexes, orphans)
