"""Training wall time against the pure compute of the same steps.

For each algorithm: (1) `train()` as the server runs it, (2) the same networks built the
same way, stepped the same number of times on one batch sampled up front (no sampling,
no progress callbacks, no embedding bank, no metrics). Overhead = train / compute - 1;
the target is <= 30 %. Because this machine is shared and noisy, the table also gives
the in-run overhead: train wall time against the seconds train() itself spent inside the
optimisation steps (interleaved with the sampling, so load hits both alike).

Data: a synthetic OfflineData (server.learning.synthetic: linear dynamics per variant,
linear-tanh policies; sizes below) unless --arrays points at an .npz holding the arrays
of docs/architecture.md (observations, actions, rewards, lengths, variant, policy,
episode_id, terminated).

    .venv/bin/python benchmarks/train.py --preset bench --algorithms pandr,pdvf
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
import torch

from server.learning.algorithms import ALGORITHMS, get_algorithm
from server.learning.data import OfflineData
from server.learning.presets import make_config
from server.learning.synthetic import synthetic_arrays
from server.learning.trainer import (
    JointPretrainer,
    prepare_training,
    representation_trainer,
    sample_joint_batch,
    sample_representation_batch,
    train,
    value_trainer,
)

SYNTHETIC = {
    "num_variants": 15,
    "num_policies": 5,
    "episodes_per_pair": 4,
    "episode_length": 200,
    "obs_dim": 8,
    "act_dim": 2,
}
RESULTS = Path(__file__).parent / "results" / "train.json"


def load_data(arrays_path: str | None) -> tuple[OfflineData, str]:
    if arrays_path is None:
        return OfflineData.from_arrays(synthetic_arrays(**SYNTHETIC, seed=0)), "synthetic"
    with np.load(arrays_path) as archive:
        return OfflineData.from_arrays({key: archive[key] for key in archive.files}), arrays_path


def timed(loop) -> float:
    started = time.perf_counter()
    loop()
    return time.perf_counter() - started


def compute_only(data: OfflineData, algorithm: str, config, seed: int) -> dict[str, float]:
    """The stage loops of train() on a fixed, already-gathered batch."""
    spec = get_algorithm(algorithm)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        setup = prepare_training(data, spec, config, seed)
        totals = setup.stage_totals()
        times = {"joint_pretraining": 0.0}
        if spec.max_mi:
            pretrainer = JointPretrainer(setup.modules, config)
            batch = sample_joint_batch(setup.sampler, setup.table, config.batch_pairs)
            times["joint_pretraining"] = timed(
                lambda: [pretrainer.step(batch) for _ in range(totals["joint_pretraining"])]
            )
        trainer = representation_trainer(setup)
        batch = sample_representation_batch(
            setup.sampler, setup.table, config.batch_pairs, spec.max_mi
        )
        times["representation"] = timed(
            lambda: [trainer.step(batch) for _ in range(totals["representation"])]
        )
        values, bank, _ = value_trainer(setup)
        rows = torch.randint(0, bank.returns.shape[0], (config.value_batch,))
        times["value"] = timed(lambda: [values.step(rows) for _ in range(totals["value"])])
    times["total"] = sum(times.values())
    return times


def measure(data: OfflineData, algorithm: str, config, seed: int) -> dict:
    events = []
    started = time.perf_counter()
    model = train(data, algorithm, config, seed, progress=events.append)
    wall = time.perf_counter() - started
    compute = compute_only(data, algorithm, config, seed)
    stages = model.info["timings_s"]
    in_run = sum(model.info["step_s"].values())
    return {
        "algorithm": algorithm,
        "train_wall_s": wall,
        "train_stages_s": stages,
        "compute_stages_s": compute,
        "train_step_s": model.info["step_s"],
        "overhead_in_run": wall / in_run - 1.0,
        "overhead": wall / compute["total"] - 1.0,
        "stage_overhead": {
            stage: stages[stage] / compute[stage] - 1.0
            for stage in ("joint_pretraining", "representation", "value")
            if compute[stage] > 0
        },
        "ms_per_representation_step": 1e3 * compute["representation"] / config.representation_steps,
        "metrics": model.metrics,
        "progress_events": len(events),
    }


def print_table(rows: list[dict]) -> None:
    header = (
        f"{'algorithm':<16}{'train s':>9}{'steps in run s':>16}{'in-run ovh':>12}"
        f"{'compute-only s':>16}{'ovh':>8}{'repr ms/step':>14}"
    )
    print("\n".join([header, "-" * len(header), *map(_table_row, rows)]))


def _table_row(row: dict) -> str:
    return (
        f"{row['algorithm']:<16}{row['train_wall_s']:>9.2f}"
        f"{sum(row['train_step_s'].values()):>16.2f}{100 * row['overhead_in_run']:>11.1f}%"
        f"{row['compute_stages_s']['total']:>16.2f}{100 * row['overhead']:>7.1f}%"
        f"{row['ms_per_representation_step']:>14.2f}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="bench")
    parser.add_argument("--algorithms", default="pandr,pdvf")
    parser.add_argument("--arrays", default=None, help=".npz with the dataset arrays")
    parser.add_argument("--steps", type=int, default=None, help="override every stage's steps")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", default=str(RESULTS))
    args = parser.parse_args()
    overrides = {"num_threads": args.threads}
    if args.steps is not None:
        overrides |= {
            "joint_pretrain_steps": args.steps,
            "representation_steps": args.steps,
            "value_steps": args.steps,
        }
    config = make_config(args.preset, overrides)
    data, source = load_data(args.arrays)
    torch.set_num_threads(args.threads)
    names = list(ALGORITHMS) if args.algorithms == "all" else args.algorithms.split(",")
    rows = [measure(data, name, config, args.seed) for name in names]
    print_table(rows)
    report = {
        "preset": args.preset,
        "data": source,
        "synthetic_sizes": SYNTHETIC if args.arrays is None else None,
        "transitions": int(data.actions.shape[0]),
        "episodes": data.num_episodes,
        "config": config.to_json(),
        "machine": {
            "cpus": os.cpu_count(),
            "threads": args.threads,
            "torch": torch.__version__,
            "python": platform.python_version(),
        },
        "results": rows,
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
