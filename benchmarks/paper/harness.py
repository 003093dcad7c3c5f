"""The harness of the paper benchmark: the plan, the cell store, and the Harness that
collects, trains, rolls out baselines and adapts each model on the test variants.

Every computed piece is a *cell* appended to <state-dir>/cells.jsonl (a complete JSON
line per cell, fsynced; a torn last line left by a kill is ignored), so a rerun computes
only what is missing. Evaluation seeds are the same for every method on a variant.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import subprocess
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.live_server import collect_command
from benchmarks.paper import scores
from benchmarks.paper.evaluation import DecodedSet, PolicyList, RandomPolicy, returns_by_row
from client import rollout
from client.adaptation import fetch_decoder, fetch_value, probe_collector, probe_of
from client.api import PandrClient
from client.mixture import mixture_policy
from client.switching import Member, SwitchingPolicy
from client.tuning import FOLDS, GRID, SMALL_GRID, AdaptSettings, choose, grid_for, tune
from server.learning import inference
from server.learning.algorithms import ALGORITHMS
from server.learning.checkpoint import model_from_safetensors
from server.learning.model import TrainedModel
from shared.choices import ACTS
from shared.domains import get_domain, make_env
from shared.policy import actor_from_safetensors
from shared.value import beats

REPO = Path(__file__).resolve().parents[2]

MAIN = ("pandr", "pdvf", "pandr-c")  # the default --main: these get --seeds-main seeds
# The rest of the paper's ablation table (ours, the conservative ones, are not in it).
ABLATIONS = tuple(
    name for name, spec in ALGORITHMS.items() if name not in MAIN and not spec.conservative
)
# Quadratic values (no GA, no tables); an algorithm not named here is told apart by its
# /adapt answer's method.
CLOSED_FORM = {"pdvf", "pdvf-cer", "pandr-qa"}
PROBE_STEPS = 50
GA_STEPS = 100
TABLE_STEPS = (10, 20, 50, 100, 200)
EVAL_EVERY: tuple[scores.Every, ...] = (1, 2, 5, 10, 20, "last")
START_STATES = 8
TUNING_PROBES = 3  # probes per held-out train variant (--smoke: 1, its structure only)
TUNING_EPISODES = 3  # evaluation episodes per setting and probe of a held-out train variant
FINAL = {"succeeded", "failed", "cancelled", "interrupted"}
SMOKE_ALGORITHMS = ("pandr", "pdvf", "pandr-no-mi", "pandr-c")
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
    main: tuple[str, ...] = MAIN

    def seeds(self, algorithm: str) -> list[int]:
        return list(range(self.seeds_main if algorithm in self.main else self.seeds_ablation))

    def runs(self) -> list[tuple[str, int]]:
        """(algorithm, seed) in training order: main algorithms first, seed by seed."""
        order = sorted(
            self.algorithms, key=lambda a: (a not in self.main, self.algorithms.index(a))
        )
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
    """One model on one test variant: evaluation-episode means of each selection.

    `baselines`: the per-model baselines (v_ranked: the train collector V ranks first, its
    own policy; decoded_0: the decoder at that collector's embedding, 0 GA steps;
    equal_budget: the best train collector by `budget` selection episodes). `predicted`:
    V's predicted value of a choice (zero_shot, v_ranked, ga:N), beside its return."""

    zero_shot: float
    online: float
    online_extra: int
    probe_policy: int
    method: str = "gradient_ascent"
    ga_zero_shot: dict[str, float] = field(default_factory=dict)
    ga_online: dict[str, float] = field(default_factory=dict)
    every: dict[str, float] = field(default_factory=dict)
    every_extra: dict[str, int] = field(default_factory=dict)
    baselines: dict[str, float] = field(default_factory=dict)
    picks: dict[str, int] = field(default_factory=dict)
    budget: int = 0
    spearman: float | None = None
    predicted: dict[str, float] = field(default_factory=dict)
    # zero-shot's acting rule: "decoded" (or the fallback collector), "mixture",
    # "nearest", "switching" or "probe" (validation's choice, or the incumbent rule kept it)
    acted: str = "decoded"
    switch_shares: dict[str, float] = field(default_factory=dict)


class Harness:
    def __init__(self, api: PandrClient, plan: Plan, cells: CellStore) -> None:
        self.api, self.plan, self.cells = api, plan, cells
        self.spec = get_domain(plan.domain)
        self._actors: dict[int, Any] = {}
        self._policies: dict[int, dict[str, Any]] | None = None
        self._trained: dict[int, TrainedModel] = {}
        self.raw: dict[str, Any] | None = None  # baselines(): returns by policy and variant

    # Dataset

    def collectors(self) -> dict[int, dict[str, Any]]:
        """The dataset's collectors by variant (names `<dataset>/collector-v<variant>`)."""
        if self._policies is None:
            prefix = f"{self.plan.dataset}/collector-v"
            found = {}
            for policy in sorted(self.api.list_policies(self.plan.domain), key=lambda p: p["id"]):
                name = policy.get("name") or ""
                if name.startswith(prefix) and name[len(prefix) :].isdigit():
                    found[int(name[len(prefix) :])] = policy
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
        command = collect_command(
            self.api.base_url,
            self.plan.dataset,
            self.plan.domain,
            self.plan.collect_preset,
            "--workers",
            str(workers),
        )
        done = subprocess.run(command, cwd=REPO, capture_output=True, text=True)
        log.info("collect exited %d:\n%s%s", done.returncode, done.stdout, done.stderr)
        if done.returncode != 0:
            raise RuntimeError(f"collect failed with status {done.returncode}")
        self._policies = None
        previous = self.cells.get(f"collect|{self.plan.dataset}") or {"wall_s": 0.0}
        self.cells.put(
            f"collect|{self.plan.dataset}",
            {
                "wall_s": previous["wall_s"] + time.monotonic() - start,
                "preset": self.plan.collect_preset,
            },
        )

    # Training

    def _ours(self, job: Mapping[str, Any]) -> bool:
        return (
            job["dataset"] == self.plan.dataset
            and job["preset"] == self.plan.train_preset
            and job["algorithm"] in self.plan.algorithms
            and job["config"] == self.job_config(job["algorithm"])
        )

    def job_config(self, algorithm: str) -> dict[str, Any]:
        """The training-config overrides of the benchmark's jobs: none, or for a
        conservative algorithm the adaptation settings its tuning chose."""
        if not _conservative(algorithm):
            return {}
        tuned = self.tuning(algorithm)
        return {**tuned["overrides"], "tuned_on": tuned["validation_variants"]}

    def tuning_grid(self, algorithm: str) -> Sequence[AdaptSettings]:
        return grid_for(SMALL_GRID if self.plan.mode == "smoke" else GRID, algorithm)

    def tuning_key(self, algorithm: str) -> str:
        grid = self.tuning_grid(algorithm)
        digest = z_hash([float(x) for st in grid for x in _setting_numbers(st)])
        # "incumbent": scored under client run's incumbent rule (choices made before it
        # are not reused)
        return (
            f"tune|{self.plan.dataset}|{algorithm}|{self.plan.train_preset}|folds|grid{digest}"
            "|incumbent"
        )

    def tuning(self, algorithm: str) -> dict[str, Any]:
        """`client tune`'s leave-variants-out choice, once per (dataset, algorithm, preset):
        seed-0 models each trained without one block of train variants and their
        collectors, every setting of tuning.GRID (--smoke: SMALL_GRID, one per acting rule)
        scored by rollouts there. No test variant is used."""
        smoke = self.plan.mode == "smoke"
        grid = self.tuning_grid(algorithm)
        key = self.tuning_key(algorithm)
        if key in self.cells:
            return _rechosen(self.cells.get(key), grid)

        def train(config: dict[str, Any]) -> dict[str, Any]:
            job = self._finished_job(algorithm, 0, config) or self.api.submit_job(
                self.plan.dataset, algorithm, seed=0, preset=self.plan.train_preset, config=config
            )
            log.info(
                "tuning %s on held-out train variants %s: job %d",
                algorithm,
                config["exclude_variants"],
                job["id"],
            )
            return self.wait_model(job).model

        result = tune(
            self.api,
            self.plan.domain,
            self.plan.dataset,
            train,
            folds=1 if smoke else FOLDS,
            episodes=TUNING_EPISODES,
            probes=1 if smoke else TUNING_PROBES,
            grid=grid,
        )
        value = {**result.to_json(), "overrides": result.chosen.overrides()}
        log.info("tuning %s chose %s (%d episodes)", algorithm, result.chosen, result.episodes)
        self.cells.put(key, value)
        return value

    def _finished_job(
        self, algorithm: str, seed: int, config: Mapping[str, Any]
    ) -> dict[str, Any] | None:
        """A succeeded job of this plan's dataset and preset with exactly this config (a
        rerun reuses its model: training is deterministic given seed and config)."""
        for job in sorted(self.api.list_jobs(), key=lambda j: -j["id"]):
            if (
                job["state"] == "succeeded"
                and job["dataset"] == self.plan.dataset
                and job["preset"] == self.plan.train_preset
                and job["algorithm"] == algorithm
                and job["seed"] == seed
                and job["config"] == dict(config)
            ):
                return job
        return None

    def submit_missing(self) -> dict[tuple[str, int], dict[str, Any]]:
        """Job (or finished model's job) per planned (algorithm, seed); submits what lacks,
        all before any wait (with PANDR_MAX_JOBS > 1, or on Ray, the seeds then train side
        by side), except that those of a conservative algorithm come last: their config
        waits for its tuning, whose fold jobs queue behind the others."""
        jobs: dict[tuple[str, int], dict[str, Any]] = {}
        for job in sorted(self.api.list_jobs(), key=lambda j: j["id"]):
            if self._ours(job) and not (job["state"] in FINAL and job["state"] != "succeeded"):
                jobs[(job["algorithm"], job["seed"])] = job  # the newest live or good one
        for algorithm, seed in sorted(self.plan.runs(), key=lambda run: _conservative(run[0])):
            if (algorithm, seed) not in jobs:
                jobs[(algorithm, seed)] = self.api.submit_job(
                    self.plan.dataset,
                    algorithm,
                    seed=seed,
                    preset=self.plan.train_preset,
                    config=self.job_config(algorithm),
                )
                log.info(
                    "submitted %s seed %d: job %d", algorithm, seed, jobs[(algorithm, seed)]["id"]
                )
        return jobs

    def wait_model(self, job: dict[str, Any], retries: int = 1) -> ModelRun:
        last_log = time.monotonic()
        while job["state"] not in FINAL:
            time.sleep(2.0)
            job = self.api.get_job(job["id"])
            if time.monotonic() - last_log > 60:
                log.info(
                    "waiting for job %d (%s seed %d): %s %s",
                    job["id"],
                    job["algorithm"],
                    job["seed"],
                    job["state"],
                    job["progress"].get("fraction"),
                )
                last_log = time.monotonic()
        if job["state"] == "interrupted" and retries > 0:
            log.info("job %d was interrupted: submitting again", job["id"])
            again = self.api.submit_job(
                job["dataset"],
                job["algorithm"],
                seed=job["seed"],
                preset=job["preset"],
                config=job["config"],
            )
            return self.wait_model(again, retries - 1)
        if job["state"] != "succeeded":
            raise RuntimeError(
                f"job {job['id']} ({job['algorithm']} seed {job['seed']}) "
                f"ended {job['state']}: {job['error']}"
            )
        return ModelRun(job["algorithm"], job["seed"], self.api.get_model(job["model"]), job)

    # Rollouts

    def make(self, variant: int):
        return lambda: make_env(self.plan.domain, variant)

    def actor(self, policy: Mapping[str, Any]):
        if policy["id"] not in self._actors:
            weights = self.api.get_policy_weights(policy["id"])
            self._actors[policy["id"]] = actor_from_safetensors(weights, policy["architecture"])
        return self._actors[policy["id"]]

    def returns(
        self, variant: int, keys: Sequence[str], build, seeds: Sequence[int], envs: int = 64
    ) -> dict[str, list[float]]:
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
            # An oracle kept at its start is that train collector's weights: one key for
            # both, rolled out once.
            entries = [
                (f"ret|policy:{p['weights_sha256'][:16]}|v{v}|eval{len(seeds)}", p)
                for p in [collectors[v], *train.values()]
            ]
            policies = dict(entries)
            random_key = f"ret|random|v{v}|eval{len(seeds)}"

            def build(missing, policies=policies, v=v, random_key=random_key):
                return PolicyList(
                    [
                        RandomPolicy(low, high, seed=v)
                        if k == random_key
                        else self.actor(policies[k])
                        for k in missing
                    ]
                )

            got = self.returns(v, [*policies, random_key], build, seeds)
            oracle[v], oracle_ids[str(v)] = got[entries[0][0]], collectors[v]["id"]
            for key, policy in entries[1:]:
                train_returns[policy["id"]][v] = got[key]
            random_returns[v] = got[random_key]
            log.info(
                "baselines v%d: oracle %.4g, train mean %.4g, random %.4g",
                v,
                np.mean(oracle[v]),
                np.mean([np.mean(r[v]) for r in train_returns.values()]),
                np.mean(random_returns[v]),
            )
        self.raw = {
            "oracle": oracle,
            "train": train_returns,
            "random": random_returns,
            "oracle_policies": oracle_ids,
        }
        return self.raw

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
        context = rollout.probe(
            make, self.actor(policy), PROBE_STEPS, seed=Seeds.probe(variant, run.seed)
        )
        inferred = self.api.infer_context(run.model["id"], context, domain=self.plan.domain)
        starts = rollout.initial_states(make, Seeds.starts(variant))
        act = _train_config(run).get("adapt_act", "decoded")
        answer = self.api.adapt(
            run.model["id"],
            starts,
            **probe_of(act, inferred, context),
            domain=self.plan.domain,
            steps=steps,
            record_every=1,
            init=self.plan.init,
            seed=run.seed,
        )
        value = {
            "probe_policy": policy["id"],
            "z_e": inferred["z_e"],
            "nearest": inferred["nearest"][:3],
            "method": answer["method"],
            "candidates": [
                {
                    "step": c["step"],
                    "z_pi": c["z_pi"],
                    "predicted_value": c["predicted_value"],
                    "predicted_std": c.get("predicted_std", 0.0),
                    **({"mixture": c["mixture"]} if c.get("mixture") else {}),
                }
                for c in answer["candidates"]
            ],
        }
        if answer["method"] == "rollout":
            value["rollout_returns"] = answer["rollout_returns"]
        self.cells.put(key, value)
        return value

    def decoded_returns(
        self,
        run: ModelRun,
        variant: int,
        decoder,
        z_pis: Mapping[Any, Sequence[float]],
        seeds: Sequence[int],
        tag: str,
    ) -> dict[Any, float]:
        """Mean return of the decoder at each z_pi on `seeds` (cells keyed by z_pi's hash)."""
        return self._mean_returns(
            run,
            variant,
            {name: f"z{z_hash(z)}" for name, z in z_pis.items()},
            lambda names: DecodedSet(decoder, np.array([z_pis[n] for n in names])),
            seeds,
            tag,
        )

    def mixture_returns(
        self,
        run: ModelRun,
        variant: int,
        mixtures: Mapping[Any, Mapping[str, Any]],
        seeds: Sequence[int],
        tag: str,
    ) -> dict[Any, float]:
        """Mean return of each mixture of train collectors (a model acting "mixture")."""
        by_id = {p["id"]: p for p in self.api.list_policies(self.plan.domain)}
        space = self.make(variant)().action_space

        def policy(name: Any):
            return mixture_policy(
                mixtures[name], lambda p: self.actor(by_id[p]), space.low, space.high
            )

        return self._mean_returns(
            run,
            variant,
            {name: f"mix{z_hash(_flat(m))}" for name, m in mixtures.items()},
            lambda names: PolicyList([policy(n) for n in names]),
            seeds,
            tag,
        )

    def _mean_returns(self, run, variant, ids, build_set, seeds, tag) -> dict[Any, float]:
        """Mean return on `seeds` of each named policy (cells keyed by its id): the
        policy set of the names whose cells are missing comes from build_set(names)."""
        keys = {name: f"ret|{run.key}|v{variant}|{i}|{tag}{len(seeds)}" for name, i in ids.items()}
        by_key = {k: name for name, k in keys.items()}
        got = self.returns(
            variant,
            list(keys.values()),
            lambda missing: build_set([by_key[k] for k in missing]),
            seeds,
        )
        return {name: float(np.mean(got[key])) for name, key in keys.items()}

    def evaluate(self, run: ModelRun, variant: int, decoder) -> Evaluated:
        cell = self.adapt_cell(run, variant)
        candidates = cell["candidates"]
        if cell["method"] in ("nearest", "rollout"):  # no ascent: one collector at every step
            steps = range(self.plan.ga_steps_for(run.algorithm) + 1)
            candidates = [dict(candidates[0], step=s) for s in steps]
        closed = cell["method"] == "closed_form"
        plan = self.plan

        def scored(indices: Sequence[int], seeds: Sequence[int], tag: str) -> dict[int, float]:
            if candidates and candidates[0].get("mixture"):
                mixtures = {i: candidates[i]["mixture"] for i in indices}
                return self.mixture_returns(run, variant, mixtures, seeds, tag)
            return self.decoded_returns(
                run, variant, decoder, {i: candidates[i]["z_pi"] for i in indices}, seeds, tag
            )

        selection_seeds = Seeds.selection(variant, plan.online_episodes)
        if closed:
            measured = scored(range(len(candidates)), selection_seeds, "sel")
            chosen = {
                "zero_shot": 0,
                "online": scores.best_measured(measured, list(range(len(candidates)))),
            }
            extra = {"online": len(candidates) * plan.online_episodes}
        else:
            chosen, extra = self._ga_choices(run, candidates, scored, selection_seeds)
        evaluation = scored(
            sorted(set(chosen.values())), Seeds.evaluation(variant, plan.episodes), "eval"
        )
        result = Evaluated(
            zero_shot=evaluation[chosen["zero_shot"]],
            online=evaluation[chosen["online"]],
            online_extra=extra["online"],
            probe_policy=cell["probe_policy"],
            method=cell["method"],
        )
        result.predicted["zero_shot"] = candidates[chosen["zero_shot"]]["predicted_value"]
        for name, index in chosen.items():
            kind, _, what = name.partition(":")
            if kind == "ga_zero_shot":
                result.ga_zero_shot[what] = evaluation[index]
                result.predicted[f"ga:{what}"] = candidates[index]["predicted_value"]
            elif kind == "ga_online":
                result.ga_online[what] = evaluation[index]
            elif kind == "every":
                result.every[what] = evaluation[index]
                result.every_extra[what] = extra[name]
        self.add_ranking(run, variant, cell, decoder, result)
        if _conservative(run.algorithm):
            act = _train_config(run).get("adapt_act")
            if act in ("nearest", "rollout"):  # a collector V did not pick: no fallback to V's
                result.acted = act
            else:
                self.apply_fallback(result, candidates, chosen, _kappa(run))
            if act == "switching":
                self.apply_switching(run, variant, cell, result)
            elif act == "mixture":  # the candidates are mixtures of collectors' own policies
                result.acted = "mixture"
            elif act == "probe":  # validation chose not to adapt: the probe collector acts
                probe = cell["probe_policy"]
                result.zero_shot = float(np.mean(self.raw["train"][probe][variant]))
                result.acted = "probe"
            if result.acted != "probe":
                self.apply_incumbent(run, variant, cell, result, candidates, chosen)
        return result

    def apply_incumbent(
        self,
        run: ModelRun,
        variant: int,
        cell: Mapping[str, Any],
        result: Evaluated,
        candidates: Sequence[Mapping[str, Any]],
        chosen: Mapping[str, int],
    ) -> None:
        """`client run`'s incumbent rule for a conservative model's zero-shot choices: what
        it would switch to (the candidate, or the V-ranked collector where the fallback
        acts) against the probe collector, paired per value head; where the lower bound
        of the gain is not above 0 the probe collector acts on (its return replaces)."""
        assert self.raw is not None, "baselines() first"
        probe, model = cell["probe_policy"], self.trained(run)
        if probe not in model.policy_ids:
            return
        if result.acted == "rollout":
            if _rollout_keeps_probe(cell, candidates[0], probe):
                probe_return = float(np.mean(self.raw["train"][probe][variant]))
                result.zero_shot, result.acted = probe_return, "probe"
                result.ga_zero_shot = dict.fromkeys(result.ga_zero_shot, probe_return)
            return
        rank = self.ranking_cell(run, variant, cell)
        ranked_z = rank["z_pi"][rank["policies"].index(result.picks["v_ranked"])]
        states = rollout.initial_states(self.make(variant), Seeds.starts(variant))
        kappa = float(_train_config(run).get("adapt_incumbent_kappa", 1.0))
        probe_return = float(np.mean(self.raw["train"][probe][variant]))
        probe_value = rank["predicted"][rank["policies"].index(probe)]

        def keeps(index: int) -> bool:
            candidate = candidates[index]
            fell_back = result.acted not in ("nearest", "rollout") and not beats(
                scores.bound(candidate, _kappa(run)), result.predicted["v_ranked"]
            )
            z = ranked_z if fell_back else candidate["z_pi"]
            gain, spread = inference.switch_gain(model, cell["z_e"], states, z, probe)
            return not beats(probe_value + gain - kappa * spread, probe_value)

        if keeps(chosen["zero_shot"]):
            result.zero_shot, result.acted = probe_return, "probe"
        for name, index in chosen.items():
            kind, _, what = name.partition(":")
            if kind == "ga_zero_shot" and keeps(index):
                result.ga_zero_shot[what] = probe_return

    def apply_switching(
        self, run: ModelRun, variant: int, cell: Mapping[str, Any], result: Evaluated
    ) -> None:
        """`client run`'s switching rule for a model tuned to switch: zero-shot acts at every
        state with the best by V of the adapt_pool train collectors V ranks first."""
        rank = self.ranking_cell(run, variant, cell)
        train = self.raw["train"]
        predicted = {
            p: v for p, v in zip(rank["policies"], rank["predicted"], strict=True) if p in train
        }
        config = _train_config(run)
        members = scores.ranked(predicted)[: int(config.get("adapt_pool", 3))]
        kappa = float(config.get("adapt_kappa", 0.0))
        seeds = Seeds.evaluation(variant, self.plan.episodes)
        ids = "-".join(str(p) for p in members)
        key = f"ret|{run.key}|v{variant}|switch{ids}|k{kappa:g}|eval{len(seeds)}"
        by_id = {p["id"]: p for p in self.collectors().values()}
        switching: list[SwitchingPolicy] = []

        def build(missing):
            z_of = dict(zip(rank["policies"], rank["z_pi"], strict=True))
            switching.append(
                SwitchingPolicy(
                    fetch_value(self.api, run.model),
                    np.asarray(cell["z_e"]),
                    [Member(p, np.asarray(z_of[p]), self.actor(by_id[p])) for p in members],
                    kappa,
                )
            )
            return PolicyList(switching)

        got = self.returns(variant, [key], build, seeds)[key]
        result.zero_shot, result.acted = float(np.mean(got)), "switching"
        result.predicted["zero_shot"] = predicted[members[0]]
        if switching:
            result.switch_shares = switching[0].shares()

    @staticmethod
    def apply_fallback(
        result: Evaluated, candidates, chosen: Mapping[str, int], kappa: float
    ) -> None:
        """`client run`'s rule for the zero-shot choices of a conservative model: where a
        candidate's lower bound does not beat the V-ranked collector's predicted value,
        the collector's own policy acts (its return replaces the decoded one)."""
        ranked = result.predicted["v_ranked"]

        def fall_back(index: int) -> bool:
            return not beats(scores.bound(candidates[index], kappa), ranked)

        if fall_back(chosen["zero_shot"]):
            result.zero_shot = result.baselines["v_ranked"]
            result.picks["zero_shot_fallback"] = result.picks["v_ranked"]
        for name, index in chosen.items():
            kind, _, what = name.partition(":")
            if kind == "ga_zero_shot" and fall_back(index):
                result.ga_zero_shot[what] = result.baselines["v_ranked"]

    # V's ranking of the train collectors

    def trained(self, run: ModelRun) -> TrainedModel:
        """The model in process, from the checkpoint the server serves (GET /models/{id}/
        weights): V's value of every train collector's embedding at once."""
        model_id = run.model["id"]
        if model_id not in self._trained:
            self._trained[model_id] = model_from_safetensors(
                self.api.get_model_weights(model_id), run.model["config"]
            )
        return self._trained[model_id]

    def ranking_cell(self, run: ModelRun, variant: int, cell: Mapping[str, Any]) -> dict[str, Any]:
        """V's predicted value of each train collector's embedding (the model's policy
        centroids) for the probe's z_e, from the /adapt initial states. The server's own
        pick (/adapt, steps=0, init=policies, one start per collector) is kept beside it:
        the API answers only the best start, not every start's value."""
        key = f"rank|{run.key}|v{variant}"
        if key in self.cells:
            return self.cells.get(key)
        model = self.trained(run)
        states = rollout.initial_states(self.make(variant), Seeds.starts(variant))
        centroids = model.policy_centroids.numpy()
        values = inference.predict_value(model, cell["z_e"], centroids, states)
        value: dict[str, Any] = {
            "policies": [int(p) for p in model.policy_ids],
            "predicted": [float(x) for x in values],
            "z_pi": centroids.tolist(),
        }
        if cell["method"] == "gradient_ascent":
            answer = self.api.adapt(
                run.model["id"],
                states,
                z_e=cell["z_e"],
                domain=self.plan.domain,
                steps=0,
                init="policies",
                starts=len(centroids),
                seed=run.seed,
            )
            distance = np.linalg.norm(centroids - np.asarray(answer["z_pi"]), axis=1)
            value["server_pick"] = value["policies"][int(np.argmin(distance))]
            value["server_predicted"] = float(answer["predicted_value"])
        self.cells.put(key, value)
        return value

    def add_ranking(
        self, run: ModelRun, variant: int, cell: Mapping[str, Any], decoder, result: Evaluated
    ) -> None:
        """The V-ranked collector, the decoder at its embedding (0 GA steps), the
        equal-budget online pick and Spearman's rho of V's ranking, into `result`."""
        assert self.raw is not None, "baselines() first"
        rank = self.ranking_cell(run, variant, cell)
        train = self.raw["train"]
        predicted = {
            p: v for p, v in zip(rank["policies"], rank["predicted"], strict=True) if p in train
        }
        if not predicted:
            raise RuntimeError(
                f"model {run.model['id']}: none of its policies "
                f"{rank['policies']} is a train collector of {self.plan.dataset}"
            )
        realised = {p: float(np.mean(train[p][variant])) for p in predicted}
        order = scores.ranked(predicted)
        top = order[0]
        if "server_pick" in rank and rank["server_pick"] != top:
            log.warning(
                "%s v%d: the server's pick %d is not V's top %d here (a near tie?)",
                run.key,
                variant,
                rank["server_pick"],
                top,
            )
        result.spearman = scores.spearman(
            [predicted[p] for p in order], [realised[p] for p in order]
        )
        result.picks["v_ranked"] = result.picks["decoded_0"] = top
        result.baselines["v_ranked"] = realised[top]
        result.predicted["v_ranked"] = predicted[top]
        z_top = rank["z_pi"][rank["policies"].index(top)]
        result.baselines["decoded_0"] = self.decoded_returns(
            run,
            variant,
            decoder,
            {"top": z_top},
            Seeds.evaluation(variant, self.plan.episodes),
            "eval",
        )["top"]
        result.budget = result.online_extra
        counts = scores.budget_counts(order, result.budget)
        pick = scores.best_by_rollouts(self.selection_returns(variant, counts), counts, order)
        result.picks["equal_budget"] = pick
        result.baselines["equal_budget"] = realised[pick]

    def selection_returns(self, variant: int, counts: Mapping[int, int]) -> dict[int, list[float]]:
        """Train collectors' returns on the variant's selection seeds, as many as the most
        any of them needs (the caller uses each one's first counts[c]): the same cells serve
        every model with that budget, whichever collectors V ranks first."""
        by_id = {p["id"]: p for p in self.collectors().values()}
        count = max(counts.values())
        policies = {
            f"ret|policy:{by_id[c]['weights_sha256'][:16]}|v{variant}|sel{count}": by_id[c]
            for c in counts
        }
        got = self.returns(
            variant,
            list(policies),
            lambda missing: PolicyList([self.actor(policies[k]) for k in missing]),
            Seeds.selection(variant, count),
        )
        return {policies[k]["id"]: got[k] for k in policies}

    def _ga_choices(self, run: ModelRun, candidates, scored, seeds):
        plan = self.plan
        last = candidates[-1]["step"]
        step_index = {c["step"]: i for i, c in enumerate(candidates)}
        main_steps = scores.steps_for_every(plan.online_every, GA_STEPS)
        needed = {step_index[s] for s in main_steps}
        tables = run.algorithm in plan.tables
        if tables:
            needed |= {step_index[s] for s in scores.steps_for_every(1, last)}
        measured = scored(sorted(needed), seeds, "sel")
        kappa, own_steps = _kappa(run), _own_steps(run)
        chosen = {
            "zero_shot": scores.best_predicted(candidates, own_steps, kappa),
            "online": scores.best_measured(measured, [step_index[s] for s in main_steps]),
        }
        extra = {"online": len(main_steps) * plan.online_episodes}
        if not tables:
            return chosen, extra
        for n in TABLE_STEPS:
            chosen[f"ga_zero_shot:{n}"] = scores.best_predicted(candidates, n, kappa)
            upto = [step_index[s] for s in scores.steps_for_every(1, n)]
            chosen[f"ga_online:{n}"] = scores.best_measured(measured, upto)
        for every in EVAL_EVERY:
            steps = scores.steps_for_every(every, last)
            name = f"every:{every}"
            chosen[name] = scores.best_measured(measured, [step_index[s] for s in steps])
            extra[name] = 0 if every == "last" else len(steps) * plan.online_episodes
        return chosen, extra

    def evaluate_model(self, run: ModelRun) -> dict[int, Evaluated]:
        decoder = fetch_decoder(self.api, run.model)
        out = {}
        for v in self.spec.test_variants:
            out[v] = self.evaluate(run, v, decoder)
            log.info(
                "%s seed %d v%d: zero-shot %.4g, online %.4g (+%d episodes); V-ranked "
                "collector %.4g, decoded at 0 steps %.4g, equal-budget pick %.4g, rho %s",
                run.algorithm,
                run.seed,
                v,
                out[v].zero_shot,
                out[v].online,
                out[v].online_extra,
                out[v].baselines["v_ranked"],
                out[v].baselines["decoded_0"],
                out[v].baselines["equal_budget"],
                "undefined" if out[v].spearman is None else f"{out[v].spearman:.3f}",
            )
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
                    context = rollout.probe(
                        self.make(variant.id),
                        self.actor(policy),
                        PROBE_STEPS,
                        seed=Seeds.pca(variant.id, j),
                    )
                    inferred = self.api.infer_context(
                        run.model["id"], context, domain=self.plan.domain
                    )
                    self.cells.put(key, {"z_e": inferred["z_e"], "probe_policy": policy["id"]})
                points.append(
                    {
                        "variant": variant.id,
                        "split": variant.split,
                        "z_e": self.cells.get(key)["z_e"],
                    }
                )
        return points


def _rechosen(cell: dict[str, Any], grid: Sequence[AdaptSettings]) -> dict[str, Any]:
    """A cached tuning with its choice re-derived from its validation scores by today's
    `choose` (the scores are rollouts and stay valid; a rule changed since they were
    recorded would otherwise keep its old choice)."""
    chosen = choose(cell["scores"], grid)
    return {**cell, "chosen": asdict(chosen), "overrides": chosen.overrides()}


def _rollout_keeps_probe(cell: Mapping[str, Any], candidate: Mapping[str, Any], probe: int) -> bool:
    """The incumbent rule of act "rollout", as the server applies it
    (inference.rollout_gain): the world model, not V, judges whether its pick is
    predicted to beat the probe collector."""
    (chosen,) = candidate["mixture"]["policies"]
    gain = inference.rollout_gain(cell["rollout_returns"], chosen, probe)
    return gain is not None and not beats(gain, 0.0)


def _setting_numbers(setting: AdaptSettings) -> list[float]:
    """A tuning setting as numbers (its act by its index in ACTS), for the grid's hash."""
    act = float(ACTS.index(setting.act))
    return [setting.kappa, setting.radius, setting.steps, setting.lr, act, setting.pool]


def _flat(mixture: Mapping[str, Any]) -> list[float]:
    """A mixture as one list of numbers (for its cell key)."""
    return [float(p) for p in mixture["policies"]] + [float(w) for w in mixture["weights"]]


def _conservative(algorithm: str) -> bool:
    spec = ALGORITHMS.get(algorithm)
    return spec is not None and spec.conservative


def _train_config(run: ModelRun) -> Mapping[str, Any]:
    return run.model["config"].get("train_config", {})


def _kappa(run: ModelRun) -> float:
    """The lower bound's kappa the model adapts with (0 for a single value head)."""
    return (
        float(_train_config(run).get("adapt_kappa", 0.0)) if _conservative(run.algorithm) else 0.0
    )


def _own_steps(run: ModelRun) -> int:
    """Zero-shot's GA steps: the paper's 100, or a conservative model's own (tuned) steps."""
    if _conservative(run.algorithm):
        return int(_train_config(run).get("adapt_steps", GA_STEPS))
    return GA_STEPS
