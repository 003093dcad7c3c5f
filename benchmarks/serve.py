"""Serving latency: `/infer-context` and `/adapt` over HTTP against the same computation
in process, measured in the same run.

    .venv/bin/python benchmarks/serve.py [--requests 300] [--backends sqlite,postgres]
        [--server URL --model ID]

Without --server it starts its own `server serve` process on a free loopback port for each
of --backends in turn (PANDR_DATA_DIR a temporary directory; on Postgres, PANDR_DATABASE_URL
a fresh database of a throwaway cluster, benchmarks/postgres.py, fsync off as in the tests;
without Postgres binaries its rows are skipped with a one-line note), collects the
spaceship-charge smoke preset (`client collect --preset smoke`) and trains a pandr smoke
model through that server's API, then measures it and stops it before the next backend's
server starts. Each backend's server collects and trains its own model, the simplest
honest way to give both the same dataset and model: the same preset and code on either
store (copying a model row would take its dataset, episodes and job rows along), and each
backend's HTTP / in-process ratio is against its own checkpoint. The in-process side loads
that checkpoint (GET /models/{id}/weights, the file the server serves) with
server.learning.checkpoint.model_from_safetensors and calls
server.learning.inference.encode_context / adapt on the same inputs, with one torch thread
like the server.

Two HTTP clients, each one persistent keep-alive connection: the standard library's
http.client, the least client code there is on top of the server's latency (the
verdict's), and httpx, what `client run` uses, whose own cost (about 0.6 ms of CPU a
request here, twice http.client's) is reported beside it. Each measured HTTP request is
paired with the in-process call just before it (in process, http.client, in process,
httpx, ...), so load drift hits both sides alike and every HTTP call finds the server
idle for as long. The HTTP side includes the client's JSON encoding and decoding, the
transfer, validation, the model-row read and, for /adapt, the Adaptation row written
before the answer; each answer's Server-Timing header (the computation, and the service
call around it) splits that time into computation, service around it, and outside the
service. CPU columns (ms per call, means): the in-process call's thread CPU, and, with
its own server, the server process's CPU per request (/proc; the load-independent cost).
Prints a table per backend and writes JSON (default benchmarks/results/serve.json) with a
plot beside it (serve.png: the latency distributions and where the time goes, of SQLite's
run where it ran, else the first). The JSON's `backends` holds each backend's run, each
with its verdict on the same targets; SQLite's run also stays at the top level (`rows`,
`verdict`, ...) as before (with --server, that server's run, and no `backends`).
"""

from __future__ import annotations

import argparse
import functools
import http.client
import json
import os
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import httpx
import numpy as np
import torch

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT) not in sys.path:  # run as a script: `benchmarks` from the repository root
    sys.path.insert(0, str(REPO_ROOT))

from benchmarks.live_server import SMOKE_DOMAIN, LiveServer, smoke_model
from benchmarks.machine import machine
from benchmarks.postgres import PostgresCluster, add_backends_argument, backend_clusters
from client.api import PandrClient, http_client, parse_server_timing
from server.learning import inference
from server.learning.checkpoint import model_from_safetensors
from server.learning.model import TrainedModel

DATASET = "bench-serve"
RESULTS = Path(__file__).resolve().parent / "results" / "serve.json"
TARGET_RATIO = 1.5
TARGET_ADAPT_P50_MS = 15.0
CLIENTS = ("http.client", "httpx")
VERDICT_CLIENT = "http.client"


@dataclass
class Answered:
    """An HTTP answer's JSON body and its Server-Timing metrics (ms)."""

    body: Any
    timing: dict[str, float]


@dataclass
class Case:
    """One endpoint under test: the HTTP request through each client, and the same
    computation in process."""

    name: str
    http: dict[str, Callable[[], Answered]]
    local: Callable[[], Any]


def load_model(client: PandrClient, model_id: int) -> TrainedModel:
    config = client.get_model(model_id)["config"]
    return model_from_safetensors(client.get_model_weights(model_id), config)


def make_inputs(
    model: TrainedModel, context_steps: int, states: int, seed: int = 0
) -> dict[str, np.ndarray]:
    spec = model.spec
    rng = np.random.default_rng(seed)
    return {
        "observations": rng.uniform(0, 5, (context_steps, spec.obs_dim)),
        "actions": rng.uniform(-3, 3, (context_steps, spec.act_dim)),
        "rewards": np.zeros(context_steps),
        "next_observations": rng.uniform(0, 5, (context_steps, spec.obs_dim)),
        "initial_states": rng.uniform(0, 5, (states, spec.obs_dim)),
    }


class StdlibClient:
    """POSTs JSON through the standard library's http.client on one keep-alive connection."""

    def __init__(self, url: str, timeout_s: float = 60.0) -> None:
        parsed = urlsplit(url)
        self.connection = http.client.HTTPConnection(
            parsed.hostname, parsed.port, timeout=timeout_s
        )

    def post(self, path: str, body: dict) -> Answered:
        self.connection.request(
            "POST",
            path,
            body=json.dumps(body).encode(),
            headers={"content-type": "application/json"},
        )
        response = self.connection.getresponse()
        content = response.read()
        if response.status != 200:
            raise RuntimeError(f"POST {path}: {response.status} {content[:300]!r}")
        return Answered(
            json.loads(content), parse_server_timing(response.getheader("server-timing"))
        )

    def close(self) -> None:
        self.connection.close()


class HttpxClient:
    """POSTs JSON through httpx, as the pandr client does."""

    def __init__(self, http: httpx.Client) -> None:
        self.http = http

    def post(self, path: str, body: dict) -> Answered:
        response = self.http.post(path, json=body)
        response.raise_for_status()
        return Answered(response.json(), parse_server_timing(response.headers["server-timing"]))


def cases(
    clients: dict[str, StdlibClient | HttpxClient],
    model: TrainedModel,
    model_id: int,
    inputs: dict[str, np.ndarray],
    steps: int,
    starts: int,
) -> list[Case]:
    keys = ("observations", "actions", "rewards", "next_observations")
    context = {key: inputs[key].tolist() for key in keys}
    z_e = inference.encode_context(
        model, inputs["observations"], inputs["actions"], inputs["next_observations"]
    ).tolist()
    states = inputs["initial_states"]
    infer_body = {"model": model_id, "context": context}
    adapt_body = {
        "model": model_id,
        "z_e": z_e,
        "initial_states": states.tolist(),
        "steps": steps,
        "starts": starts,
    }

    def post(path: str, body: dict) -> dict[str, Callable[[], Answered]]:
        return {
            name: functools.partial(client.post, path, body) for name, client in clients.items()
        }

    def local_infer() -> Any:
        obs, act, nxt = (
            np.asarray(context[k], np.float32)
            for k in ("observations", "actions", "next_observations")
        )
        return inference.encode_context(model, obs, act, nxt)

    def local_adapt() -> Any:
        return inference.adapt(
            model,
            np.asarray(z_e, np.float32),
            np.asarray(states, np.float32),
            steps=steps,
            starts=starts,
        )

    label = f"{len(states)} state{'s' if len(states) > 1 else ''}"
    return [
        Case(
            f"/infer-context ({len(context['actions'])} steps)",
            post("/infer-context", infer_body),
            local_infer,
        ),
        Case(
            f"/adapt ({steps} steps, {starts} starts, {label})",
            post("/adapt", adapt_body),
            local_adapt,
        ),
    ]


def check_same_answer(case: Case) -> None:
    """Every HTTP answer must be the in-process one (same z_e / z_pi), else timing is moot."""
    local = case.local()
    for client, call in case.http.items():
        remote = call().body
        if isinstance(local, np.ndarray):
            expected, got = local, np.asarray(remote["z_e"])
        else:
            expected, got = np.asarray(local["z_pi"]), np.asarray(remote["z_pi"])
        if not np.allclose(expected, got, rtol=1e-5, atol=1e-6):
            raise RuntimeError(
                f"{case.name}: the answer through {client} differs from the in-process one"
            )


def process_cpu_s(pid: int | None) -> float | None:
    """User + system CPU seconds of process `pid` (all its threads), from /proc."""
    if pid is None:
        return None
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


@dataclass
class ClientTimings:
    """One client's HTTP requests, each with the in-process call just before it."""

    local_ms: list[float] = field(default_factory=list)
    http_ms: list[float] = field(default_factory=list)
    server_compute_ms: list[float] = field(default_factory=list)  # Server-Timing
    server_service_ms: list[float] = field(default_factory=list)  # Server-Timing


@dataclass
class Timings:
    clients: dict[str, ClientTimings]
    local_cpu_ms: float  # mean thread CPU of one in-process call
    server_cpu_ms: float | None  # mean server-process CPU per HTTP request (own server only)

    @property
    def local_ms(self) -> list[float]:
        return [ms for timings in self.clients.values() for ms in timings.local_ms]


def time_pairs(case: Case, requests: int, warmup: int, server_pid: int | None) -> Timings:
    for _ in range(warmup):
        for call in case.http.values():
            case.local()
            call()
    clients = {name: ClientTimings() for name in case.http}
    local_cpu = 0.0
    server_start = process_cpu_s(server_pid)
    for _ in range(requests):
        for name, call in case.http.items():
            start, cpu = time.perf_counter(), time.thread_time()
            case.local()
            middle = time.perf_counter()
            local_cpu += time.thread_time() - cpu
            answered = call()
            end = time.perf_counter()
            timings = clients[name]
            timings.local_ms.append((middle - start) * 1e3)
            timings.http_ms.append((end - middle) * 1e3)
            timings.server_compute_ms.append(answered.timing["compute"])
            timings.server_service_ms.append(answered.timing["service"])
    calls = requests * len(case.http)
    server_end = process_cpu_s(server_pid)
    server_cpu = None if server_start is None else (server_end - server_start) / calls * 1e3
    return Timings(clients, local_cpu / calls * 1e3, server_cpu)


def percentiles(ms: list[float]) -> dict[str, float]:
    ordered = sorted(ms)
    return {
        "p50_ms": statistics.median(ordered),
        "p99_ms": ordered[min(len(ordered) - 1, int(0.99 * len(ordered)))],
        "mean_ms": statistics.fmean(ordered),
    }


def floor_ms(http: httpx.Client, requests: int) -> dict[str, float]:
    """GET /health: the round trip of the HTTP stack with no work behind it."""
    samples = []
    for _ in range(requests):
        start = time.perf_counter()
        http.get("/health").raise_for_status()
        samples.append((time.perf_counter() - start) * 1e3)
    return percentiles(samples)


def client_row(timings: ClientTimings, local_p50_ms: float) -> dict[str, Any]:
    remote = percentiles(timings.http_ms)
    pair_ratios = [
        h / max(loc, 1e-9) for h, loc in zip(timings.http_ms, timings.local_ms, strict=True)
    ]
    service_extra = [
        s - c for s, c in zip(timings.server_service_ms, timings.server_compute_ms, strict=True)
    ]
    outside = [h - s for h, s in zip(timings.http_ms, timings.server_service_ms, strict=True)]
    return {
        "http": remote,
        "ratio_p50": remote["p50_ms"] / local_p50_ms,
        "samples_ms": [round(ms, 3) for ms in timings.http_ms],
        "ratio_per_pair_median": statistics.median(pair_ratios),
        "server_breakdown_p50_ms": {
            "computation": statistics.median(timings.server_compute_ms),
            "service_around_it": statistics.median(service_extra),
            "outside_the_service": statistics.median(outside),
        },
    }


def measure(case: Case, requests: int, warmup: int, server_pid: int | None) -> dict[str, Any]:
    check_same_answer(case)
    timings = time_pairs(case, requests, warmup, server_pid)
    local = percentiles(timings.local_ms)
    return {
        "endpoint": case.name,
        "requests": requests,
        "in_process": local,
        "in_process_samples_ms": [round(ms, 3) for ms in timings.local_ms],
        "clients": {
            name: client_row(client, local["p50_ms"]) for name, client in timings.clients.items()
        },
        "in_process_cpu_ms": timings.local_cpu_ms,
        "server_cpu_ms_per_request": timings.server_cpu_ms,
    }


def print_table(rows: list[dict[str, Any]], floor: dict[str, float], requests: int) -> None:
    print(
        f"{requests} requests per endpoint and client, each after the same computation in "
        f"process; one torch thread; load average "
        f"{', '.join(f'{x:.2f}' for x in os.getloadavg())}"
    )
    print(f"{'':<42} {'in process':>17} {'http.client':>24} {'httpx':>24}")
    print(
        f"{'endpoint':<42} {'p50':>8} {'p99':>8} {'p50':>8} {'p99':>7} {'ratio':>7} "
        f"{'p50':>8} {'p99':>7} {'ratio':>7} {'CPU in-proc':>11} {'CPU server':>10}"
    )
    for row in rows:
        local, server_cpu = row["in_process"], row["server_cpu_ms_per_request"]
        line = f"{row['endpoint']:<42} {local['p50_ms']:>8.2f} {local['p99_ms']:>8.2f}"
        for client in CLIENTS:
            measured = row["clients"][client]
            line += (
                f" {measured['http']['p50_ms']:>8.2f} {measured['http']['p99_ms']:>7.2f} "
                f"{measured['ratio_p50']:>7.2f}"
            )
        print(
            f"{line} {row['in_process_cpu_ms']:>11.2f} "
            f"{'-' if server_cpu is None else f'{server_cpu:.2f}':>10}"
        )
    print(
        f"{'GET /health through httpx (HTTP floor)':<42} {'':>17} {'':>24} "
        f"{floor['p50_ms']:>8.2f} {floor['p99_ms']:>7.2f}"
    )
    print(
        "\nWhere an HTTP request's time goes (p50 ms, from the answers' Server-Timing): the "
        "computation in the server; the service around it (model lookup, Adaptation row, "
        "JSON); outside the service (HTTP both ways, uvicorn, the route, the client)"
    )
    print(
        f"{'endpoint':<42} {'computation':>11} {'service':>8} "
        + " ".join(f"{'outside, ' + client:>20}" for client in CLIENTS)
    )
    for row in rows:
        parts = row["clients"][VERDICT_CLIENT]["server_breakdown_p50_ms"]
        outside = " ".join(
            f"{row['clients'][c]['server_breakdown_p50_ms']['outside_the_service']:>20.2f}"
            for c in CLIENTS
        )
        print(
            f"{row['endpoint']:<42} {parts['computation']:>11.2f} "
            f"{parts['service_around_it']:>8.2f} {outside}"
        )


def verdict(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The targets on the 1-state /adapt row, through http.client; httpx's beside them."""
    first = next(row for row in rows if row["endpoint"].startswith("/adapt"))
    result: dict[str, Any] = {
        "client": VERDICT_CLIENT,
        "ratio_target": TARGET_RATIO,
        "p50_target_ms": TARGET_ADAPT_P50_MS,
    }
    for client in CLIENTS:
        measured = first["clients"][client]
        prefix = "" if client == VERDICT_CLIENT else f"{client}_"
        result[f"{prefix}adapt_ratio_p50"] = measured["ratio_p50"]
        result[f"{prefix}adapt_http_p50_ms"] = measured["http"]["p50_ms"]
        result[f"{prefix}ratio_met"] = measured["ratio_p50"] <= TARGET_RATIO
        result[f"{prefix}p50_met"] = measured["http"]["p50_ms"] < TARGET_ADAPT_P50_MS
        print(
            f"/adapt HTTP / in-process p50 through {client}: {measured['ratio_p50']:.2f} "
            f"(target <= {TARGET_RATIO}); HTTP p50 {measured['http']['p50_ms']:.2f} ms "
            f"(target < {TARGET_ADAPT_P50_MS} ms)"
        )
    return result


def run(
    url: str, model_id: int, args: argparse.Namespace, server_pid: int | None = None
) -> dict[str, Any]:
    torch.set_num_threads(1)  # as the server (server/app.py lifespan)
    with PandrClient(url) as api:
        model = load_model(api, model_id)
    rows = []
    load_before = os.getloadavg()
    stdlib = StdlibClient(url)
    with http_client(base_url=url, timeout=60.0) as http:
        clients = {"http.client": stdlib, "httpx": HttpxClient(http)}
        for count in args.states:
            inputs = make_inputs(model, args.context_steps, count)
            selected = cases(clients, model, model_id, inputs, args.steps, args.starts)
            if rows:  # /infer-context does not depend on the initial states: once is enough
                selected = selected[1:]
            rows.extend(measure(case, args.requests, args.warmup, server_pid) for case in selected)
        floor = floor_ms(http, args.requests)
    stdlib.close()
    print_table(rows, floor, args.requests)
    return {
        "model": model_id,
        "rows": rows,
        "health_floor": floor,
        "verdict": verdict(rows),
        "load_average_before": load_before,
        "load_average_after": os.getloadavg(),
    }


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--server", help="benchmark this server instead of starting one")
    parser.add_argument("--model", type=int, help="with --server: the pandr model to use")
    parser.add_argument(
        "--server-pid", type=int, help="with --server: its process id, for the server CPU column"
    )
    add_backends_argument(parser, "; each its own server, unless --server")
    parser.add_argument("--requests", type=int, default=300)
    parser.add_argument("--warmup", type=int, default=30)
    parser.add_argument("--steps", type=int, default=100, help="gradient-ascent steps")
    parser.add_argument("--starts", type=int, default=16)
    parser.add_argument(
        "--states",
        type=int,
        nargs="+",
        default=[1, 5],
        help="initial-state counts to time /adapt with (client run sends 5)",
    )
    parser.add_argument("--context-steps", type=int, default=50)
    parser.add_argument("--output", type=Path, default=RESULTS)
    args = parser.parse_args()
    if (args.server is None) != (args.model is None):
        parser.error("--server and --model go together")
    return args


def own_server_run(
    backend: str, tmp: Path, cluster: PostgresCluster | None, args: argparse.Namespace
) -> dict[str, Any]:
    """Start a server on `backend`, train its smoke model, measure it, stop it."""
    env = {} if cluster is None else {"PANDR_DATABASE_URL": cluster.create_database("serve")}
    data_dir, log_path = tmp / f"data-{backend}", tmp / f"server-{backend}.log"
    with LiveServer(data_dir, env=env, log_path=log_path) as server:
        model_id = smoke_model(server.url, DATASET, timeout_s=600.0)
        print(f"\n{backend}: own server, model {model_id}")
        return {"backend": backend, **run(server.url, model_id, args, server.pid)}


def own_servers(args: argparse.Namespace) -> dict[str, dict[str, Any]]:
    """One run per backend that can run, one after the other."""
    with (
        tempfile.TemporaryDirectory(prefix="pandr-serve-") as tmp,
        backend_clusters(args.backends) as clusters,
    ):
        return {
            name: own_server_run(name, Path(tmp), cluster, args)
            for name, cluster in clusters.items()
        }


def compare(runs: dict[str, dict[str, Any]]) -> None:
    """The 1-state /adapt HTTP / in-process p50 ratio (and HTTP p50) of each backend."""
    print()
    for client in CLIENTS:
        prefix = "" if client == VERDICT_CLIENT else f"{client}_"
        measured = ", ".join(
            f"{name} {run['verdict'][f'{prefix}adapt_ratio_p50']:.2f} "
            f"({run['verdict'][f'{prefix}adapt_http_p50_ms']:.2f} ms)"
            for name, run in runs.items()
        )
        print(f"/adapt HTTP / in-process p50 (HTTP p50) through {client}: {measured}")


def main() -> None:
    args = parse_args()
    if args.server is not None:
        write_report(run(args.server, args.model, args, args.server_pid), None, args)
        return
    runs = own_servers(args)
    compare(runs)
    write_report(runs.get("sqlite"), runs, args)


def write_report(
    primary: dict[str, Any] | None,
    runs: dict[str, dict[str, Any]] | None,
    args: argparse.Namespace,
) -> None:
    """`primary` (SQLite's run, or the --server one) at the top level, as before; `runs`,
    every backend's, under `backends`; the plot of the first."""
    report = {
        "measured": datetime.now(UTC).isoformat(timespec="seconds"),
        "machine": machine(torch=torch.__version__),
        "domain": SMOKE_DOMAIN,
        "server": args.server or "own, one per backend (smoke collection + training)",
        "steps": args.steps,
        "starts": args.starts,
        "context_steps": args.context_steps,
        "warmup": args.warmup,
        **(primary or {}),
        **({} if runs is None else {"backends": runs}),
    }
    args.output.parent.mkdir(parents=True, exist_ok=True)
    tmp_output = args.output.with_suffix(".json.tmp")
    tmp_output.write_text(json.dumps(report, indent=2) + "\n")
    tmp_output.replace(args.output)
    shown = primary or next(iter((runs or {}).values()), None)
    if shown is not None:
        plot(shown, report["measured"], args.output.with_suffix(".png"))


def plot(measured_run: dict[str, Any], measured: str, path: Path) -> None:
    """One run's plot. Left: the 1-state /adapt latencies in process and through each
    client (empirical CDF, the target 1.5x the in-process p50 dashed). Right: where each
    request's p50 time goes, per endpoint and client."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = measured_run["rows"]
    adapt = next(row for row in rows if row["endpoint"].startswith("/adapt"))
    fig, (cdf, bars) = plt.subplots(1, 2, figsize=(12, 4.2))
    series = {
        "in process": adapt["in_process_samples_ms"],
        **{client: adapt["clients"][client]["samples_ms"] for client in CLIENTS},
    }
    for label, samples in series.items():
        ordered = np.sort(samples)
        cdf.plot(ordered, np.arange(1, len(ordered) + 1) / len(ordered), label=label)
    cdf.axvline(
        TARGET_RATIO * adapt["in_process"]["p50_ms"],
        color="grey",
        linestyle="--",
        label=f"{TARGET_RATIO}x in-process p50",
    )
    right = 1.15 * max(np.percentile(samples, 99) for samples in series.values())
    cdf.set(
        xlim=(0, right),
        xlabel="ms (up to the slowest p99; longer tails cut off)",
        ylabel="fraction of requests",
        title=adapt["endpoint"],
    )
    cdf.legend(fontsize=8)
    labels, parts = [], {"computation": [], "service_around_it": [], "outside_the_service": []}
    for row in rows:
        for client in CLIENTS:
            labels.append(f"{row['endpoint']}\n{client}")
            for part in parts:
                parts[part].append(row["clients"][client]["server_breakdown_p50_ms"][part])
    left = np.zeros(len(labels))
    for part, values in parts.items():
        bars.barh(labels, values, left=left, label=part.replace("_", " "))
        left += np.asarray(values)
    bars.invert_yaxis()
    bars.tick_params(axis="y", labelsize=7)
    bars.set(xlabel="ms (p50 of each part)", title="where a request's time goes")
    bars.legend(fontsize=8)
    backend = measured_run.get("backend", "given server")
    fig.suptitle(f"benchmarks/serve.py, {measured}, {backend}", fontsize=9)
    fig.tight_layout()
    tmp_path = path.with_suffix(".png.tmp")
    fig.savefig(tmp_path, dpi=110, format="png")
    plt.close(fig)
    tmp_path.replace(path)


if __name__ == "__main__":
    main()
