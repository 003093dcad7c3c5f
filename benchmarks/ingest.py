"""Ingest throughput: posting episodes over HTTP (binary format) against inserting the
same episodes straight into SQLite in process.

    .venv/bin/python benchmarks/ingest.py [--episodes 1000] [--steps 1000] [--batch 100]

Episodes are Swimmer-sized (8-d observations, 2-d actions). Both paths write batches of
`--batch` episodes, one transaction per batch, into a fresh SQLite file with the same
schema and pragmas. "direct" is SQLAlchemy Core executemany of the rows (blobs from
ndarray.tobytes()); "http" is one PandrClient.post_episodes call (it sends the batches
one after the other, encoding the next while the current one is in flight) against a
`server serve` process on loopback, with encoding, transfer, decoding, validation and
the insert all timed.
MB are 10^6 bytes of float64 array payload. Prints a table and writes JSON
(default benchmarks/results/ingest.json).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
from sqlalchemy import insert

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT) not in sys.path:  # run as a script: `benchmarks` from the repository root
    sys.path.insert(0, str(REPO_ROOT))

from benchmarks.live_server import LiveServer
from client.api import PandrClient
from server.db import begin_write, make_engine, make_sessionmaker
from server.migrations import upgrade
from server.store.models import Dataset, episodes_table, utc_now
from shared.domains import get_domain

DOMAIN = "swimmer-fluid"
RESULTS = Path(__file__).resolve().parent / "results" / "ingest.json"


def make_episodes(count: int, steps: int, seed: int = 0) -> list[dict]:
    spec = get_domain(DOMAIN)
    rng = np.random.default_rng(seed)
    episodes = []
    for i in range(count):
        variant = spec.variants[i % len(spec.train_variants)]
        episodes.append(
            {
                "variant": variant.id,
                "params": dict(variant.params),
                "policy": None,
                "seed": i,
                "observations": rng.standard_normal((steps + 1, spec.observation_dim)),
                "actions": rng.standard_normal((steps, spec.action_dim)),
                "rewards": rng.standard_normal(steps),
                "terminated": False,
                "truncated": True,
            }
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--batch", type=int, default=100, help="episodes per request")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--output", type=Path, default=RESULTS)
    args = parser.parse_args()

    episodes = make_episodes(args.episodes, args.steps)
    megabytes = payload_bytes(episodes) / 1e6
    direct_s, http_s = [], []
    with tempfile.TemporaryDirectory(prefix="pandr-ingest-") as tmp:
        direct_url = f"sqlite:///{Path(tmp) / 'direct.sqlite3'}"
        upgrade(direct_url)
        with LiveServer(
            Path(tmp) / "http",
            args=["--no-access-log", "--log-level", "warning"],
            log_path=Path(tmp) / "server.log",
        ) as server:
            for repeat in range(args.repeats):  # alternate, so drift hits both alike
                direct_s.append(time_direct(direct_url, episodes, args.batch, f"d{repeat}"))
                http_s.append(time_http(server.url, episodes, args.batch, f"h{repeat}"))

    direct = row("direct (in-process Core executemany)", direct_s, args.episodes, megabytes)
    http = row("http (binary, PandrClient -> server serve)", http_s, args.episodes, megabytes)
    ratio = http["episodes_per_s"] / direct["episodes_per_s"]
    # each repeat runs direct then http back to back: their ratio is less exposed to drift
    pair_ratios = [d / h for d, h in zip(direct_s, http_s, strict=True)]
    print(
        f"{args.episodes} episodes x {args.steps} steps ({DOMAIN}), {megabytes:.1f} MB, "
        f"batches of {args.batch}, median of {args.repeats}"
    )
    print(f"{'path':<44} {'episodes/s':>11} {'MB/s':>8} {'median s':>9}")
    for result in (direct, http):
        print(
            f"{result['path']:<44} {result['episodes_per_s']:>11.0f} "
            f"{result['mb_per_s']:>8.1f} {result['seconds_median']:>9.3f}"
        )
    print(
        f"http / direct: {ratio:.2f} (target >= 0.50); per repeat: "
        f"{', '.join(f'{r:.2f}' for r in pair_ratios)} "
        f"(median {statistics.median(pair_ratios):.2f})"
    )
    args.output.parent.mkdir(parents=True, exist_ok=True)
    report = {
        "measured": datetime.now(UTC).isoformat(timespec="seconds"),
        "machine": {
            "platform": platform.platform(),
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
        },
        "episodes": args.episodes,
        "steps": args.steps,
        "batch": args.batch,
        "repeats": args.repeats,
        "payload_mb": megabytes,
        "direct": direct,
        "http": http,
        "ratio_http_over_direct": ratio,
        "ratio_per_repeat": pair_ratios,
        "load_average": os.getloadavg(),
    }
    tmp_output = args.output.with_suffix(".json.tmp")
    tmp_output.write_text(json.dumps(report, indent=2) + "\n")
    tmp_output.replace(args.output)


if __name__ == "__main__":
    main()
