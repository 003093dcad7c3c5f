"""Ingest throughput: posting episodes over HTTP (binary format) against inserting the
same episodes straight into the store in process, on SQLite and on Postgres in one run.

    .venv/bin/python benchmarks/ingest.py [--episodes 1000] [--steps 1000] [--batch 100]
        [--backends sqlite,postgres]

Episodes are Swimmer-sized (8-d observations, 2-d actions). Both paths write batches of
`--batch` episodes, one transaction per batch, into a fresh database with the same
schema (on SQLite, a fresh file with the server's pragmas). "direct" is SQLAlchemy Core
executemany of the rows (blobs from ndarray.tobytes()); "http" is one
PandrClient.post_episodes call (it sends the batches one after the other, encoding the
next while the current one is in flight) against a `server serve` process on loopback,
with encoding, transfer, decoding, validation and the insert all timed. On Postgres both
paths get a database of their own in one throwaway cluster (benchmarks/postgres.py: fsync
off, as in the tests) and the server gets it through PANDR_DATABASE_URL; without Postgres
binaries its rows are skipped with a one-line note. Each repeat runs every backend's direct
then http path, so drift hits them alike.
MB are 10^6 bytes of float64 array payload. Prints a table and writes JSON
(default benchmarks/results/ingest.json): `backends` holds each backend's rows, and the
SQLite ones also stay at the top level (`direct`, `http`, `ratio_*`), as before.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from collections.abc import Mapping
from contextlib import ExitStack
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import insert

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT) not in sys.path:  # run as a script: `benchmarks` from the repository root
    sys.path.insert(0, str(REPO_ROOT))

from benchmarks.live_server import LiveServer
from benchmarks.machine import machine
from benchmarks.postgres import (
    BACKENDS,
    PostgresCluster,
    add_backends_argument,
    backend_clusters,
)
from client.api import PandrClient
from server.db import begin_write, make_engine, make_sessionmaker
from server.schema import upgrade
from server.store.tables import Dataset, episodes_table, utc_now
from shared.domains import DomainSpec, get_domain

DOMAIN = "swimmer-fluid"
RESULTS = Path(__file__).resolve().parent / "results" / "ingest.json"


def random_episode(
    rng: np.random.Generator,
    spec: DomainSpec,
    steps: int,
    *,
    variant: int | None = None,
    params: Mapping[str, float] | None = None,
    policy: int | None = None,
    seed: int | None = None,
    terminated: bool = False,
) -> dict[str, Any]:
    """An episode of `steps` steps with standard-normal observations, actions and rewards
    of `spec`'s widths, as `client.api.PandrClient.post_episodes` and the store take it;
    it ends truncated unless `terminated`."""
    return {
        "variant": variant,
        "params": dict(params or {}),
        "policy": policy,
        "seed": seed,
        "observations": rng.standard_normal((steps + 1, spec.observation_dim)),
        "actions": rng.standard_normal((steps, spec.action_dim)),
        "rewards": rng.standard_normal(steps),
        "terminated": terminated,
        "truncated": not terminated,
    }


def make_episodes(count: int, steps: int, seed: int = 0) -> list[dict]:
    spec = get_domain(DOMAIN)
    rng = np.random.default_rng(seed)
    episodes = []
    for i in range(count):
        variant = spec.variants[i % len(spec.train_variants)]
        episodes.append(
            random_episode(rng, spec, steps, variant=variant.id, params=variant.params, seed=i)
        )
    return episodes


def payload_bytes(episodes: list[dict]) -> int:
    return sum(e[k].nbytes for e in episodes for k in ("observations", "actions", "rewards"))


def batches(episodes: list[dict], size: int) -> list[list[dict]]:
    return [episodes[i : i + size] for i in range(0, len(episodes), size)]


def direct_rows(batch: list[dict], dataset_id: int) -> list[dict]:
    created = utc_now()
    return [
        {
            "dataset_id": dataset_id,
            "variant": e["variant"],
            "params": e["params"],
            "policy_id": None,
            "seed": e["seed"],
            "length": len(e["rewards"]),
            "episode_return": float(e["rewards"].sum()),
            "terminated": e["terminated"],
            "truncated": e["truncated"],
            "created": created,
            "observations": e["observations"].tobytes(),
            "actions": e["actions"].tobytes(),
            "rewards": e["rewards"].tobytes(),
        }
        for e in batch
    ]


def time_direct(url: str, episodes: list[dict], batch_size: int, name: str) -> float:
    engine = make_engine(url)
    sessions = make_sessionmaker(engine)
    with sessions() as session:
        begin_write(session)
        dataset = Dataset(name=name, domain=DOMAIN, created=utc_now())
        session.add(dataset)
        session.commit()
        dataset_id = dataset.id
    start = time.perf_counter()
    for batch in batches(episodes, batch_size):
        with sessions() as session:
            begin_write(session)
            session.execute(insert(episodes_table), direct_rows(batch, dataset_id))
            session.commit()
    elapsed = time.perf_counter() - start
    engine.dispose()
    return elapsed


def time_http(url: str, episodes: list[dict], batch_size: int, name: str) -> float:
    with PandrClient(url, timeout=300.0) as client:
        client.create_dataset(name, DOMAIN)
        request_bytes = payload_bytes(episodes[:batch_size])  # so requests hold batch_size each
        start = time.perf_counter()
        ids = client.post_episodes(name, episodes, binary=True, max_request_bytes=request_bytes)
        elapsed = time.perf_counter() - start
        stored = client.get_dataset(name)["episodes"]
    if stored != len(episodes) or len(ids) != len(episodes):
        raise RuntimeError(f"http: {stored} episodes stored, expected {len(episodes)}")
    return elapsed


def row(label: str, seconds: list[float], episodes: int, megabytes: float) -> dict:
    median = statistics.median(seconds)
    return {
        "path": label,
        "seconds_median": median,
        "seconds_all": seconds,
        "episodes_per_s": episodes / median,
        "mb_per_s": megabytes / median,
    }


@dataclass
class Target:
    """One backend's stores: the database the direct path inserts into, the server that
    the http path posts to, and the seconds each path took per repeat."""

    backend: str
    direct_url: str
    server: LiveServer
    direct_s: list[float] = field(default_factory=list)
    http_s: list[float] = field(default_factory=list)


def make_target(backend: str, tmp: Path, cluster: PostgresCluster | None) -> Target:
    """SQLite files in `tmp`, or two fresh databases of `cluster`; the direct one migrated."""
    if cluster is None:
        direct_url, env = f"sqlite:///{tmp / 'direct.sqlite3'}", {}
    else:
        direct_url = cluster.create_database("ingest_direct")
        env = {"PANDR_DATABASE_URL": cluster.create_database("ingest_http")}
    upgrade(direct_url)
    server = LiveServer(
        tmp / f"http-{backend}",
        env=env,
        args=["--no-access-log", "--log-level", "warning"],
        log_path=tmp / f"server-{backend}.log",
    )
    return Target(backend, direct_url, server)


def backend_report(target: Target, episodes: int, megabytes: float) -> dict:
    direct = row("direct (in-process Core executemany)", target.direct_s, episodes, megabytes)
    http = row("http (binary, PandrClient -> server serve)", target.http_s, episodes, megabytes)
    # each repeat runs direct then http back to back: their ratio is less exposed to drift
    return {
        "backend": target.backend,
        "direct": direct,
        "http": http,
        "ratio_http_over_direct": http["episodes_per_s"] / direct["episodes_per_s"],
        "ratio_per_repeat": [d / h for d, h in zip(target.direct_s, target.http_s, strict=True)],
    }


def print_table(reports: dict[str, dict], versus: dict[str, float] | None) -> None:
    print(f"{'backend':<9} {'path':<44} {'episodes/s':>11} {'MB/s':>8} {'median s':>9}")
    for backend, report in reports.items():
        for result in (report["direct"], report["http"]):
            print(
                f"{backend:<9} {result['path']:<44} {result['episodes_per_s']:>11.0f} "
                f"{result['mb_per_s']:>8.1f} {result['seconds_median']:>9.3f}"
            )
    for backend, report in reports.items():
        pair_ratios = report["ratio_per_repeat"]
        target = " (target >= 0.50)" if backend == "sqlite" else ""
        print(
            f"http / direct on {backend}: {report['ratio_http_over_direct']:.2f}{target}; "
            f"per repeat: {', '.join(f'{r:.2f}' for r in pair_ratios)} "
            f"(median {statistics.median(pair_ratios):.2f})"
        )
    if versus is not None:
        paths = ", ".join(f"{path} {ratio:.2f}" for path, ratio in versus.items())
        print(f"postgres / sqlite episodes/s: {paths}")


def postgres_over_sqlite(reports: dict[str, dict]) -> dict[str, float] | None:
    """Postgres' episodes/s over SQLite's, per path; None unless both ran."""
    if set(reports) != set(BACKENDS):
        return None
    return {
        path: reports["postgres"][path]["episodes_per_s"]
        / reports["sqlite"][path]["episodes_per_s"]
        for path in ("direct", "http")
    }


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--batch", type=int, default=100, help="episodes per request")
    parser.add_argument("--repeats", type=int, default=3)
    add_backends_argument(parser)
    parser.add_argument("--output", type=Path, default=RESULTS)
    return parser.parse_args()


def measure(args: argparse.Namespace, episodes: list[dict], megabytes: float) -> dict[str, dict]:
    """Every backend's direct and http seconds, repeats alternating over the backends."""
    with (
        tempfile.TemporaryDirectory(prefix="pandr-ingest-") as tmp,
        backend_clusters(args.backends) as clusters,
        ExitStack() as servers,
    ):
        targets = [make_target(name, Path(tmp), cluster) for name, cluster in clusters.items()]
        for target in targets:
            servers.enter_context(target.server)
        for repeat in range(args.repeats):  # alternate, so drift hits all alike
            for target in targets:
                target.direct_s.append(
                    time_direct(target.direct_url, episodes, args.batch, f"d{repeat}")
                )
                target.http_s.append(
                    time_http(target.server.url, episodes, args.batch, f"h{repeat}")
                )
    return {t.backend: backend_report(t, args.episodes, megabytes) for t in targets}


def main() -> None:
    args = parse_args()
    episodes = make_episodes(args.episodes, args.steps)
    megabytes = payload_bytes(episodes) / 1e6
    reports = measure(args, episodes, megabytes)
    print(
        f"{args.episodes} episodes x {args.steps} steps ({DOMAIN}), {megabytes:.1f} MB, "
        f"batches of {args.batch}, median of {args.repeats}"
    )
    versus = postgres_over_sqlite(reports)
    print_table(reports, versus)
    sqlite = reports.get("sqlite", {})
    report = {
        "measured": datetime.now(UTC).isoformat(timespec="seconds"),
        "machine": machine(),
        "episodes": args.episodes,
        "steps": args.steps,
        "batch": args.batch,
        "repeats": args.repeats,
        "payload_mb": megabytes,
        **{key: value for key, value in sqlite.items() if key != "backend"},  # older readers
        "backends": reports,
        "postgres_over_sqlite": versus,
        "load_average": os.getloadavg(),
    }
    args.output.parent.mkdir(parents=True, exist_ok=True)
    tmp_output = args.output.with_suffix(".json.tmp")
    tmp_output.write_text(json.dumps(report, indent=2) + "\n")
    tmp_output.replace(args.output)


if __name__ == "__main__":
    main()
