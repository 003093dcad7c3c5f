"""Serving latency: `/infer-context` and `/adapt` over HTTP against the same computation
in process, measured in the same run.

    .venv/bin/python benchmarks/serve.py [--requests 300] [--server URL --model ID]

Without --server it starts its own `server serve` process on a free loopback port
(PANDR_DATA_DIR a temporary directory), collects the spaceship-charge smoke preset
(`client collect --preset smoke`) and trains a pandr smoke model through the API. The
in-process side loads the same checkpoint (GET /models/{id}/weights, the file the server
serves) with server.learning.checkpoint.model_from_safetensors and calls
server.learning.inference.encode_context / adapt on the same inputs, with one torch
thread like the server. Each measured request is paired: the in-process call, then the
HTTP call through one persistent httpx client, so load drift hits both alike. The HTTP
side includes the client's JSON encoding and decoding, the transfer, validation, the
model-row read and, for /adapt, the Adaptation row written before the answer; each
answer's Server-Timing header (the computation, and the service call around it) splits
that time into computation, service around it, and outside the service.
CPU columns (ms per call, means): the in-process call's thread CPU, and, with its own
server, the server process's CPU per request (/proc; the load-independent cost).
Prints a table and writes JSON (default benchmarks/results/serve.json).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import torch

from client.api import PandrClient
from server.learning import inference
from server.learning.checkpoint import model_from_safetensors
from server.learning.model import TrainedModel

DOMAIN = "spaceship-charge"
DATASET = "bench-serve"
RESULTS = Path(__file__).resolve().parent / "results" / "serve.json"
REPO_ROOT = Path(__file__).resolve().parents[1]
TARGET_RATIO = 1.5
TARGET_ADAPT_P50_MS = 15.0


@dataclass
class Answered:
    """An HTTP answer's JSON body and its Server-Timing metrics (ms)."""

    body: Any
    timing: dict[str, float]


def parse_server_timing(header: str) -> dict[str, float]:
    """'compute;dur=5.9, service;dur=6.6' -> {'compute': 5.9, 'service': 6.6}"""
    metrics = {}
    for metric in header.split(","):
        name, _, duration = metric.strip().partition(";dur=")
        metrics[name] = float(duration)
    return metrics


@dataclass
class Case:
    """One endpoint under test: the HTTP request and the same computation in process."""

    name: str
    http: Callable[[], Any]
    local: Callable[[], Any]


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def start_server(data_dir: Path) -> tuple[subprocess.Popen, str]:
    port = free_port()
    env = {**os.environ, "PANDR_DATA_DIR": str(data_dir)}
    env.pop("PANDR_DATABASE_URL", None)
    data_dir.mkdir(parents=True, exist_ok=True)
    log = (data_dir / "server.log").open("wb")
    process = subprocess.Popen(
        [sys.executable, "-m", "server.cli", "serve", "--host", "127.0.0.1", "--port",
         str(port)], cwd=REPO_ROOT, env=env, stdout=log, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        try:
            if httpx.get(f"{url}/ready", timeout=2).status_code == 200:
                return process, url
        except httpx.TransportError:
            time.sleep(0.05)
    process.kill()
    raise TimeoutError("server did not become ready")


def collect(url: str) -> None:
    command = [sys.executable, "-m", "client.cli", "collect", "--domain", DOMAIN, "--preset",
               "smoke", "--dataset", DATASET, "--server", url, "--quiet"]
    subprocess.run(command, cwd=REPO_ROOT, check=True)


def train(client: PandrClient, timeout_s: float = 600.0) -> int:
    job = client.submit_job(DATASET, "pandr", preset="smoke")
    deadline = time.monotonic() + timeout_s
    while job["state"] in ("queued", "running"):
        if time.monotonic() > deadline:
            raise TimeoutError(f"job {job['id']} still {job['state']} after {timeout_s} s")
        time.sleep(0.5)
        job = client.get_job(job["id"])
    if job["state"] != "succeeded":
        raise RuntimeError(f"job {job['id']} {job['state']}: {job['error']}")
    return int(job["model"])


def load_model(client: PandrClient, model_id: int) -> TrainedModel:
    config = client.get_model(model_id)["config"]
    return model_from_safetensors(client.get_model_weights(model_id), config)


def make_inputs(model: TrainedModel, context_steps: int, states: int,
                seed: int = 0) -> dict[str, np.ndarray]:
    spec = model.spec
    rng = np.random.default_rng(seed)
    return {
        "observations": rng.uniform(0, 5, (context_steps, spec.obs_dim)),
        "actions": rng.uniform(-3, 3, (context_steps, spec.act_dim)),
        "rewards": np.zeros(context_steps),
        "next_observations": rng.uniform(0, 5, (context_steps, spec.obs_dim)),
        "initial_states": rng.uniform(0, 5, (states, spec.obs_dim)),
    }


def cases(http: httpx.Client, model: TrainedModel, model_id: int, inputs: dict[str, np.ndarray],
          steps: int, starts: int) -> list[Case]:
    keys = ("observations", "actions", "rewards", "next_observations")
    context = {key: inputs[key].tolist() for key in keys}
    z_e = inference.encode_context(model, inputs["observations"], inputs["actions"],
                                   inputs["next_observations"]).tolist()
    states = inputs["initial_states"]
    infer_body = {"model": model_id, "context": context}
    adapt_body = {"model": model_id, "z_e": z_e, "initial_states": states.tolist(),
                  "steps": steps, "starts": starts}

    def post(path: str, body: dict) -> Callable[[], Answered]:
        def call() -> Answered:
            response = http.post(path, json=body)
            response.raise_for_status()
            return Answered(response.json(),
                            parse_server_timing(response.headers["server-timing"]))
        return call

    def local_infer() -> Any:
        obs, act, nxt = (np.asarray(context[k], np.float32) for k in
                         ("observations", "actions", "next_observations"))
        return inference.encode_context(model, obs, act, nxt)

    def local_adapt() -> Any:
        return inference.adapt(model, np.asarray(z_e, np.float32),
                               np.asarray(states, np.float32), steps=steps, starts=starts)

    label = f"{len(states)} state{'s' if len(states) > 1 else ''}"
    return [Case(f"/infer-context ({len(context['actions'])} steps)", post("/infer-context",
                                                                           infer_body),
                 local_infer),
            Case(f"/adapt ({steps} steps, {starts} starts, {label})", post("/adapt", adapt_body),
                 local_adapt)]


def check_same_answer(case: Case) -> None:
    """The HTTP answer must be the in-process one (same z_e / z_pi), else timing is moot."""
    remote, local = case.http().body, case.local()
    if isinstance(local, np.ndarray):
        expected, got = local, np.asarray(remote["z_e"])
    else:
        expected, got = np.asarray(local["z_pi"]), np.asarray(remote["z_pi"])
    if not np.allclose(expected, got, rtol=1e-5, atol=1e-6):
        raise RuntimeError(f"{case.name}: HTTP and in-process answers differ")


def process_cpu_s(pid: int | None) -> float | None:
    """User + system CPU seconds of process `pid` (all its threads), from /proc."""
    if pid is None:
        return None
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


@dataclass
class Timings:
    local_ms: list[float]
    http_ms: list[float]
    server_compute_ms: list[float]  # Server-Timing: the computation inside the server
    server_service_ms: list[float]  # Server-Timing: the service call around it
    local_cpu_ms: float  # mean thread CPU of one in-process call
    server_cpu_ms: float | None  # mean server-process CPU per HTTP request (own server only)


def time_pairs(case: Case, requests: int, warmup: int, server_pid: int | None) -> Timings:
    for _ in range(warmup):
        case.local()
        case.http()
    local_ms, http_ms, compute_ms, service_ms, local_cpu = [], [], [], [], 0.0
    server_start = process_cpu_s(server_pid)
    for _ in range(requests):
        start, cpu = time.perf_counter(), time.thread_time()
        case.local()
        middle = time.perf_counter()
        local_cpu += time.thread_time() - cpu
        answered = case.http()
        end = time.perf_counter()
        local_ms.append((middle - start) * 1e3)
        http_ms.append((end - middle) * 1e3)
        compute_ms.append(answered.timing["compute"])
        service_ms.append(answered.timing["service"])
    server_end = process_cpu_s(server_pid)
    server_cpu = None if server_start is None else (server_end - server_start) / requests * 1e3
    return Timings(local_ms, http_ms, compute_ms, service_ms, local_cpu / requests * 1e3,
                   server_cpu)


def percentiles(ms: list[float]) -> dict[str, float]:
    ordered = sorted(ms)
    return {"p50_ms": statistics.median(ordered),
            "p99_ms": ordered[min(len(ordered) - 1, int(0.99 * len(ordered)))],
            "mean_ms": statistics.fmean(ordered)}


def floor_ms(http: httpx.Client, requests: int) -> dict[str, float]:
    """GET /health: the round trip of the HTTP stack with no work behind it."""
    samples = []
    for _ in range(requests):
        start = time.perf_counter()
        http.get("/health").raise_for_status()
        samples.append((time.perf_counter() - start) * 1e3)
    return percentiles(samples)


def measure(case: Case, requests: int, warmup: int, server_pid: int | None) -> dict[str, Any]:
    check_same_answer(case)
    timings = time_pairs(case, requests, warmup, server_pid)
    local, remote = percentiles(timings.local_ms), percentiles(timings.http_ms)
    pairs = zip(timings.http_ms, timings.local_ms, strict=True)
    pair_ratios = [h / max(loc, 1e-9) for h, loc in pairs]
    service_extra = [s - c for s, c in zip(timings.server_service_ms, timings.server_compute_ms,
                                           strict=True)]
    outside = [h - s for h, s in zip(timings.http_ms, timings.server_service_ms, strict=True)]
    breakdown = {"computation": statistics.median(timings.server_compute_ms),
                 "service_around_it": statistics.median(service_extra),
                 "outside_the_service": statistics.median(outside)}
    return {"endpoint": case.name, "requests": requests, "in_process": local, "http": remote,
            "server_breakdown_p50_ms": breakdown,
            "ratio_p50": remote["p50_ms"] / local["p50_ms"],
            "ratio_per_pair_median": statistics.median(pair_ratios),
            "in_process_cpu_ms": timings.local_cpu_ms,
            "server_cpu_ms_per_request": timings.server_cpu_ms}


def print_table(rows: list[dict[str, Any]], floor: dict[str, float], requests: int) -> None:
    print(f"{requests} paired requests per endpoint (in process, then HTTP), one torch thread; "
          f"load average {', '.join(f'{x:.2f}' for x in os.getloadavg())}")
    header = (f"{'endpoint':<42} {'in-proc p50':>11} {'p99':>7} {'HTTP p50':>9} {'p99':>7} "
              f"{'ratio p50':>9} {'pair med':>8} {'CPU in-proc':>11} {'CPU server':>10}")
    print(header)
    for row in rows:
        local, remote = row["in_process"], row["http"]
        server_cpu = row["server_cpu_ms_per_request"]
        print(f"{row['endpoint']:<42} {local['p50_ms']:>11.2f} {local['p99_ms']:>7.2f} "
              f"{remote['p50_ms']:>9.2f} {remote['p99_ms']:>7.2f} {row['ratio_p50']:>9.2f} "
              f"{row['ratio_per_pair_median']:>8.2f} {row['in_process_cpu_ms']:>11.2f} "
              f"{'-' if server_cpu is None else f'{server_cpu:.2f}':>10}")
    print(f"{'GET /health (HTTP floor)':<42} {'':>11} {'':>7} {floor['p50_ms']:>9.2f} "
          f"{floor['p99_ms']:>7.2f}")
    print("\nWhere an HTTP request's time goes (p50 ms, from the answers' Server-Timing): the "
          "computation in the server; the service around it (model lookup, Adaptation row, "
          "JSON); outside the service (HTTP both ways, uvicorn, FastAPI, the httpx client)")
    print(f"{'endpoint':<42} {'computation':>11} {'service':>8} {'outside':>8}")
    for row in rows:
        parts = row["server_breakdown_p50_ms"]
        print(f"{row['endpoint']:<42} {parts['computation']:>11.2f} "
              f"{parts['service_around_it']:>8.2f} {parts['outside_the_service']:>8.2f}")


def verdict(rows: list[dict[str, Any]]) -> dict[str, Any]:
    adapt_rows = [row for row in rows if row["endpoint"].startswith("/adapt")]
    first = adapt_rows[0]
    result = {"adapt_ratio_p50": first["ratio_p50"], "adapt_http_p50_ms": first["http"]["p50_ms"],
              "ratio_target": TARGET_RATIO, "p50_target_ms": TARGET_ADAPT_P50_MS}
    result["ratio_met"] = result["adapt_ratio_p50"] <= TARGET_RATIO
    result["p50_met"] = result["adapt_http_p50_ms"] < TARGET_ADAPT_P50_MS
    print(f"/adapt HTTP / in-process p50: {result['adapt_ratio_p50']:.2f} (target <= "
          f"{TARGET_RATIO}); HTTP p50 {result['adapt_http_p50_ms']:.2f} ms (target < "
          f"{TARGET_ADAPT_P50_MS} ms)")
    return result


def run(url: str, model_id: int, args: argparse.Namespace,
        server_pid: int | None = None) -> dict[str, Any]:
    torch.set_num_threads(1)  # as the server (server/app.py lifespan)
    with PandrClient(url) as api:
        model = load_model(api, model_id)
    rows = []
    load_before = os.getloadavg()
    with httpx.Client(base_url=url, timeout=60.0) as http:
        for count in args.states:
            inputs = make_inputs(model, args.context_steps, count)
            selected = cases(http, model, model_id, inputs, args.steps, args.starts)
            if rows:  # /infer-context does not depend on the initial states: once is enough
                selected = selected[1:]
            rows.extend(measure(case, args.requests, args.warmup, server_pid)
                        for case in selected)
        floor = floor_ms(http, args.requests)
    print_table(rows, floor, args.requests)
    return {"model": model_id, "rows": rows, "health_floor": floor, "verdict": verdict(rows),
            "load_average_before": load_before, "load_average_after": os.getloadavg()}


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--server", help="benchmark this server instead of starting one")
    parser.add_argument("--model", type=int, help="with --server: the pandr model to use")
    parser.add_argument("--server-pid", type=int,
                        help="with --server: its process id, for the server CPU column")
    parser.add_argument("--requests", type=int, default=300)
    parser.add_argument("--warmup", type=int, default=30)
    parser.add_argument("--steps", type=int, default=100, help="gradient-ascent steps")
    parser.add_argument("--starts", type=int, default=16)
    parser.add_argument("--states", type=int, nargs="+", default=[1, 5],
                        help="initial-state counts to time /adapt with (client run sends 5)")
    parser.add_argument("--context-steps", type=int, default=50)
    parser.add_argument("--output", type=Path, default=RESULTS)
    args = parser.parse_args()
    if (args.server is None) != (args.model is None):
        parser.error("--server and --model go together")
    return args


def main() -> None:
    args = parse_args()
    if args.server is not None:
        report = run(args.server, args.model, args, args.server_pid)
    else:
        with tempfile.TemporaryDirectory(prefix="pandr-serve-") as tmp:
            process, url = start_server(Path(tmp) / "data")
            try:
                collect(url)
                with PandrClient(url) as api:
                    model_id = train(api)
                report = run(url, model_id, args, process.pid)
            finally:
                process.terminate()
                process.wait(30)
    write_report(report, args)


def write_report(report: dict[str, Any], args: argparse.Namespace) -> None:
    report = {"measured": datetime.now(UTC).isoformat(timespec="seconds"),
              "machine": {"platform": platform.platform(), "cpus": os.cpu_count(),
                          "python": platform.python_version(), "torch": torch.__version__},
              "domain": DOMAIN, "server": args.server or "own (smoke collection + training)",
              "steps": args.steps, "starts": args.starts, "context_steps": args.context_steps,
              "warmup": args.warmup, **report}
    args.output.parent.mkdir(parents=True, exist_ok=True)
    tmp_output = args.output.with_suffix(".json.tmp")
    tmp_output.write_text(json.dumps(report, indent=2) + "\n")
    tmp_output.replace(args.output)


if __name__ == "__main__":
    main()
