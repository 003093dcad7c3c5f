"""Job start-up: from `POST /jobs` to the worker's first progress report, and to the
finished model, for smoke jobs run one after the other on one server.

A job's worker forks from the server's forkserver (server/services/jobs.py,
LocalLauncher), which imports the learner once: torch, and torch._dynamo, which
torch.optim imports at an optimiser's first step. The first job pays that start; every
later one forks from the warm forkserver. The same jobs on the same data, in one run:
the first job against the mean of the later ones.

    .venv/bin/python benchmarks/job_start.py [--jobs 6] [--output benchmarks/results/job-start.json]

Data: synthetic spaceship-charge episodes (2 train variants x 2 policies x 3 episodes of
40 steps), so that training itself takes well under a second and start-up dominates.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import safetensors.numpy

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT) not in sys.path:  # run as a script: `benchmarks` from the repository root
    sys.path.insert(0, str(REPO_ROOT))

from benchmarks.live_server import LiveServer
from benchmarks.machine import machine
from client.api import PandrClient
from shared.domains import get_domain

DOMAIN = "spaceship-charge"
DATASET = "job-start"
RESULTS = REPO_ROOT / "benchmarks" / "results" / "job-start.json"
POLL_S = 0.02
FINAL = {"succeeded", "failed", "cancelled", "interrupted"}


def post_synthetic_dataset(client: PandrClient) -> None:
    spec = get_domain(DOMAIN)
    rng = np.random.default_rng(0)
    weights = safetensors.numpy.save({"w": np.ones(2, np.float32)})
    client.create_dataset(DATASET, DOMAIN)
    episodes = []
    for variant in spec.train_variants[:2]:
        policy = client.create_policy(DOMAIN, variant, {"hidden": [4]}, weights, name=f"p{variant}")
        for other in spec.train_variants[:2]:
            for seed in range(3):
                episodes.append(
                    {
                        "variant": other,
                        "params": dict(spec.variant(other).params),
                        "policy": policy,
                        "seed": seed,
                        "observations": rng.standard_normal((41, spec.observation_dim)),
                        "actions": rng.uniform(-1, 1, (40, spec.action_dim)),
                        "rewards": rng.standard_normal(40),
                        "terminated": False,
                        "truncated": True,
                    }
                )
    client.post_episodes(DATASET, episodes)


def time_job(client: PandrClient, seed: int) -> dict[str, Any]:
    started = time.perf_counter()
    job = client.submit_job(DATASET, "pandr", seed=seed, preset="smoke")
    first_progress = None
    while True:
        state = client.get_job(job["id"])
        now = time.perf_counter() - started
        if first_progress is None and state["progress"]:
            first_progress = now
        if state["state"] in FINAL:
            break
        time.sleep(POLL_S)
    if state["state"] != "succeeded":
        raise RuntimeError(f"job {job['id']} ended {state['state']}: {state['error']}")
    return {"job": job["id"], "to_first_progress_s": first_progress, "to_succeeded_s": now}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--jobs", type=int, default=6)
    parser.add_argument("--output", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    if args.jobs < 2:
        parser.error("--jobs: at least 2 (the first against the later ones)")
    with tempfile.TemporaryDirectory() as tmp, LiveServer(Path(tmp) / "data") as server:
        with server.client() as client:
            post_synthetic_dataset(client)
            rows = [time_job(client, seed) for seed in range(args.jobs)]
    later = rows[1:]
    summary = {
        key: {
            "first": rows[0][key],
            "later_mean": statistics.fmean(row[key] for row in later),
            "ratio_first_to_later": rows[0][key] / statistics.fmean(row[key] for row in later),
        }
        for key in ("to_first_progress_s", "to_succeeded_s")
    }
    print("| job | to first progress (s) | to succeeded (s) |\n|---|---|---|")
    for row in rows:
        print(f"| {row['job']} | {row['to_first_progress_s']:.2f} | {row['to_succeeded_s']:.2f} |")
    for key, entry in summary.items():
        print(
            f"{key}: first {entry['first']:.2f}, later mean {entry['later_mean']:.2f} "
            f"(x{entry['ratio_first_to_later']:.1f})"
        )
    result = {
        "benchmark": "job_start",
        "finished": datetime.now(UTC).isoformat(timespec="seconds"),
        "machine": machine(),
        "jobs": rows,
        "summary": summary,
    }
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
