"""Collection, end to end: train every collector, then roll out every (train variant,
train collector) pair, posting each pair's episodes in one request as it finishes.

Stage 1 trains one PPO collector per variant of the domain, train and test, applies the
quality gate (client/collect/gate.py: a collector far below the others is retrained once
with the next derived seed, the better kept), and uploads each as
`<dataset>/collector-v<variant>`; the test-variant collectors are the "PPO trained on the
test environment" oracle and never feed the offline data (with the preset's
`oracle_start="best-train"` they train after the train collectors, fine-tuned from the best
of them on their variant: client/collect/oracle.py). With a preset's `snapshots`,
each train collector's PPO snapshots go up beside it as `<dataset>/collector-v<variant>-s<k>`
(stats role "snapshot"); with its `mixtures`, mixtures of two train collectors go up as
`<dataset>/mixture-<k>` (client/collect/mixtures.py). Stage 2 rolls out every train
collector, every snapshot and every mixture in every train variant.

A rerun skips what the server already holds: collectors by name (their stats must carry
the same preset and seed), pairs whose episode count is the preset's. Units run on an
executor (process pool or Ray); only this process talks to the server, and a pair goes
in one request, so an interrupted or failed unit leaves nothing partial behind.
"""

from __future__ import annotations

import signal
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from client.api import PandrClient
from client.collect.executors import Executor, UnitOutcome
from client.collect.gate import failing_collectors, gate_threshold
from client.collect.mixtures import MixtureSpec, mixture_specs
from client.collect.oracle import StartCandidate, describe_start
from client.collect.presets import Preset, ppo_settings
from client.collect.resume import TrainedCollectors
from client.collect.rollout import PairJob, PairResult, collect_pair
from client.collect.units import CollectorJob, CollectorResult, Snapshot, train_collector
from shared.domains import DomainSpec, get_domain
from shared.policy import actor_from_safetensors, mixture_to_safetensors


class CollectError(Exception):
    """The collection cannot go on as asked (e.g. the dataset holds another preset's data)."""


@dataclass(frozen=True)
class CollectionPlan:
    domain: str
    preset: Preset
    dataset: str
    seed: int = 0

    @property
    def spec(self) -> DomainSpec:
        return get_domain(self.domain)

    @property
    def collector_variants(self) -> list[int]:
        return self.spec.train_variants + self.spec.test_variants

    def collector_name(self, variant: int) -> str:
        return f"{self.dataset}/collector-v{variant}"

    def snapshot_name(self, variant: int, index: int) -> str:
        return f"{self.dataset}/collector-v{variant}-s{index}"

    def mixture_name(self, index: int) -> str:
        return f"{self.dataset}/mixture-{index}"

    @property
    def mixtures(self) -> list[MixtureSpec]:
        return mixture_specs(self.spec.train_variants, self.preset.mixtures, self.seed)

    def snapshots_of(self, variant: int) -> int:
        """Snapshots kept of this variant's collector: train collectors only."""
        return self.preset.snapshots if variant in self.spec.train_variants else 0

    @property
    def later_oracles(self) -> set[int]:
        """Test variants whose oracles start from the train collectors: they train after
        those are stored and gated, and are no yardstick of the gate."""
        if self.preset.oracle_start == "best-train":
            return set(self.spec.test_variants)
        return set()

    def collector_job(
        self, variant: int, attempt: int = 0, starts: tuple[StartCandidate, ...] = ()
    ) -> CollectorJob:
        return CollectorJob(
            self.domain,
            variant,
            self.seed,
            self.preset.steps_for(self.domain),
            self.preset.eval_episodes,
            self.preset.name,
            snapshots=self.snapshots_of(variant),
            attempt=attempt,
            starts=starts,
        )


@dataclass
class Collector:
    """A collector on the server: its id and what rollouts need to rebuild it."""

    variant: int
    policy_id: int
    architecture: dict[str, Any]
    stats: dict[str, Any]
    weights: bytes | None = None
    snapshot: int = 0  # 0: the collector itself; k: its k-th PPO snapshot


@dataclass(frozen=True)
class GateDecision:
    """A collector that failed the quality gate, and what its retraining gave."""

    variant: int
    threshold: float  # the improvement over random it had to reach
    first_return: float
    retrain_return: float | None  # None: the retraining failed
    random_return: float
    kept_attempt: int  # 0: the first training, 1: the retraining

    def to_json(self) -> dict[str, Any]:
        return {
            "failed": True,
            "threshold": self.threshold,
            "first_return": self.first_return,
            "retrain_return": self.retrain_return,
            "kept_attempt": self.kept_attempt,
        }


@dataclass
class CollectReport:
    dataset: str
    collectors: dict[int, Collector] = field(default_factory=dict)
    # (collector variant, snapshot index) -> the snapshot policy.
    snapshots: dict[tuple[int, int], Collector] = field(default_factory=dict)
    # mixture index -> the mixture policy (its `variant` is the spec's policy_index)
    mixtures: dict[int, Collector] = field(default_factory=dict)
    collectors_trained: list[int] = field(default_factory=list)
    gate: list[GateDecision] = field(default_factory=list)
    collectors_skipped: list[int] = field(default_factory=list)
    # trained by a run that stopped before uploading them, loaded from the client's disk
    collectors_resumed: list[int] = field(default_factory=list)
    pairs_collected: list[tuple[int, int]] = field(default_factory=list)
    pairs_skipped: list[tuple[int, int]] = field(default_factory=list)
    # (variant, collector variant, episodes on the server) for pairs holding a wrong count.
    pairs_partial: list[tuple[int, int, int]] = field(default_factory=list)
    failures: list[str] = field(default_factory=list)
    retried: list[str] = field(default_factory=list)
    interrupted: bool = False
    collector_steps: int = 0
    rollout_steps: int = 0
    wall_s: float = 0.0

    @property
    def ok(self) -> bool:
        return not (self.failures or self.pairs_partial or self.interrupted)

    def collector_rows(self, spec: DomainSpec) -> list[dict[str, Any]]:
        """Per collector: its return on its own variant against random, and whether the
        quality gate retrained it (this run, or the run that stored it)."""
        rows = []
        for variant, collector in sorted(self.collectors.items()):
            stats = collector.stats
            gate = stats.get("gate") or {}
            rows.append(
                {
                    "variant": variant,
                    "split": spec.variant(variant).split,
                    "return_mean": stats.get("return_mean"),
                    "random_return_mean": stats.get("random_return_mean"),
                    "retrained": bool(gate.get("failed")),
                    "kept_attempt": gate.get("kept_attempt", 0),
                    "snapshots": sum(1 for v, _ in self.snapshots if v == variant),
                    "start": stats.get("start"),
                }
            )
        return rows


class CollectProgress:
    """Rich progress bars: collectors trained, pairs collected, env steps and their rate."""

    def __init__(self, console: Console | None = None, enabled: bool = True) -> None:
        self._progress = Progress(
            TextColumn("{task.description:<20}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            TextColumn("{task.fields[note]}"),
            console=console or Console(stderr=True),
            disable=not enabled,
        )
        self._start = time.perf_counter()
        self._steps = 0
        self._collectors = self._progress.add_task("collectors trained", total=None, note="")
        self._pairs = self._progress.add_task("pairs collected", total=None, note="")
        self._env = self._progress.add_task("env steps", total=None, note="")

    def __enter__(self) -> CollectProgress:
        self._progress.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._progress.stop()

    def collectors(self, total: int, done: int) -> None:
        self._progress.update(self._collectors, total=total, completed=done)

    def pairs(self, total: int, done: int) -> None:
        self._progress.update(self._pairs, total=total, completed=done)

    def unit_done(self, task: str, steps: int, note: str = "") -> None:
        self._progress.advance(self._collectors if task == "collector" else self._pairs)
        if note:
            self._progress.update(
                self._collectors if task == "collector" else self._pairs, note=note
            )
        self._steps += steps
        rate = self._steps / max(time.perf_counter() - self._start, 1e-9)
        self._progress.update(self._env, completed=self._steps, note=f"{rate:,.0f} steps/s")


def collector_table(plan: CollectionPlan, report: CollectReport) -> Table:
    """What `client collect` prints after its stage table: every collector's return on its
    own variant against a random policy's, and which ones the quality gate retrained."""
    table = Table(
        title=f"collectors on their own variant (quality gate: under "
        f"{plan.preset.gate_fraction:g} x the others' median improvement over "
        "random is retrained once)"
    )
    columns = ("variant", "split", "return", "random", "gate", "snapshots", "start")
    for column in columns:
        table.add_column(column, justify="right" if column in columns[2:4] else "left")
    decisions = {d.variant: d for d in report.gate}
    for row in report.collector_rows(plan.spec):
        decision = decisions.get(row["variant"])
        gate = "passed" if plan.preset.gate_fraction > 0 else "off"
        if row["start"]:
            gate = "not gated (oracle)"
        if row["retrained"]:
            gate = f"retrained, kept attempt {row['kept_attempt']}"
        if decision is not None:
            second = (
                "failed" if decision.retrain_return is None else f"{decision.retrain_return:.4g}"
            )
            gate += f" (first {decision.first_return:.4g}, retrain {second})"
        table.add_row(
            str(row["variant"]),
            row["split"],
            _number(row["return_mean"]),
            _number(row["random_return_mean"]),
            gate,
            str(row["snapshots"]),
            describe_start(row["start"]) if row["start"] else "-",
        )
    return table


def _number(value: float | None) -> str:
    return "-" if value is None else f"{value:.4g}"


@dataclass(frozen=True)
class _Run:
    """What the stages of one `collect` call share."""

    client: PandrClient
    plan: CollectionPlan
    executor: Executor
    progress: CollectProgress
    report: CollectReport


def collect(
    client: PandrClient, plan: CollectionPlan, executor: Executor, progress: CollectProgress
) -> CollectReport:
    """Run both stages; Ctrl-C stops the units and returns the report marked interrupted."""
    report = CollectReport(plan.dataset)
    start = time.perf_counter()
    client.get_or_create_dataset(
        plan.dataset, plan.domain, f"{plan.domain}, preset {plan.preset.name}, seed {plan.seed}"
    )
    try:
        run = _Run(client, plan, executor, progress, report)
        train_collectors(run)
        upload_mixtures(client, plan, report)
        collect_pairs(run)
    except KeyboardInterrupt:
        executor.cancel()
        report.interrupted = True
    report.wall_s = time.perf_counter() - start
    return report


def existing_policies(
    client: PandrClient, plan: CollectionPlan
) -> dict[tuple[int, int], Collector]:
    """The plan's collectors (snapshot 0) and snapshots already on the server, by (variant,
    snapshot); the lowest id wins for a name."""
    by_name = {plan.collector_name(v): (v, 0) for v in plan.collector_variants}
    by_name.update(
        {
            plan.snapshot_name(v, k): (v, k)
            for v in plan.collector_variants
            for k in range(1, plan.snapshots_of(v) + 1)
        }
    )
    found: dict[tuple[int, int], Collector] = {}
    for policy in sorted(client.list_policies(plan.domain), key=lambda p: p["id"]):
        key = by_name.get(policy.get("name") or "")
        if key is None or key in found:
            continue
        stats = policy.get("stats") or {}
        mismatch = _training_mismatch(plan, key[0], stats)
        if mismatch:
            raise CollectError(
                f"dataset {plan.dataset!r}: collector {policy['name']!r} (policy "
                f"{policy['id']}) was trained with another {mismatch}: pick another --dataset, "
                f"or the preset and seed it was collected with"
            )
        found[key] = Collector(
            key[0], int(policy["id"]), policy["architecture"], stats, snapshot=key[1]
        )
    return found


def existing_collectors(client: PandrClient, plan: CollectionPlan) -> dict[int, Collector]:
    """The plan's collectors already on the server (the lowest id wins for a name)."""
    return {v: c for (v, k), c in existing_policies(client, plan).items() if k == 0}


def _training_mismatch(plan: CollectionPlan, variant: int, stats: dict[str, Any]) -> str | None:
    """What differs between a stored collector's training and the plan's, if anything."""
    job = plan.collector_job(variant)
    expected = {
        "preset": job.preset,
        "seed": job.seed,
        "requested_steps": job.ppo_steps,
        "ppo": ppo_settings(plan.domain).to_json(),
    }
    if variant in plan.later_oracles:
        expected["oracle_start"] = plan.preset.oracle_start
    for key, value in expected.items():
        if stats.get(key) != value:
            return f"{key} ({stats.get(key)!r}, not {value!r})"
    return None


def train_collectors(run: _Run) -> None:
    """Train what is missing, gate it, then upload it (snapshots before their collector,
    whose presence marks the whole unit as stored). Oracles that start from the train
    collectors train after those are stored, and are not gated (none is below its start)."""
    stored = existing_policies(run.client, run.plan)
    run.report.collectors = {v: c for (v, k), c in stored.items() if k == 0}
    run.report.snapshots = {key: c for key, c in stored.items() if key[1] > 0}
    run.report.collectors_skipped = sorted(run.report.collectors)
    later = run.plan.later_oracles
    missing = [v for v in run.plan.collector_variants if v not in run.report.collectors]
    jobs = [run.plan.collector_job(v) for v in missing if v not in later]
    run.progress.collectors(len(run.plan.collector_variants), len(run.report.collectors))
    trained = TrainedCollectors.for_run(run.client.base_url, run.plan.dataset)
    results = _run_collector_jobs(run.executor, jobs, run.progress, run.report, trained)
    results = apply_gate(run.plan, run.executor, run.progress, run.report, results, trained)
    for variant in sorted(results):
        _upload(run.client, run.plan, run.report, results[variant], stored)
    oracles = [v for v in missing if v in later]
    if oracles:
        starts = _start_candidates(run.client, run.plan, run.report)
        jobs = [run.plan.collector_job(v, starts=starts) for v in oracles] if starts else []
        if not starts:
            for variant in oracles:
                run.report.failures.append(f"oracle v{variant}: no train collector to start from")
        results = _run_collector_jobs(run.executor, jobs, run.progress, run.report, trained)
        for variant in sorted(results):
            _upload(run.client, run.plan, run.report, results[variant], stored)
    trained.clear()


def _start_candidates(
    client: PandrClient, plan: CollectionPlan, report: CollectReport
) -> tuple[StartCandidate, ...]:
    """The stored train collectors, as an oracle's start candidates."""
    candidates = []
    for variant in plan.spec.train_variants:
        collector = report.collectors.get(variant)
        if collector is None:  # its training failed: reported already
            continue
        if collector.weights is None:
            collector.weights = client.get_policy_weights(collector.policy_id)
        steps = int(collector.stats.get("training_steps", 0))
        candidates.append(StartCandidate(variant, collector.weights, collector.architecture, steps))
    return tuple(candidates)


def _run_collector_jobs(
    executor: Executor,
    jobs: list[CollectorJob],
    progress: CollectProgress,
    report: CollectReport,
    trained: TrainedCollectors | None = None,
) -> dict[int, CollectorResult]:
    """Train the jobs (those a stopped run finished before come from `trained`), each
    kept on disk there as soon as it finishes."""
    results: dict[int, CollectorResult] = {}
    todo = []
    for job in jobs:
        kept = trained.load(job) if trained is not None else None
        if kept is None:
            todo.append(job)
            continue
        results[kept.variant] = kept
        report.collectors_resumed.append(kept.variant)
        report.collector_steps += kept.steps
        progress.unit_done(
            "collector",
            kept.steps,
            f"v{kept.variant}: return {kept.stats['return_mean']:.3g} (resumed)",
        )
    for outcome in executor.run(train_collector, todo, ordered=True):
        _note_retry(outcome, report)
        if not outcome.ok:
            report.failures.append(f"{outcome.job.label()}: {outcome.error}")
            continue
        result: CollectorResult = outcome.result
        if trained is not None:
            trained.save(outcome.job, result)
        results[result.variant] = result
        report.collector_steps += result.steps
        progress.unit_done(
            "collector",
            result.steps,
            f"v{result.variant}: return {result.stats['return_mean']:.3g}",
        )
    return results


def apply_gate(
    plan: CollectionPlan,
    executor: Executor,
    progress: CollectProgress,
    report: CollectReport,
    results: dict[int, CollectorResult],
    trained: TrainedCollectors | None = None,
) -> dict[int, CollectorResult]:
    """Retrain once (next derived seed) each new collector the quality gate fails; keep the
    better of the two by improvement over random. Stored collectors count in the yardstick
    but are not judged again (they were gated by the run that stored them)."""
    fraction = plan.preset.gate_fraction
    # A rerun that finds such oracles stored leaves them out, as the first run did.
    ungated = plan.later_oracles
    improvements = {
        v: c.stats["return_mean"] - c.stats["random_return_mean"]
        for v, c in report.collectors.items()
        if v not in ungated
    }
    improvements.update({v: r.improvement for v, r in results.items()})
    failing = (
        [v for v in failing_collectors(improvements, fraction) if v in results]
        if fraction > 0
        else []
    )
    if not failing:
        return results
    retrained = _run_collector_jobs(
        executor, [plan.collector_job(v, attempt=1) for v in failing], progress, report, trained
    )
    for variant in failing:
        first, second = results[variant], retrained.get(variant)
        keep_second = second is not None and second.improvement > first.improvement
        kept = second if keep_second and second is not None else first
        decision = GateDecision(
            variant,
            float(gate_threshold(improvements, variant, fraction) or 0.0),
            float(first.stats["return_mean"]),
            None if second is None else float(second.stats["return_mean"]),
            float(first.stats["random_return_mean"]),
            1 if keep_second else 0,
        )
        kept.stats["gate"] = decision.to_json()
        for snapshot in kept.snapshots:
            snapshot.stats["gate"] = decision.to_json()
        results[variant] = kept
        report.gate.append(decision)
    return results


def _upload(
    client: PandrClient,
    plan: CollectionPlan,
    report: CollectReport,
    result: CollectorResult,
    stored: dict[tuple[int, int], Collector],
) -> None:
    for snapshot in result.snapshots:
        key = (result.variant, snapshot.index)
        if key not in stored:  # a run stopped between a collector's uploads left it there
            report.snapshots[key] = _post(
                client, plan, result.variant, snapshot, plan.snapshot_name(*key)
            )
    report.collectors[result.variant] = _post(
        client, plan, result.variant, result, plan.collector_name(result.variant)
    )
    report.collectors_trained.append(result.variant)


def _post(
    client: PandrClient,
    plan: CollectionPlan,
    variant: int,
    unit: CollectorResult | Snapshot,
    name: str,
) -> Collector:
    policy_id = client.create_policy(
        plan.domain, variant, unit.architecture, unit.weights, unit.stats, name=name
    )
    index = unit.index if isinstance(unit, Snapshot) else 0
    return Collector(
        variant, policy_id, unit.architecture, unit.stats, unit.weights, snapshot=index
    )


def upload_mixtures(client: PandrClient, plan: CollectionPlan, report: CollectReport) -> None:
    """Store the plan's mixtures that the server does not hold yet (by name); a mixture
    whose member collector is missing (its training failed) is skipped."""
    stored = {
        p.get("name"): p for p in sorted(client.list_policies(plan.domain), key=lambda p: -p["id"])
    }
    for spec in plan.mixtures:
        name = plan.mixture_name(spec.index)
        if name in stored:
            row = stored[name]
            report.mixtures[spec.index] = Collector(
                spec.policy_index, int(row["id"]), row["architecture"], row["stats"]
            )
            continue
        members = [report.collectors.get(v) for v in spec.members]
        if any(m is None for m in members):
            continue
        actors = []
        for member in members:
            assert member is not None
            if member.weights is None:
                member.weights = client.get_policy_weights(member.policy_id)
            actors.append(actor_from_safetensors(member.weights, member.architecture))
        weights, architecture = mixture_to_safetensors(actors, spec.weights)  # type: ignore[arg-type]  # members are actors
        stats = {
            "role": "mixture",
            "members": list(spec.members),
            "member_policies": [m.policy_id for m in members if m is not None],
            "weights": list(spec.weights),
            "preset": plan.preset.name,
            "seed": plan.seed,
        }
        policy_id = client.create_policy(plan.domain, None, architecture, weights, stats, name=name)
        report.mixtures[spec.index] = Collector(
            spec.policy_index, policy_id, architecture, stats, weights
        )


def collect_pairs(run: _Run) -> None:
    train = run.plan.spec.train_variants
    counts = _pair_counts(run.client, run.plan.dataset)
    wanted = run.plan.preset.episodes_per_pair
    jobs: list[PairJob] = []
    policies = _rolled_out_policies(run.plan, run.report)
    for variant in train:
        for collector in policies:
            count = counts.get((variant, collector.policy_id), 0)
            if count == wanted:
                run.report.pairs_skipped.append((variant, collector.variant))
            elif count:
                run.report.pairs_partial.append((variant, collector.variant, count))
            else:
                jobs.append(_pair_job(run.client, run.plan, variant, collector))
    run.progress.pairs(len(train) * len(policies), len(run.report.pairs_skipped))
    for outcome in run.executor.run(collect_pair, jobs, ordered=True):
        _note_retry(outcome, run.report)
        if not outcome.ok:
            run.report.failures.append(f"{outcome.job.label()}: {outcome.error}")
            continue
        result: PairResult = outcome.result
        with _sigint_deferred():
            # One request, so a pair is stored whole or not at all.
            run.client.post_episodes(
                run.plan.dataset, result.episodes, max_request_bytes=sys.maxsize
            )
        run.report.pairs_collected.append((result.variant, result.policy_index))
        run.report.rollout_steps += result.steps
        run.progress.unit_done("pair", result.steps)


def _rolled_out_policies(plan: CollectionPlan, report: CollectReport) -> list[Collector]:
    """Every train collector (one whose training failed is reported already), each followed
    by its snapshots, then the mixtures."""
    policies = []
    for index in plan.spec.train_variants:
        if index not in report.collectors:
            continue
        policies.append(report.collectors[index])
        policies += [
            report.snapshots[(index, k)]
            for k in range(1, plan.snapshots_of(index) + 1)
            if (index, k) in report.snapshots
        ]
    return policies + [report.mixtures[k] for k in sorted(report.mixtures)]


def _pair_job(
    client: PandrClient, plan: CollectionPlan, variant: int, collector: Collector
) -> PairJob:
    if collector.weights is None:
        collector.weights = client.get_policy_weights(collector.policy_id)
    return PairJob(
        plan.domain,
        variant,
        collector.variant,
        collector.policy_id,
        collector.weights,
        collector.architecture,
        plan.seed,
        plan.preset.episodes_per_pair,
        snapshot=collector.snapshot,
    )


def _pair_counts(client: PandrClient, dataset: str) -> dict[tuple[int, int], int]:
    summary = client.dataset_summary(dataset)
    return {
        (p["variant"], p["policy"]): int(p["episodes"])
        for p in summary["pairs"]
        if p["variant"] is not None and p["policy"] is not None
    }


def _note_retry(outcome: UnitOutcome, report: CollectReport) -> None:
    if outcome.attempts > 1:
        state = "failed again" if not outcome.ok else "succeeded on retry"
        report.retried.append(f"{outcome.job.label()}: {state} (first: {outcome.errors[0]})")


@contextmanager
def _sigint_deferred() -> Iterator[None]:
    """Hold Ctrl-C until the block ends: a posted pair is then known to be stored."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pending: list[object] = []
    previous = signal.signal(signal.SIGINT, lambda *args: pending.append(args))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        if pending:
            raise KeyboardInterrupt
