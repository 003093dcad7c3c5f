"""The paper's comparison on one domain, from one `bench` dataset (issue 7).

    .venv/bin/python benchmarks/paper.py --domain spaceship-charge
    nohup .venv/bin/python benchmarks/paper.py --domain D > benchmarks/runs/D.log 2>&1 &
    .venv/bin/python benchmarks/paper.py --report-only      # docs/results.md from the JSONs

Steps: (1) start a server on the data dir (or use --server); (2) collect the dataset with
`client collect` unless it is complete; (3) submit every missing training job (pandr and
pdvf x --seeds-main, the ablations x --seeds-ablation; finished models are found by
dataset, algorithm, seed and preset); (4) baselines on the 5 test variants: the oracle
(the collector trained there), every train collector, a random policy; (5) each model as
it finishes: per test variant 50 probe steps with a training collector, /infer-context,
one /adapt call recording every GA step, then selections (docs/results.md) and
evaluation episodes; (6) z_e of probe contexts of every variant; (7) the JSON and the doc.

Every computed piece is a *cell* appended to <state-dir>/cells.jsonl (a complete JSON
line per cell, fsynced; a torn last line left by a kill is ignored), so a rerun computes
only what is missing. Evaluation seeds are the same for every method on a variant.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import httpx
import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from benchmarks import paper_report, paper_scores  # noqa: E402
from benchmarks.paper_eval import DecodedSet, PolicyList, RandomPolicy, returns_by_row  # noqa: E402
from client import rollout  # noqa: E402
from client.adaptation import fetch_decoder, probe_collector  # noqa: E402
from client.api import PandrClient  # noqa: E402
from shared.domains import DOMAINS, get_domain, make_env  # noqa: E402
from shared.policy import actor_from_safetensors  # noqa: E402

MAIN = ("pandr", "pdvf")
ABLATIONS = ("pdvf-cer", "pdvf-naga", "pandr-no-mi", "pandr-qa", "pandr-no-min-mi",
             "pandr-no-max-mi")
CLOSED_FORM = {"pdvf", "pdvf-cer", "pandr-qa"}  # quadratic value: no GA, no tables
PROBE_STEPS = 50
GA_STEPS = 100
TABLE_STEPS = (10, 20, 50, 100, 200)
EVAL_EVERY: tuple[paper_scores.Every, ...] = (1, 2, 5, 10, 20, "last")
START_STATES = 8
FINAL = {"succeeded", "failed", "cancelled", "interrupted"}
SMOKE_ALGORITHMS = ("pandr", "pdvf", "pandr-no-mi")
log = logging.getLogger("paper")


@dataclass(frozen=True)
class Plan:
    domain: str
    dataset: str
    collect_preset: str
    train_preset: str
    algorithms: tuple[str, ...]
    seeds_main: int
    seeds_ablation: int
    tables: tuple[str, ...]
    episodes: int
    online_episodes: int
    online_every: int
    pca_probes: int
    mode: str
    init: str = "random"  # GA starting points: random, or the training collectors' z_pi

    def seeds(self, algorithm: str) -> list[int]:
        return list(range(self.seeds_main if algorithm in MAIN else self.seeds_ablation))

    def runs(self) -> list[tuple[str, int]]:
        """(algorithm, seed) in training order: main algorithms first, seed by seed."""
        order = sorted(self.algorithms, key=lambda a: (a not in MAIN, self.algorithms.index(a)))
        depth = max(self.seeds_main, self.seeds_ablation)
        return [(a, s) for s in range(depth) for a in order if s in self.seeds(a)]

    def ga_steps_for(self, algorithm: str) -> int:
        return max(TABLE_STEPS) if algorithm in self.tables else GA_STEPS


class Seeds:
    """Reset seeds by purpose; every method on a variant shares them."""

    @staticmethod
    def evaluation(variant: int, episodes: int) -> list[int]:
        return [variant * 1_000_000 + i for i in range(episodes)]

    @staticmethod
    def selection(variant: int, episodes: int) -> list[int]:
        return [variant * 1_000_000 + 200_000 + i for i in range(episodes)]

    @staticmethod
    def starts(variant: int) -> list[int]:
        return [variant * 1_000_000 + 300_000 + i for i in range(START_STATES)]

    @staticmethod
    def probe(variant: int, seed: int) -> int:
        return variant * 1_000_000 + 400_000 + seed * 1000

    @staticmethod
    def pca(variant: int, probe: int) -> int:
        return variant * 1_000_000 + 600_000 + probe * 1000


class CellStore:
    """Append-only JSON lines {"key", "value"}; the last line per key wins."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.cells: dict[str, Any] = {}
        self.computed = 0
        if path.exists():
            data = path.read_bytes()
            end = data.rfind(b"\n") + 1
            if end < len(data):  # a torn last line from a killed run: drop it
                with open(path, "r+b") as handle:
                    handle.truncate(end)
            for line in data[:end].decode().splitlines():
                row = json.loads(line)
                self.cells[row["key"]] = row["value"]
        self.loaded = len(self.cells)

    def get(self, key: str) -> Any:
        return self.cells.get(key)

    def __contains__(self, key: str) -> bool:
        return key in self.cells

    def put_many(self, items: Mapping[str, Any]) -> None:
        if not items:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        text = "".join(json.dumps({"key": k, "value": v}) + "\n" for k, v in items.items())
        with open(self.path, "a") as handle:
            handle.write(text)
            handle.flush()
            os.fsync(handle.fileno())
        self.cells.update(items)
        self.computed += len(items)

    def put(self, key: str, value: Any) -> None:
        self.put_many({key: value})


def z_hash(z_pi: Sequence[float]) -> str:
    return hashlib.sha1(json.dumps([float(x) for x in z_pi]).encode()).hexdigest()[:16]


@dataclass
class ModelRun:
    algorithm: str
    seed: int
    model: dict[str, Any]
    job: dict[str, Any] | None = None

    @property
    def key(self) -> str:
        digest = self.model["weights_sha256"][:10]
        return f"{self.algorithm}/s{self.seed}/m{self.model['id']}-{digest}"


@dataclass
class Evaluated:
    """One model on one test variant: evaluation-episode means of each selection."""

    zero_shot: float
    online: float
    online_extra: int
    probe_policy: int
    ga_zero_shot: dict[str, float] = field(default_factory=dict)
    ga_online: dict[str, float] = field(default_factory=dict)
    every: dict[str, float] = field(default_factory=dict)
    every_extra: dict[str, int] = field(default_factory=dict)


class Harness:
    def __init__(self, api: PandrClient, plan: Plan, cells: CellStore) -> None:
        self.api, self.plan, self.cells = api, plan, cells
        self.spec = get_domain(plan.domain)
        self._actors: dict[int, Any] = {}
        self._policies: dict[int, dict[str, Any]] | None = None

    # Dataset

    def collectors(self) -> dict[int, dict[str, Any]]:
        """The dataset's collectors by variant (names `<dataset>/collector-v<variant>`)."""
        if self._policies is None:
            prefix = f"{self.plan.dataset}/collector-v"
            found = {}
            for policy in sorted(self.api.list_policies(self.plan.domain), key=lambda p: p["id"]):
                name = policy.get("name") or ""
                if name.startswith(prefix) and name[len(prefix):].isdigit():
                    found[int(name[len(prefix):])] = policy
            self._policies = found
        return self._policies

    def dataset_complete(self) -> bool:
        try:
            summary = self.api.dataset_summary(self.plan.dataset)
        except Exception:  # noqa: BLE001 - 404: not there yet
            return False
        collectors = self.collectors()
        if set(collectors) != {v.id for v in self.spec.variants}:
            return False
        train_ids = {collectors[v]["id"] for v in self.spec.train_variants}
        pairs = {(p["variant"], p["policy"]) for p in summary["pairs"] if p["episodes"] > 0}
        return all((v, c) in pairs for v in self.spec.train_variants for c in train_ids)

    def ensure_dataset(self, workers: int) -> None:
        if self.dataset_complete():
            log.info("dataset %s is complete on the server", self.plan.dataset)
            return
        log.info("collecting %s (preset %s)", self.plan.dataset, self.plan.collect_preset)
        start = time.monotonic()
        command = [sys.executable, "-m", "client.cli", "collect", "--domain", self.plan.domain,
                   "--preset", self.plan.collect_preset, "--dataset", self.plan.dataset,
                   "--server", self.api.base_url, "--workers", str(workers), "--quiet"]
        done = subprocess.run(command, cwd=REPO, capture_output=True, text=True)
        log.info("collect exited %d:\n%s%s", done.returncode, done.stdout, done.stderr)
        if done.returncode != 0:
            raise RuntimeError(f"collect failed with status {done.returncode}")
        self._policies = None
        previous = self.cells.get(f"collect|{self.plan.dataset}") or {"wall_s": 0.0}
        self.cells.put(f"collect|{self.plan.dataset}",
                       {"wall_s": previous["wall_s"] + time.monotonic() - start,
                        "preset": self.plan.collect_preset})

    # Training

    def _ours(self, job: Mapping[str, Any]) -> bool:
        return (job["dataset"] == self.plan.dataset and job["preset"] == self.plan.train_preset
                and not job["config"])

    def submit_missing(self) -> dict[tuple[str, int], dict[str, Any]]:
        """Job (or finished model's job) per planned (algorithm, seed); submits what lacks."""
        jobs: dict[tuple[str, int], dict[str, Any]] = {}
        for job in sorted(self.api.list_jobs(), key=lambda j: j["id"]):
            if self._ours(job) and not (job["state"] in FINAL and job["state"] != "succeeded"):
                jobs[(job["algorithm"], job["seed"])] = job  # the newest live or good one
        for algorithm, seed in self.plan.runs():
            if (algorithm, seed) not in jobs:
                jobs[(algorithm, seed)] = self.api.submit_job(
                    self.plan.dataset, algorithm, seed=seed, preset=self.plan.train_preset)
                log.info("submitted %s seed %d: job %d", algorithm, seed,
                         jobs[(algorithm, seed)]["id"])
        return jobs

    def wait_model(self, job: dict[str, Any], retries: int = 1) -> ModelRun:
        last_log = time.monotonic()
        while job["state"] not in FINAL:
            time.sleep(2.0)
            job = self.api.get_job(job["id"])
            if time.monotonic() - last_log > 60:
                log.info("waiting for job %d (%s seed %d): %s %s", job["id"], job["algorithm"],
                         job["seed"], job["state"], job["progress"].get("fraction"))
                last_log = time.monotonic()
        if job["state"] == "interrupted" and retries > 0:
            log.info("job %d was interrupted: submitting again", job["id"])
            again = self.api.submit_job(job["dataset"], job["algorithm"], seed=job["seed"],
                                        preset=job["preset"])
            return self.wait_model(again, retries - 1)
        if job["state"] != "succeeded":
            raise RuntimeError(f"job {job['id']} ({job['algorithm']} seed {job['seed']}) "
                               f"ended {job['state']}: {job['error']}")
        return ModelRun(job["algorithm"], job["seed"], self.api.get_model(job["model"]), job)

    # Rollouts

    def make(self, variant: int):
        return lambda: make_env(self.plan.domain, variant)

    def actor(self, policy: Mapping[str, Any]):
        if policy["id"] not in self._actors:
            weights = self.api.get_policy_weights(policy["id"])
            self._actors[policy["id"]] = actor_from_safetensors(weights, policy["architecture"])
        return self._actors[policy["id"]]

    def returns(self, variant: int, keys: Sequence[str], build, seeds: Sequence[int],
                envs: int = 64) -> dict[str, list[float]]:
        """Cached returns per key; `build(missing_keys)` makes the policy set to fill gaps."""
        missing = [k for k in dict.fromkeys(keys) if k not in self.cells]
        if missing:
            rows = returns_by_row(self.make(variant), build(missing), seeds, envs)
            self.cells.put_many(dict(zip(missing, rows, strict=True)))
        return {k: self.cells.get(k) for k in keys}

    # Baselines

    def baselines(self) -> dict[str, Any]:
        collectors = self.collectors()
        train = {v: collectors[v] for v in self.spec.train_variants}
        tests = self.spec.test_variants
        oracle, random_returns, oracle_ids = {}, {}, {}
        train_returns: dict[int, dict[int, list[float]]] = {p["id"]: {} for p in train.values()}
        env = make_env(self.plan.domain, tests[0])
        low, high = env.action_space.low, env.action_space.high
        env.close()
        for v in tests:
            seeds = Seeds.evaluation(v, self.plan.episodes)
            policies = {f"ret|policy:{p['weights_sha256'][:16]}|v{v}|eval{len(seeds)}": p
                        for p in [collectors[v], *train.values()]}
            random_key = f"ret|random|v{v}|eval{len(seeds)}"

            def build(missing, policies=policies, v=v, random_key=random_key):
                return PolicyList([RandomPolicy(low, high, seed=v) if k == random_key
                                   else self.actor(policies[k]) for k in missing])

            got = self.returns(v, [*policies, random_key], build, seeds)
            keys = list(policies)
            oracle[v], oracle_ids[str(v)] = got[keys[0]], collectors[v]["id"]
            for key in keys[1:]:
                train_returns[policies[key]["id"]][v] = got[key]
            random_returns[v] = got[random_key]
            log.info("baselines v%d: oracle %.4g, train mean %.4g, random %.4g", v,
                     np.mean(oracle[v]), np.mean([np.mean(r[v]) for r in train_returns.values()]),
                     np.mean(random_returns[v]))
        return {"oracle": oracle, "train": train_returns, "random": random_returns,
                "oracle_policies": oracle_ids}

    # Adaptation

    def adapt_cell(self, run: ModelRun, variant: int) -> dict[str, Any]:
        steps = self.plan.ga_steps_for(run.algorithm)
        key = f"adapt|{run.key}|v{variant}|steps{steps}"
        if self.plan.init != "random":
            key += f"|init-{self.plan.init}"
        if key in self.cells:
            return self.cells.get(key)
        make = self.make(variant)
        policy = probe_collector(self.api, run.model, None, run.seed)
        context = rollout.probe(make, self.actor(policy), PROBE_STEPS,
                                seed=Seeds.probe(variant, run.seed))
        inferred = self.api.infer_context(run.model["id"], context, domain=self.plan.domain)
        starts = rollout.initial_states(make, Seeds.starts(variant))
        answer = self.api.adapt(run.model["id"], starts, z_e=inferred["z_e"],
                                domain=self.plan.domain, steps=steps, record_every=1,
                                init=self.plan.init, seed=run.seed)
        value = {"probe_policy": policy["id"], "z_e": inferred["z_e"],
                 "nearest": inferred["nearest"][:3], "method": answer["method"],
                 "candidates": [{"step": c["step"], "z_pi": c["z_pi"],
                                 "predicted_value": c["predicted_value"]}
                                for c in answer["candidates"]]}
        self.cells.put(key, value)
        return value

    def evaluate(self, run: ModelRun, variant: int, decoder) -> Evaluated:
        cell = self.adapt_cell(run, variant)
        candidates = cell["candidates"]
        closed = cell["method"] == "closed_form"
        z_keys = [z_hash(c["z_pi"]) for c in candidates]
        plan = self.plan

        def scored(indices: Sequence[int], seeds: Sequence[int], tag: str) -> dict[int, float]:
            keys = {i: f"ret|{run.key}|v{variant}|z{z_keys[i]}|{tag}{len(seeds)}"
                    for i in indices}
            by_key = {k: i for i, k in keys.items()}

            def build(missing):
                return DecodedSet(decoder, np.array([candidates[by_key[k]]["z_pi"]
                                                     for k in missing]))

            got = self.returns(variant, list(keys.values()), build, seeds)
            return {i: float(np.mean(got[keys[i]])) for i in indices}

        selection_seeds = Seeds.selection(variant, plan.online_episodes)
        if closed:
            measured = scored(range(len(candidates)), selection_seeds, "sel")
            chosen = {"zero_shot": 0,
                      "online": paper_scores.best_measured(measured, list(range(len(candidates))))}
            extra = {"online": len(candidates) * plan.online_episodes}
        else:
            chosen, extra = self._ga_choices(run, candidates, scored, selection_seeds)
        evaluation = scored(sorted(set(chosen.values())), Seeds.evaluation(variant, plan.episodes),
                            "eval")
        result = Evaluated(zero_shot=evaluation[chosen["zero_shot"]],
                           online=evaluation[chosen["online"]], online_extra=extra["online"],
                           probe_policy=cell["probe_policy"])
        for name, index in chosen.items():
            kind, _, what = name.partition(":")
            if kind == "ga_zero_shot":
                result.ga_zero_shot[what] = evaluation[index]
            elif kind == "ga_online":
                result.ga_online[what] = evaluation[index]
            elif kind == "every":
                result.every[what] = evaluation[index]
                result.every_extra[what] = extra[name]
        return result

    def _ga_choices(self, run: ModelRun, candidates, scored, seeds):
        plan = self.plan
        last = candidates[-1]["step"]
        step_index = {c["step"]: i for i, c in enumerate(candidates)}
        main_steps = paper_scores.steps_for_every(plan.online_every, GA_STEPS)
        needed = {step_index[s] for s in main_steps}
        tables = run.algorithm in plan.tables
        if tables:
            needed |= {step_index[s] for s in paper_scores.steps_for_every(1, last)}
        measured = scored(sorted(needed), seeds, "sel")
        chosen = {"zero_shot": paper_scores.best_predicted(candidates, GA_STEPS),
                  "online": paper_scores.best_measured(measured,
                                                       [step_index[s] for s in main_steps])}
        extra = {"online": len(main_steps) * plan.online_episodes}
        if not tables:
            return chosen, extra
        for n in TABLE_STEPS:
            chosen[f"ga_zero_shot:{n}"] = paper_scores.best_predicted(candidates, n)
            upto = [step_index[s] for s in paper_scores.steps_for_every(1, n)]
            chosen[f"ga_online:{n}"] = paper_scores.best_measured(measured, upto)
        for every in EVAL_EVERY:
            steps = paper_scores.steps_for_every(every, last)
            name = f"every:{every}"
            chosen[name] = paper_scores.best_measured(measured, [step_index[s] for s in steps])
            extra[name] = 0 if every == "last" else len(steps) * plan.online_episodes
        return chosen, extra

    def evaluate_model(self, run: ModelRun) -> dict[int, Evaluated]:
        decoder = fetch_decoder(self.api, run.model)
        out = {}
        for v in self.spec.test_variants:
            out[v] = self.evaluate(run, v, decoder)
            log.info("%s seed %d v%d: zero-shot %.4g, online %.4g (+%d episodes)",
                     run.algorithm, run.seed, v, out[v].zero_shot, out[v].online,
                     out[v].online_extra)
        return out

    # z_e of every variant

    def z_e_points(self, run: ModelRun) -> list[dict[str, Any]]:
        collectors = self.collectors()
        train = [collectors[v] for v in self.spec.train_variants]
        points = []
        for variant in self.spec.variants:
            for j in range(self.plan.pca_probes):
                key = f"zemb|{run.key}|v{variant.id}|p{j}"
                if key not in self.cells:
                    policy = train[j % len(train)]
                    context = rollout.probe(self.make(variant.id), self.actor(policy),
                                            PROBE_STEPS, seed=Seeds.pca(variant.id, j))
                    inferred = self.api.infer_context(run.model["id"], context,
                                                      domain=self.plan.domain)
                    self.cells.put(key, {"z_e": inferred["z_e"], "probe_policy": policy["id"]})
                points.append({"variant": variant.id, "split": variant.split,
                               "z_e": self.cells.get(key)["z_e"]})
        return points


# Results


def algorithm_results(plan: Plan, algorithm: str, evaluated: Mapping[int, Mapping[int, Evaluated]],
                      runs: Mapping[int, ModelRun], variants: Sequence[int]) -> dict[str, Any]:
    def per_seed(getter) -> dict[int, dict[int, float]]:
        return {s: {v: getter(e) for v, e in by_v.items()} for s, by_v in evaluated.items()}

    extras = [e.online_extra for by_v in evaluated.values() for e in by_v.values()]
    online = paper_scores.aggregate(per_seed(lambda e: e.online), variants)
    online["extra_episodes"] = float(np.mean(extras))
    online["extra_episodes_total"] = int(np.sum(extras))
    result: dict[str, Any] = {
        "seeds": sorted(evaluated),
        "models": {str(s): runs[s].model["id"] for s in sorted(evaluated)},
        "method": "closed_form" if algorithm in CLOSED_FORM else "gradient_ascent",
        "zero_shot": paper_scores.aggregate(per_seed(lambda e: e.zero_shot), variants),
        "online": online,
        "train_s": {str(s): train_seconds(runs[s].job) for s in sorted(evaluated)},
        "train_steps": stage_steps(runs[min(evaluated)].model),
    }
    first = next(iter(next(iter(evaluated.values())).values()))
    if first.ga_online:
        result["ga_steps"] = {
            "zero_shot": {n: paper_scores.aggregate(per_seed(lambda e, n=n: e.ga_zero_shot[n]),
                                                    variants) for n in first.ga_zero_shot},
            "online": {n: paper_scores.aggregate(per_seed(lambda e, n=n: e.ga_online[n]),
                                                 variants) for n in first.ga_online}}
        for n, row in result["ga_steps"]["online"].items():
            row["extra_episodes"] = (int(n) + 1) * plan.online_episodes
        every = {}
        for k in first.every:
            every[k] = paper_scores.aggregate(per_seed(lambda e, k=k: e.every[k]), variants)
            every[k]["extra_episodes"] = first.every_extra[k]
        result["eval_every"] = {"ga_steps": max(TABLE_STEPS), "K": every}
    return result


STAGE_STEPS = ("joint_pretrain_steps", "representation_steps", "value_steps")


def stage_steps(model: Mapping[str, Any]) -> dict[str, int | None]:
    """Optimisation steps per training stage, as the model's config records them."""
    config = (model.get("config") or {}).get("train_config") or {}
    return {name: config.get(name) for name in STAGE_STEPS}


def train_seconds(job: Mapping[str, Any] | None) -> float | None:
    if not job or not job.get("started") or not job.get("finished"):
        return None
    start = datetime.fromisoformat(str(job["started"]).replace("Z", "+00:00"))
    end = datetime.fromisoformat(str(job["finished"]).replace("Z", "+00:00"))
    return (end - start).total_seconds()


def baseline_results(raw: Mapping[str, Any], probes: Mapping[int, int],
                     variants: Sequence[int]) -> dict[str, Any]:
    oracle = paper_scores.fixed_policy(raw["oracle"])
    oracle["policies"] = raw["oracle_policies"]
    random_ = paper_scores.fixed_policy(raw["random"])
    train = paper_scores.train_collectors(raw["train"], variants)
    by_seed = {s: {v: float(np.mean(raw["train"][p][v])) for v in variants}
               for s, p in probes.items()}
    probe = paper_scores.aggregate(by_seed, variants)
    probe["policies"] = {str(s): p for s, p in probes.items()}
    head = paper_scores.headroom(raw["oracle"], raw["train"], variants)
    span = oracle["mean"] - random_["mean"]
    head.update({"oracle": oracle["mean"], "train_mean": train["mean"],
                 "random": random_["mean"],
                 # the part of (oracle - random) that a blind pick of a collector loses
                 "share_of_oracle_minus_random": head["gap"] / span if span else None})
    return {"oracle": oracle, "train_collectors": train, "probe": probe, "random": random_,
            "headroom": head}


def add_scores(results: dict[str, Any]) -> None:
    base = results["baselines"]
    oracle, random_ = base["oracle"]["mean"], base["random"]["mean"]
    train = base["train_collectors"]["mean"]
    for entry in results["algorithms"].values():
        entry["scores"] = {
            sel: {"normalised": paper_scores.seed_scores(entry[sel]["per_seed"], random_, oracle),
                  "captured": paper_scores.seed_scores(entry[sel]["per_seed"], train, oracle)}
            for sel in ("zero_shot", "online")}


# Server and CLI


@contextmanager
def server_at(url: str | None, data_dir: Path, log_path: Path) -> Iterator[str]:
    if url:
        yield url.rstrip("/")
        return
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    data_dir.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "PANDR_DATA_DIR": str(data_dir), "PYTHONUNBUFFERED": "1"}
    env.pop("PANDR_DATABASE_URL", None)
    with open(log_path, "ab") as out:
        process = subprocess.Popen([sys.executable, "-m", "server.cli", "serve", "--host",
                                    "127.0.0.1", "--port", str(port)], cwd=REPO, env=env,
                                   stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
    address = f"http://127.0.0.1:{port}"
    try:
        wait_ready(address, process)
        log.info("server %s on data dir %s (pid %d)", address, data_dir, process.pid)
        yield address
    finally:
        process.send_signal(signal.SIGTERM)
        try:
            process.wait(30)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(10)


def wait_ready(address: str, process: subprocess.Popen, timeout_s: float = 120) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise RuntimeError(f"server exited with {process.returncode}")
        try:
            if httpx.get(f"{address}/ready", timeout=2.0).status_code == 200:
                return
        except httpx.TransportError:
            pass
        time.sleep(0.2)
    raise TimeoutError(f"server on {address} not ready in {timeout_s} s")


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--domain", choices=sorted(DOMAINS))
    p.add_argument("--server", help="a running server (default: start one on --data-dir)")
    p.add_argument("--data-dir", type=Path, help="server data dir (default: the state dir)")
    p.add_argument("--state-dir", type=Path,
                   help="cells, logs (default benchmarks/runs/<domain>)")
    p.add_argument("--dataset", help="default <domain>-<collect preset>")
    p.add_argument("--collect-preset", default="bench")
    p.add_argument("--collect-workers", type=int, default=2)
    p.add_argument("--train-preset", default="bench")
    p.add_argument("--algorithms", help="comma list (default: all eight)")
    p.add_argument("--seeds-main", type=int, default=7)
    p.add_argument("--seeds-ablation", type=int, default=3)
    p.add_argument("--tables", default="pandr",
                   help="algorithms with GA-steps and K tables (comma list)")
    p.add_argument("--episodes", type=int, default=5, help="evaluation episodes per variant")
    p.add_argument("--online-episodes", type=int, default=1,
                   help="episodes per candidate in online selection")
    p.add_argument("--online-every", type=int, default=1,
                   help="K of the main online selection (1: every GA iterate, as the paper)")
    p.add_argument("--init", choices=("random", "policies"), default="policies",
                   help="GA starting points: the training collectors' z_pi (default; close to "
                   "the paper's Alg. 3, which starts from the probe's z_pi) or random (its text)")
    p.add_argument("--pca-probes", type=int, default=5, help="z_e probes per variant")
    p.add_argument("--results-dir", type=Path,
                   help="default benchmarks/results (--smoke: <state-dir>/results)")
    p.add_argument("--doc", type=Path,
                   help="default docs/results.md (--smoke: <state-dir>/results.md)")
    p.add_argument("--smoke", action="store_true",
                   help="tiny: smoke presets, 1 seed, 2 episodes, pandr/pdvf/pandr-no-mi; "
                        "state under benchmarks/runs/<domain>-smoke, nothing committed touched")
    p.add_argument("--report-only", action="store_true",
                   help="only write the doc from the JSONs in --results-dir")
    args = p.parse_args(argv)
    if not args.report_only and not args.domain:
        p.error("--domain is required unless --report-only")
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
    unknown = set(algorithms) - {*MAIN, *ABLATIONS}
    if unknown:
        raise SystemExit(f"--algorithms: unknown {sorted(unknown)}")
    tables = tuple(a for a in args.tables.split(",") if a in algorithms and a not in CLOSED_FORM)
    return Plan(domain=args.domain, dataset=args.dataset or f"{args.domain}-{args.collect_preset}",
                collect_preset=args.collect_preset, train_preset=args.train_preset,
                algorithms=algorithms, seeds_main=args.seeds_main,
                seeds_ablation=args.seeds_ablation, tables=tables, episodes=args.episodes,
                online_episodes=args.online_episodes, online_every=args.online_every,
                pca_probes=args.pca_probes, mode="smoke" if args.smoke else "full",
                init=args.init)


def run_benchmark(args: argparse.Namespace, plan: Plan, state_dir: Path) -> dict[str, Any]:
    started = time.monotonic()
    cells = CellStore(state_dir / "cells.jsonl")
    log.info("plan %s; %d cells loaded", asdict(plan), cells.loaded)
    with server_at(args.server, args.data_dir or state_dir, state_dir / "server.log") as url, \
            PandrClient(url, timeout=300) as api:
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
            if algorithm in MAIN and seed == 0 and plan.pca_probes > 0:
                z_e[algorithm] = {"model": run.model["id"], "points": harness.z_e_points(run)}
    variants = harness.spec.test_variants
    most = max(plan.algorithms, key=lambda a: len(evaluated[a]))
    probes = {s: e[variants[0]].probe_policy for s, e in evaluated[most].items()}
    results: dict[str, Any] = {
        "domain": plan.domain, "mode": plan.mode, "dataset": plan.dataset,
        "test_variants": variants,
        "protocol": protocol(plan),
        "algorithms": {a: algorithm_results(plan, a, evaluated[a], runs[a], variants)
                       for a in plan.algorithms},
        "baselines": baseline_results(raw, probes, variants),
        "z_e": z_e,
    }
    add_scores(results)
    results["run"] = run_record(args, plan, cells, state_dir, time.monotonic() - started)
    return results


def protocol(plan: Plan) -> dict[str, Any]:
    return {"probe_steps": PROBE_STEPS, "ga_steps": GA_STEPS, "record_every": 1,
            "table_steps": list(TABLE_STEPS), "eval_every": list(EVAL_EVERY),
            "episodes": plan.episodes, "online_episodes": plan.online_episodes,
            "online_every": plan.online_every, "start_states": START_STATES,
            "init": plan.init,
            "collect_preset": plan.collect_preset, "train_preset": plan.train_preset,
            "seeds_main": plan.seeds_main, "seeds_ablation": plan.seeds_ablation,
            "tables": list(plan.tables),
            "zero_shot": "best-predicted candidate over GA steps <= N (what /adapt answers)",
            "online": "best measured over candidates at steps 0, K, 2K, ..., N on selection "
                      "seeds; reported on the evaluation seeds"}


def run_record(args, plan: Plan, cells: CellStore, state_dir: Path, wall: float) -> dict[str, Any]:
    command = "benchmarks/paper.py " + " ".join(sys.argv[1:])
    record = {"finished": datetime.now(UTC).isoformat(timespec="seconds"), "wall_s": wall,
              "cells_computed": cells.computed, "command": command}
    with open(state_dir / "runs.jsonl", "a") as handle:
        handle.write(json.dumps(record) + "\n")
    history = [json.loads(line) for line in (state_dir / "runs.jsonl").read_text().splitlines()
               if line.strip()]
    collect = cells.get(f"collect|{plan.dataset}")
    return {"command": command, "invocations": len(history),
            "wall_s_total": float(sum(r["wall_s"] for r in history)),
            "wall_s_last": wall, "cells_computed": cells.computed,
            "cells_reused": cells.loaded, "cells_total": len(cells.cells),
            "collect_wall_s": collect["wall_s"] if collect else None,
            "finished": record["finished"], "python": sys.version.split()[0],
            "cpu_count": os.cpu_count()}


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
    logging.basicConfig(level=logging.INFO, handlers=handlers, force=True,
                        format="%(asctime)s %(levelname)s %(message)s")
    for noisy in ("httpx", "httpcore", "matplotlib"):
        logging.getLogger(noisy).setLevel(logging.WARNING)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    if args.report_only:
        setup_logging(None)
        paper_report.write_doc(args.results_dir, args.doc)
        return 0
    state_dir = args.state_dir
    setup_logging(state_dir)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # run the finally blocks
    plan = make_plan(args)
    results = run_benchmark(args, plan, state_dir)
    out = args.results_dir / f"{plan.domain}.json"
    write_json(out, results)
    log.info("wrote %s (%d cells computed, %d reused)", out, results["run"]["cells_computed"],
             results["run"]["cells_reused"])
    paper_report.write_doc(args.results_dir, args.doc)
    log.info("wrote %s", args.doc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
