"""Mixture ascent with interpolated against encoded embeddings, on held-out train variants.

`client tune`'s protocol (client/tuning.py: three validation models, each trained without
one block of train variants and the collectors trained there; every setting scored by
rollouts in the block's variants, probes x episodes cases each) on a grid of no
adaptation, pick-only and mixture ascent (pools 2, 3, 5; kappa 0, 1; 20 or 100 steps; lr
0.05) once with each embedding. No test variant is used. Finished validation models of
the dataset are reused.

    python benchmarks/mixture_validation.py --server URL \\
        --dataset spaceship-charge-bench-mixtures --domain spaceship-charge

Writes benchmarks/results/mixture-validation-<dataset>.json and prints one line per setting.
"""

from __future__ import annotations

import argparse
import itertools
import json
import time
from pathlib import Path
from typing import Any

from client.api import PandrClient
from client.commands.train import follow_job
from client.tuning import PICK_ONLY, PROBE_ONLY, AdaptSettings, tune

RESULTS = Path(__file__).resolve().parent / "results"

GRID = (
    PROBE_ONLY,
    PICK_ONLY,
    *(
        AdaptSettings(kappa, 0.0, steps, 0.05, act="mixture", pool=pool, embedding=embedding)
        for embedding, pool, kappa, steps in itertools.product(
            ("interpolated", "encoded"), (2, 3, 5), (0.0, 1.0), (20, 100)
        )
    ),
)


def matching_job(
    api: PandrClient,
    dataset: str,
    preset: str,
    seed: int,
    config: dict[str, Any],
    states: tuple[str, ...] = ("succeeded",),
) -> dict[str, Any] | None:
    """The first pandr-c job of this dataset, preset, seed and exactly this config whose
    state is one of `states` (training is deterministic, so its model can be reused)."""
    wanted = json.loads(json.dumps(config))  # as the job resource holds it
    key = (dataset, "pandr-c", preset, seed)
    for job in api.list_jobs():
        own = (job["dataset"], job["algorithm"], job["preset"], job["seed"]) == key
        if own and job["state"] in states and job["config"] == wanted:
            return job
    return None


def trainer(api: PandrClient, dataset: str, preset: str, seed: int = 0):
    """config -> the pandr-c model of `seed` and exactly that config: a finished job's,
    or a new job's, followed to its end."""

    def train(config: dict[str, Any]) -> dict[str, Any]:
        finished = matching_job(api, dataset, preset, seed, config)
        if finished is not None:
            return api.get_model(finished["model"])
        submitted = api.submit_job(dataset, "pandr-c", seed=seed, preset=preset, config=config)
        job = follow_job(api, submitted["id"], quiet=True, poll_s=5.0)
        if job["state"] != "succeeded":
            raise SystemExit(f"job {job['id']} ended {job['state']}: {job['error']}")
        return api.get_model(job["model"])

    return train


def validation_parser(description: str, episodes: int = 3) -> argparse.ArgumentParser:
    """The options of a benchmark on held-out train variants: --server, --dataset,
    --domain, --preset, --episodes and --probes (per held-out variant), --seed."""
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--server", required=True)
    p.add_argument("--dataset", required=True)
    p.add_argument("--domain", required=True)
    p.add_argument("--preset", default="bench")
    p.add_argument("--episodes", type=int, default=episodes)
    p.add_argument("--probes", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    return p


def write_result(name: str, result: dict[str, Any], started: float) -> Path:
    """benchmarks/results/<name>.json with the run's `wall_s` (since perf_counter()
    `started`); prints the whole summary and where it went."""
    result["wall_s"] = round(time.perf_counter() - started, 1)
    RESULTS.mkdir(exist_ok=True)
    out = RESULTS / f"{name}.json"
    out.write_text(json.dumps(result, indent=1) + "\n")
    print("all", json.dumps(result["summary"]))
    print(f"wrote {out} ({result['wall_s']:.0f} s)")
    return out


def main() -> None:
    args = validation_parser(__doc__ or "").parse_args()
    api = PandrClient(args.server)
    started = time.time()
    result = tune(
        api,
        args.domain,
        args.dataset,
        trainer(api, args.dataset, args.preset),
        episodes=args.episodes,
        probes=args.probes,
        seed=args.seed,
        grid=GRID,
    )
    out = {**result.to_json(), "wall_s": round(time.time() - started, 1)}
    RESULTS.mkdir(exist_ok=True)
    path = RESULTS / f"mixture-validation-{args.dataset}.json"
    path.write_text(json.dumps(out, indent=2) + "\n")
    for row in out["scores"]:
        print(
            row["act"],
            row["embedding"],
            row["pool"],
            row["kappa"],
            row["steps"],
            f"{row['mean_return']:.4f}",
        )
    print("chosen", result.chosen, "episodes", result.episodes, "->", path)


if __name__ == "__main__":
    main()
