"""Load: rollout writers, one training job and many /adapt clients at once, on loopback.

    .venv/bin/python benchmarks/load.py [--seconds 60] [--writers 8] [--adapters 20]
                                        [--server URL --dataset NAME --model ID]

For `--seconds`, `--writers` threads each post batches of spaceship-charge episodes
(binary, `--episodes-per-request` per request, one PandrClient each) into a fresh
dataset, one training job (pandr, smoke preset with a representation stage far longer
than the window) trains on the smoke dataset, and `--adapters` threads each call
`POST /adapt` (100 gradient-ascent steps, 16 starts, one initial state, the z_e of a
probe context) back to back. Then the job is cancelled, and the books are checked: every
episode id a writer was given is listed in the dataset and nothing else is, the
dataset's count is the number posted, and each answered /adapt left its Adaptation row.

Without --server it starts its own `server serve` on a free loopback port (data in a
temporary directory, PANDR_TOKEN set to a fresh token the clients send), collects the
smoke preset with `client collect` and trains a pandr smoke model through the API.
Prints a table and writes JSON (default benchmarks/results/load.json).
"""

from __future__ import annotations

import argparse
import json
import os
import secrets
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT) not in sys.path:  # run as a script: `benchmarks` from the repository root
    sys.path.insert(0, str(REPO_ROOT))

from benchmarks.live_server import SMOKE_DOMAIN, LiveServer, smoke_model
from benchmarks.machine import machine
from client.api import PandrClient
from shared.domains import get_domain

SMOKE_DATASET = "bench-load-smoke"
RESULTS = Path(__file__).resolve().parent / "results" / "load.json"
LONG_JOB_CONFIG = {"representation_steps": 1_000_000}
ADAPT_OPTIONS = {"steps": 100, "starts": 16}
INITIAL_STATES = [[2.5, 0.2]]  # one spaceship position
REQUEST_TIMEOUT_S = 120.0
MAX_ERRORS_KEPT = 10


@dataclass
class Tally:
    """One kind of request: latencies of the answered ones, and every failure."""

    latencies_s: list[float] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def timed(self, call: Callable[[], Any]) -> Any:
        start = time.perf_counter()
        try:
            result = call()
        except Exception as error:  # counted, never raised: the run must reach its books
            with self.lock:
                self.errors.append(f"{type(error).__name__}: {error}"[:300])
            return None
        with self.lock:
            self.latencies_s.append(time.perf_counter() - start)
        return result

    def summary(self, wall_s: float) -> dict[str, Any]:
        ms = np.asarray(self.latencies_s) * 1000
        quantile = (
            (lambda q: round(float(np.percentile(ms, q)), 1)) if len(ms) else (lambda q: None)
        )
        return {
            "requests": len(ms),
            "requests_per_s": round(len(ms) / wall_s, 2),
            "errors": len(self.errors),
            "p50_ms": quantile(50),
            "p95_ms": quantile(95),
            "p99_ms": quantile(99),
            "max_ms": quantile(100),
            "first_errors": self.errors[:MAX_ERRORS_KEPT],
        }


def spaceship_episodes(rng: np.random.Generator, count: int, writer: int) -> list[dict]:
    spec = get_domain(SMOKE_DOMAIN)
    steps = spec.episode_length
    return [
        {
            "variant": spec.train_variants[writer % len(spec.train_variants)],
            "params": {},
            "policy": None,
            "seed": int(rng.integers(1 << 62)),
            "observations": rng.uniform(0, 5, (steps + 1, spec.observation_dim)),
            "actions": rng.uniform(-1, 1, (steps, spec.action_dim)),
            "rewards": rng.standard_normal(steps),
            "terminated": True,
            "truncated": False,
        }
        for _ in range(count)
    ]


def probe_z_e(client: PandrClient, model: int, steps: int = 50) -> list[float]:
    spec = get_domain(SMOKE_DOMAIN)
    rng = np.random.default_rng(0)
    context = {
        "observations": rng.uniform(0, 5, (steps, spec.observation_dim)),
        "actions": rng.uniform(-1, 1, (steps, spec.action_dim)),
        "rewards": np.zeros(steps),
        "next_observations": rng.uniform(0, 5, (steps, spec.observation_dim)),
    }
    return client.infer_context(model, context)["z_e"]


def wait_for_state(client: PandrClient, job_id: int, states: set[str], timeout_s: float) -> dict:
    deadline = time.monotonic() + timeout_s
    job = client.get_job(job_id)
    while job["state"] not in states and time.monotonic() < deadline:
        time.sleep(0.2)
        job = client.get_job(job_id)
    return job


def run_load(
    url: str,
    token: str | None,
    train_dataset: str,
    model: int,
    seconds: float,
    writers: int = 8,
    adapters: int = 20,
    episodes_per_request: int = 4,
) -> dict:
    """The load run against a server holding `train_dataset` and the trained `model`."""
    admin = PandrClient(url, token=token, timeout=REQUEST_TIMEOUT_S)
    dataset = f"load-{uuid.uuid4().hex[:10]}"
    admin.create_dataset(dataset, SMOKE_DOMAIN, "benchmarks/load.py writers")
    z_e = probe_z_e(admin, model)
    adaptations_before = len(admin.list_adaptations(model))
    job = admin.submit_job(train_dataset, "pandr", preset="smoke", config=LONG_JOB_CONFIG)
    job = wait_for_state(admin, job["id"], {"running", "succeeded", "failed"}, 120)
    if job["state"] != "running":
        raise RuntimeError(f"the training job did not start: {job}")

    writes, adapts = Tally(), Tally()
    posted: list[list[int]] = [[] for _ in range(writers)]
    deadline = time.monotonic() + seconds

    def write(index: int) -> None:
        rng = np.random.default_rng(index)
        with PandrClient(url, token=token, timeout=REQUEST_TIMEOUT_S) as client:
            while time.monotonic() < deadline:
                batch = spaceship_episodes(rng, episodes_per_request, index)
                ids = writes.timed(lambda b=batch: client.post_episodes(dataset, b))
                if ids is not None:
                    posted[index].extend(ids)

    def adapt(_index: int) -> None:
        with PandrClient(url, token=token, timeout=REQUEST_TIMEOUT_S) as client:
            while time.monotonic() < deadline:
                adapts.timed(lambda: client.adapt(model, INITIAL_STATES, z_e=z_e, **ADAPT_OPTIONS))

    load_start = os.getloadavg()[0]
    started = time.perf_counter()
    threads = [
        threading.Thread(target=write, args=(i,), name=f"writer-{i}") for i in range(writers)
    ] + [threading.Thread(target=adapt, args=(i,), name=f"adapter-{i}") for i in range(adapters)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    wall_s = time.perf_counter() - started
    load_end = os.getloadavg()[0]

    job_at_end = admin.get_job(job["id"])
    admin.cancel_job(job["id"])
    job_final = wait_for_state(
        admin, job["id"], {"cancelled", "succeeded", "failed", "interrupted"}, 120
    )
    ids_posted = [i for ids in posted for i in ids]
    ids_stored = [e["id"] for e in admin.iter_episodes(dataset)]
    stored = admin.dataset_summary(dataset)["episodes"]
    adaptations_recorded = len(admin.list_adaptations(model)) - adaptations_before
    admin.close()
    return {
        "seconds": round(wall_s, 2),
        "writers": writers,
        "adapters": adapters,
        "episodes_per_request": episodes_per_request,
        "episode_steps": get_domain(SMOKE_DOMAIN).episode_length,
        "adapt_options": ADAPT_OPTIONS,
        "writes": writes.summary(wall_s),
        "adapt": adapts.summary(wall_s),
        "episodes_posted": len(ids_posted),
        "episodes_stored": stored,
        "episodes_listed": len(ids_stored),
        "episodes_lost": len(set(ids_posted) - set(ids_stored)),
        "episodes_unexpected": len(set(ids_stored) - set(ids_posted)),
        "duplicate_ids": len(ids_posted) - len(set(ids_posted)),
        "adaptations_answered": len(adapts.latencies_s),
        "adaptations_recorded": adaptations_recorded,
        "training_job": {
            "id": job["id"],
            "state_at_end": job_at_end["state"],
            "progress_at_end": job_at_end.get("progress"),
            "final_state": job_final["state"],
        },
        "load_average_1m": {"start": round(load_start, 2), "end": round(load_end, 2)},
        "dataset": dataset,
    }


def books_balance(report: dict) -> bool:
    return (
        report["writes"]["errors"] == 0
        and report["adapt"]["errors"] == 0
        and report["episodes_posted"] == report["episodes_stored"] == report["episodes_listed"]
        and report["episodes_lost"] == 0
        and report["episodes_unexpected"] == 0
        and report["duplicate_ids"] == 0
        and report["adaptations_recorded"] == report["adaptations_answered"]
    )


def print_table(report: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(
        title=f"load: {report['writers']} writers, 1 training job, "
        f"{report['adapters']} /adapt clients, {report['seconds']} s"
    )
    for column in ("requests", "requests/s", "errors", "p50 ms", "p95 ms", "p99 ms", "max ms"):
        table.add_column(column, justify="right")
    table.add_column("kind", justify="left")
    for kind in ("writes", "adapt"):
        row = report[kind]
        table.add_row(
            *(
                str(row[k])
                for k in (
                    "requests",
                    "requests_per_s",
                    "errors",
                    "p50_ms",
                    "p95_ms",
                    "p99_ms",
                    "max_ms",
                )
            ),
            "POST episodes" if kind == "writes" else "POST /adapt",
        )
    console = Console()
    console.print(table)
    console.print(
        f"episodes posted {report['episodes_posted']}, stored "
        f"{report['episodes_stored']}, listed {report['episodes_listed']}, lost "
        f"{report['episodes_lost']}; adaptations answered "
        f"{report['adaptations_answered']}, recorded "
        f"{report['adaptations_recorded']}; training job "
        f"{report['training_job']['state_at_end']} at the end; load average "
        f"{report['load_average_1m']['start']} -> {report['load_average_1m']['end']}"
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--writers", type=int, default=8)
    parser.add_argument("--adapters", type=int, default=20)
    parser.add_argument("--episodes-per-request", type=int, default=4)
    parser.add_argument("--server", help="load this server instead of starting one")
    parser.add_argument("--dataset", help="with --server: a dataset to train on")
    parser.add_argument("--model", type=int, help="with --server: a trained pandr model")
    parser.add_argument("--output", type=Path, default=RESULTS)
    args = parser.parse_args()
    if args.server:
        if args.dataset is None or args.model is None:
            parser.error("--server needs --dataset and --model")
        # the clients send PANDR_TOKEN from the environment, if set
        report = run_load(
            args.server,
            None,
            args.dataset,
            args.model,
            args.seconds,
            args.writers,
            args.adapters,
            args.episodes_per_request,
        )
    else:
        token = secrets.token_hex(16)
        with (
            tempfile.TemporaryDirectory(prefix="pandr-load-") as temp,
            LiveServer(
                Path(temp) / "data",
                env={"PANDR_TOKEN": token},
                args=["--no-access-log"],
                log_path=Path(temp) / "server.log",
            ) as server,
        ):
            model = smoke_model(server.url, SMOKE_DATASET, token)
            report = run_load(
                server.url,
                token,
                SMOKE_DATASET,
                model,
                args.seconds,
                args.writers,
                args.adapters,
                args.episodes_per_request,
            )
    report.update(
        date=datetime.now(UTC).isoformat(timespec="seconds"),
        machine=machine(),
        books_balance=books_balance(report),
    )
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(report, indent=2) + "\n")
    print_table(report)
    return 0 if report["books_balance"] else 1


if __name__ == "__main__":
    sys.exit(main())
