"""The paper's comparison on one domain, from one `bench` dataset (issues 7 and 13).

    .venv/bin/python -m benchmarks.paper --domain spaceship-charge
    nohup .venv/bin/python -m benchmarks.paper --domain D > benchmarks/runs/D.log 2>&1 &
    .venv/bin/python -m benchmarks.paper --report-only      # docs/results.md from the JSONs

Steps: (1) start a server on the data dir (--max-jobs jobs at once, as Ray tasks with
--ray-address), or use --server; (2) collect the dataset with
`client collect` unless it is complete; (3) submit every missing training job (the --main
algorithms x --seeds-main, the others x --seeds-ablation; finished models are found by
dataset, algorithm, seed and preset); (4) baselines on the 5 test variants: the oracle
(the collector trained there), every train collector, a random policy; (5) each model as
it finishes: per test variant 50 probe steps with a training collector, /infer-context,
one /adapt call recording every GA step, then selections (docs/results.md), V's ranking
of the train collectors (the V-ranked collector, the decoder at its embedding, the
equal-budget online pick, Spearman's rho) and evaluation episodes; (6) z_e of probe
contexts of every variant; (7) scores and interval estimates, the JSON and the doc.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import asdict
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from benchmarks.live_server import LiveServer
from benchmarks.paper import report, stats
from benchmarks.paper.harness import (
    ABLATIONS,
    CLOSED_FORM,
    EVAL_EVERY,
    GA_STEPS,
    MAIN,
    PROBE_STEPS,
    REPO,
    SMOKE_ALGORITHMS,
    START_STATES,
    TABLE_STEPS,
    CellStore,
    Evaluated,
    Harness,
    ModelRun,
    Plan,
)
from benchmarks.paper.results import add_scores, algorithm_results, baseline_results
from client.api import PandrClient
from shared.domains import DOMAINS

log = logging.getLogger("paper")
SERVER_READY_S = 120.0
SMOKE_REPS = 200
SERVER_STOP_S = 30.0  # a server with training jobs running takes a while to stop


@contextmanager
def server_at(
    url: str | None, data_dir: Path, log_path: Path, env: Mapping[str, str]
) -> Iterator[str]:
    """`url` if given, else a server of our own on `data_dir` (with `env`) for the block."""
    if url:
        yield url.rstrip("/")
        return
    data_dir.mkdir(parents=True, exist_ok=True)
    server = LiveServer(data_dir, env, log_path=log_path).start(SERVER_READY_S)
    log.info("server %s on data dir %s (pid %s)", server.url, data_dir, server.pid)
    try:
        yield server.url
    finally:
        server.stop(SERVER_STOP_S)


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--domain", choices=sorted(DOMAINS))
    p.add_argument("--server", help="a running server (default: start one on --data-dir)")
    p.add_argument("--data-dir", type=Path, help="server data dir (default: the state dir)")
    p.add_argument(
        "--ray-address",
        help="our own server trains its jobs as Ray tasks on this cluster (PANDR_RAY_ADDRESS; "
        "the cluster's token in RAY_AUTH_TOKEN)",
    )
    p.add_argument(
        "--max-jobs", type=int, default=1, help="our own server's PANDR_MAX_JOBS (jobs at once)"
    )
    p.add_argument("--state-dir", type=Path, help="cells, logs (default benchmarks/runs/<domain>)")
    p.add_argument("--dataset", help="default <domain>-<collect preset>")
    p.add_argument("--collect-preset", default="bench")
    p.add_argument("--collect-workers", type=int, default=2)
    p.add_argument("--train-preset", default="bench")
    p.add_argument(
        "--algorithms",
        help="comma list (default: the eight of the paper; any "
        "algorithm the server trains may be named)",
    )
    p.add_argument(
        "--main", default=",".join(MAIN), help="algorithms that get --seeds-main seeds (comma list)"
    )
    p.add_argument("--seeds-main", type=int, default=7)
    p.add_argument("--seeds-ablation", type=int, default=3)
    p.add_argument(
        "--tables", default="pandr", help="algorithms with GA-steps and K tables (comma list)"
    )
    p.add_argument("--episodes", type=int, default=5, help="evaluation episodes per variant")
    p.add_argument(
        "--online-episodes", type=int, default=1, help="episodes per candidate in online selection"
    )
    p.add_argument(
        "--online-every",
        type=int,
        default=1,
        help="K of the main online selection (1: every GA iterate, as the paper)",
    )
    p.add_argument(
        "--init",
        choices=("random", "policies"),
        default="policies",
        help="GA starting points: the training collectors' z_pi (default; close to "
        "the paper's Alg. 3, which starts from the probe's z_pi) or random (its text)",
    )
    p.add_argument("--pca-probes", type=int, default=5, help="z_e probes per variant")
    p.add_argument(
        "--results-dir", type=Path, help="default benchmarks/results (--smoke: <state-dir>/results)"
    )
    p.add_argument(
        "--doc", type=Path, help="default docs/results.md (--smoke: <state-dir>/results.md)"
    )
    p.add_argument(
        "--smoke",
        action="store_true",
        help="tiny: smoke presets, 1 seed, 2 episodes, pandr/pdvf/pandr-no-mi; "
        "state under benchmarks/runs/<domain>-smoke, nothing committed touched",
    )
    p.add_argument(
        "--bootstrap-reps",
        type=int,
        help=f"bootstrap resamples of each interval estimate (default {stats.REPS}; "
        f"--smoke: {SMOKE_REPS})",
    )
    p.add_argument(
        "--report-only",
        action="store_true",
        help="only write the doc from the JSONs in --results-dir",
    )
    args = p.parse_args(argv)
    args.bootstrap_reps = args.bootstrap_reps or (SMOKE_REPS if args.smoke else stats.REPS)
    if not args.report_only and not args.domain:
        p.error("--domain is required unless --report-only")
    if args.server and (args.ray_address or args.max_jobs != 1):
        p.error("--ray-address and --max-jobs set up our own server: not with --server")
    runs = REPO / "benchmarks" / "runs"
    if args.smoke:
        args.state_dir = args.state_dir or runs / f"{args.domain}-smoke"
        args.results_dir = args.results_dir or args.state_dir / "results"
        args.doc = args.doc or args.state_dir / "results.md"
    elif args.domain:
        args.state_dir = args.state_dir or runs / args.domain
    args.results_dir = args.results_dir or REPO / "benchmarks" / "results"
    args.doc = args.doc or REPO / "docs" / "results.md"
    return args


def make_plan(args: argparse.Namespace) -> Plan:
    if args.smoke:
        args.collect_preset = args.train_preset = "smoke"
        args.seeds_main = args.seeds_ablation = 1
        args.episodes, args.pca_probes = 2, 2
        args.algorithms = args.algorithms or ",".join(SMOKE_ALGORITHMS)
    algorithms = tuple(args.algorithms.split(",")) if args.algorithms else (*MAIN, *ABLATIONS)
    if not all(algorithms) or len(set(algorithms)) != len(algorithms):
        raise SystemExit(f"--algorithms: expected distinct names, got {args.algorithms!r}")
    tables = tuple(a for a in args.tables.split(",") if a in algorithms and a not in CLOSED_FORM)
    return Plan(
        domain=args.domain,
        dataset=args.dataset or f"{args.domain}-{args.collect_preset}",
        collect_preset=args.collect_preset,
        train_preset=args.train_preset,
        algorithms=algorithms,
        seeds_main=args.seeds_main,
        seeds_ablation=args.seeds_ablation,
        tables=tables,
        episodes=args.episodes,
        online_episodes=args.online_episodes,
        online_every=args.online_every,
        pca_probes=args.pca_probes,
        mode="smoke" if args.smoke else "full",
        init=args.init,
        main=tuple(a for a in args.main.split(",") if a),
    )


def run_benchmark(args: argparse.Namespace, plan: Plan, state_dir: Path) -> dict[str, Any]:
    started = time.monotonic()
    cells = CellStore(state_dir / "cells.jsonl")
    log.info("plan %s; %d cells loaded", asdict(plan), cells.loaded)
    with (
        server_at(
            args.server, args.data_dir or state_dir, state_dir / "server.log", server_env(args)
        ) as url,
        PandrClient(url, timeout=300) as api,
    ):
        harness = Harness(api, plan, cells)
        harness.ensure_dataset(args.collect_workers)
        jobs = harness.submit_missing()
        raw = harness.baselines()
        evaluated: dict[str, dict[int, dict[int, Evaluated]]] = {}
        runs: dict[str, dict[int, ModelRun]] = {}
        z_e: dict[str, Any] = {}
        for algorithm, seed in plan.runs():
            run = harness.wait_model(jobs[(algorithm, seed)])
            runs.setdefault(algorithm, {})[seed] = run
            evaluated.setdefault(algorithm, {})[seed] = harness.evaluate_model(run)
            if algorithm in plan.main and seed == 0 and plan.pca_probes > 0:
                z_e[algorithm] = {"model": run.model["id"], "points": harness.z_e_points(run)}
    variants = harness.spec.test_variants
    most = max(plan.algorithms, key=lambda a: len(evaluated[a]))
    probes = {s: e[variants[0]].probe_policy for s, e in evaluated[most].items()}
    results: dict[str, Any] = {
        "domain": plan.domain,
        "mode": plan.mode,
        "dataset": plan.dataset,
        "test_variants": variants,
        "protocol": protocol(plan),
        "algorithms": {
            a: algorithm_results(plan, evaluated[a], runs[a], variants) for a in plan.algorithms
        },
        "baselines": baseline_results(raw, probes, variants),
        "z_e": z_e,
        "tuning": {a: harness.tuning(a) for a in plan.algorithms if harness.job_config(a)},
    }
    add_scores(results, args.bootstrap_reps)
    results["run"] = run_record(args, plan, cells, state_dir, time.monotonic() - started)
    return results


def server_env(args: argparse.Namespace) -> dict[str, str]:
    """Our own server's settings: jobs at once, and Ray."""
    env = {"PANDR_MAX_JOBS": str(args.max_jobs)}
    if args.ray_address:
        env["PANDR_RAY_ADDRESS"] = args.ray_address
    return env


def protocol(plan: Plan) -> dict[str, Any]:
    return {
        "probe_steps": PROBE_STEPS,
        "ga_steps": GA_STEPS,
        "record_every": 1,
        "table_steps": list(TABLE_STEPS),
        "eval_every": list(EVAL_EVERY),
        "episodes": plan.episodes,
        "online_episodes": plan.online_episodes,
        "online_every": plan.online_every,
        "start_states": START_STATES,
        "init": plan.init,
        "collect_preset": plan.collect_preset,
        "train_preset": plan.train_preset,
        "seeds_main": plan.seeds_main,
        "seeds_ablation": plan.seeds_ablation,
        "tables": list(plan.tables),
        "main": list(plan.main),
        "zero_shot": "best-predicted candidate over GA steps <= N (what /adapt answers)",
        "conservative": "a conservative model (pandr-c): kappa, radius, steps and lr "
        "chosen on held-out train variants (tuning); zero-shot is the "
        "best lower bound over its own steps, or the V-ranked "
        "collector's own policy where that bound does not beat the "
        "collector's predicted value (client run's fallback)",
        "v_ranked": "the train collector whose embedding V values highest for the probe's "
        "z_e, its own policy rolled out",
        "decoded_0": "the decoder at the V-ranked collector's embedding (0 GA steps)",
        "equal_budget": "the best train collector by rollouts on the selection seeds, "
        "with as many episodes as the method's online selection, dealt "
        "round-robin in V's order",
        "online": "best measured over candidates at steps 0, K, 2K, ..., N on selection "
        "seeds; reported on the evaluation seeds",
    }


def run_record(args, plan: Plan, cells: CellStore, state_dir: Path, wall: float) -> dict[str, Any]:
    command = "python -m benchmarks.paper " + " ".join(sys.argv[1:])
    record = {
        "finished": datetime.now(UTC).isoformat(timespec="seconds"),
        "wall_s": wall,
        "cells_computed": cells.computed,
        "command": command,
    }
    with open(state_dir / "runs.jsonl", "a") as handle:
        handle.write(json.dumps(record) + "\n")
    history = [
        json.loads(line)
        for line in (state_dir / "runs.jsonl").read_text().splitlines()
        if line.strip()
    ]
    collect = cells.get(f"collect|{plan.dataset}")
    return {
        "command": command,
        "invocations": len(history),
        "wall_s_total": float(sum(r["wall_s"] for r in history)),
        "wall_s_last": wall,
        "cells_computed": cells.computed,
        "cells_reused": cells.loaded,
        "cells_total": len(cells.cells),
        "collect_wall_s": collect["wall_s"] if collect else None,
        "finished": record["finished"],
        "python": sys.version.split()[0],
        "cpu_count": os.cpu_count(),
    }


def write_json(path: Path, data: Mapping[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(data, indent=1, sort_keys=False) + "\n")
    tmp.replace(path)


def setup_logging(state_dir: Path | None) -> None:
    handlers: list[logging.Handler] = [logging.StreamHandler(sys.stderr)]
    if state_dir is not None:
        state_dir.mkdir(parents=True, exist_ok=True)
        handlers.append(logging.FileHandler(state_dir / "paper.log"))
    logging.basicConfig(
        level=logging.INFO,
        handlers=handlers,
        force=True,
        format="%(asctime)s %(levelname)s %(message)s",
    )
    for noisy in ("httpx", "httpcore", "matplotlib"):
        logging.getLogger(noisy).setLevel(logging.WARNING)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    if args.report_only:
        setup_logging(None)
        report.write_doc(args.results_dir, args.doc)
        return 0
    state_dir = args.state_dir
    setup_logging(state_dir)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # run the finally blocks
    plan = make_plan(args)
    results = run_benchmark(args, plan, state_dir)
    out = args.results_dir / f"{plan.domain}.json"
    write_json(out, results)
    log.info(
        "wrote %s (%d cells computed, %d reused)",
        out,
        results["run"]["cells_computed"],
        results["run"]["cells_reused"],
    )
    report.write_doc(args.results_dir, args.doc)
    log.info("wrote %s", args.doc)
    return 0
