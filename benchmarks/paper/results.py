"""The benchmark JSON's pieces, from the Evaluated cells of every model and the baselines.

Per algorithm: zero-shot and online aggregates, the per-model baselines (V-ranked
collector, decoded at 0 GA steps, equal-budget online pick), V's ranking diagnostics
(Spearman's rho per model and variant, the exploitation gap of each choice), the GA-steps
and K tables where planned, and the normalised scores and interval estimates
(`add_scores`, once the baselines are known).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from datetime import datetime
from typing import Any

import numpy as np

from benchmarks.paper import scores, stats
from benchmarks.paper.harness import TABLE_STEPS, Evaluated, ModelRun, Plan

PerSeed = dict[int, dict[int, Any]]
SELECTIONS = ("zero_shot", "online")
MODEL_BASELINES = ("v_ranked", "decoded_0", "equal_budget")


def per_seed(
    evaluated: Mapping[int, Mapping[int, Evaluated]], getter: Callable[[Evaluated], Any]
) -> PerSeed:
    return {s: {v: getter(e) for v, e in by_v.items()} for s, by_v in evaluated.items()}


def method(evaluated: Mapping[int, Mapping[int, Evaluated]]) -> str:
    methods = {e.method for by_v in evaluated.values() for e in by_v.values()}
    return methods.pop() if len(methods) == 1 else "mixed"


def model_baselines(
    evaluated: Mapping[int, Mapping[int, Evaluated]], variants: Sequence[int]
) -> dict[str, Any]:
    """The per-model baselines: returns aggregated like the selections, and the picks."""
    out: dict[str, Any] = {}
    for name in MODEL_BASELINES:
        entry = scores.aggregate(per_seed(evaluated, lambda e, n=name: e.baselines[n]), variants)
        entry["policies"] = {
            str(s): {str(v): e.picks[name] for v, e in by_v.items()}
            for s, by_v in evaluated.items()
        }
        out[name] = entry
    budgets = [e.budget for by_v in evaluated.values() for e in by_v.values()]
    out["equal_budget"]["extra_episodes"] = float(np.mean(budgets))
    out["v_ranked"]["extra_episodes"] = out["decoded_0"]["extra_episodes"] = 0
    return out


def ranking(
    evaluated: Mapping[int, Mapping[int, Evaluated]], variants: Sequence[int]
) -> dict[str, Any]:
    """Spearman's rho between V's prediction and each train collector's return, per model
    and variant; the predicted values of the choices (gaps come in `add_scores`)."""
    predicted = {}
    first = next(iter(next(iter(evaluated.values())).values()))
    for key in first.predicted:
        predicted[key] = {
            str(s): {str(v): e.predicted[key] for v, e in by_v.items()}
            for s, by_v in evaluated.items()
        }
    return {
        "spearman": scores.mean_of_defined(per_seed(evaluated, lambda e: e.spearman), variants),
        "predicted": predicted,
    }


def algorithm_results(
    plan: Plan,
    evaluated: Mapping[int, Mapping[int, Evaluated]],
    runs: Mapping[int, ModelRun],
    variants: Sequence[int],
) -> dict[str, Any]:
    def by_seed(getter: Callable[[Evaluated], Any]) -> PerSeed:
        return per_seed(evaluated, getter)

    extras = [e.online_extra for by_v in evaluated.values() for e in by_v.values()]
    online = scores.aggregate(by_seed(lambda e: e.online), variants)
    online["extra_episodes"] = float(np.mean(extras))
    online["extra_episodes_total"] = int(np.sum(extras))
    result: dict[str, Any] = {
        "seeds": sorted(evaluated),
        "models": {str(s): runs[s].model["id"] for s in sorted(evaluated)},
        "method": method(evaluated),
        "acted": sorted({e.acted for by_v in evaluated.values() for e in by_v.values()}),
        "acted_shares": acted_shares(evaluated),
        "zero_shot": scores.aggregate(by_seed(lambda e: e.zero_shot), variants),
        "online": online,
        "train_s": {str(s): train_seconds(runs[s].job) for s in sorted(evaluated)},
        "train_steps": stage_steps(runs[min(evaluated)].model),
        "baselines": model_baselines(evaluated, variants),
        "ranking": ranking(evaluated, variants),
    }
    first = next(iter(next(iter(evaluated.values())).values()))
    if first.ga_online:
        result["ga_steps"] = {
            "zero_shot": {
                n: scores.aggregate(by_seed(lambda e, n=n: e.ga_zero_shot[n]), variants)
                for n in first.ga_zero_shot
            },
            "online": {
                n: scores.aggregate(by_seed(lambda e, n=n: e.ga_online[n]), variants)
                for n in first.ga_online
            },
        }
        for n, row in result["ga_steps"]["online"].items():
            row["extra_episodes"] = (int(n) + 1) * plan.online_episodes
        every = {}
        for k in first.every:
            every[k] = scores.aggregate(by_seed(lambda e, k=k: e.every[k]), variants)
            every[k]["extra_episodes"] = first.every_extra[k]
        result["eval_every"] = {"ga_steps": max(TABLE_STEPS), "K": every}
    return result


def acted_shares(evaluated: Mapping[int, Mapping[int, Evaluated]]) -> dict[str, float]:
    """What zero-shot acted with (decoded, switching, probe: the incumbent kept, ...), as
    shares of the (seed x variant) cells."""
    acted = [e.acted for by_v in evaluated.values() for e in by_v.values()]
    return {name: acted.count(name) / len(acted) for name in sorted(set(acted))}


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


def baseline_results(
    raw: Mapping[str, Any], probes: Mapping[int, int], variants: Sequence[int]
) -> dict[str, Any]:
    oracle = scores.fixed_policy(raw["oracle"])
    oracle["policies"] = raw["oracle_policies"]
    random_ = scores.fixed_policy(raw["random"])
    train = scores.train_collectors(raw["train"], variants)
    by_seed = {
        s: {v: float(np.mean(raw["train"][p][v])) for v in variants} for s, p in probes.items()
    }
    probe = scores.aggregate(by_seed, variants)
    probe["policies"] = {str(s): p for s, p in probes.items()}
    head = scores.headroom(raw["oracle"], raw["train"], variants)
    span = oracle["mean"] - random_["mean"]
    head.update(
        {
            "oracle": oracle["mean"],
            "train_mean": train["mean"],
            "random": random_["mean"],
            # the part of (oracle - random) that a blind pick of a collector loses
            "share_of_oracle_minus_random": head["gap"] / span if span else None,
        }
    )
    return {
        "oracle": oracle,
        "train_collectors": train,
        "probe": probe,
        "random": random_,
        "headroom": head,
    }


def add_scores(results: dict[str, Any], reps: int = stats.REPS) -> None:
    """Normalised and captured scores, exploitation gaps, and interval estimates."""
    base = results["baselines"]
    oracle, random_ = base["oracle"]["mean"], base["random"]["mean"]
    train = base["train_collectors"]["mean"]
    for entry in results["algorithms"].values():
        rows = {sel: entry[sel] for sel in SELECTIONS}
        rows.update(entry.get("baselines", {}))
        entry["scores"] = {
            sel: {
                "normalised": scores.seed_scores(row["per_seed"], random_, oracle),
                "captured": scores.seed_scores(row["per_seed"], train, oracle),
            }
            for sel, row in rows.items()
        }
        if "ranking" in entry:
            entry["ranking"]["exploitation_gap"] = exploitation_gaps(entry, random_, oracle)
    results["statistics"] = statistics(results, reps)


def gap_sources(entry: Mapping[str, Any]) -> dict[str, tuple[str, Mapping[str, Any]]]:
    """Choice -> (its key in ranking.predicted, its return aggregate)."""
    sources = {
        "zero_shot": ("zero_shot", entry["zero_shot"]),
        "v_ranked": ("v_ranked", entry["baselines"]["v_ranked"]),
        "decoded_0": ("v_ranked", entry["baselines"]["decoded_0"]),
    }
    for n, row in entry.get("ga_steps", {}).get("zero_shot", {}).items():
        sources[f"ga:{n}"] = (f"ga:{n}", row)
    return sources


def exploitation_gaps(entry: Mapping[str, Any], low: float, high: float) -> dict[str, Any]:
    """Per choice: V's predicted value minus the measured return, both normalised by
    (random, oracle), over (seed, variant); `ga:N` is the zero-shot choice after N steps
    and `decoded_0` the GA table's step 0."""
    predicted = entry["ranking"]["predicted"]
    variants = list(entry["zero_shot"]["per_variant"])
    out = {}
    for name, (key, row) in gap_sources(entry).items():
        realised = row["per_seed_variant"]
        cells = {
            int(s): {
                int(v): scores.exploitation_gap(predicted[key][s][v], realised[s][v], low, high)
                for v in variants
            }
            for s in realised
        }
        out[name] = scores.mean_of_defined(cells, [int(v) for v in variants])
    return out


def score_rows(entry: Mapping[str, Any]) -> dict[str, Mapping[str, Any]]:
    rows = {sel: entry[sel] for sel in SELECTIONS}
    rows.update({name: row for name, row in entry.get("baselines", {}).items()})
    return {name: row for name, row in rows.items() if "per_seed_variant" in row}


PAIRED = (("zero_shot", "v_ranked"), ("zero_shot", "decoded_0"), ("online", "equal_budget"))
# the probability of improvement of every algorithm over these (pandr-c: for pandr-ce)
REFERENCES = ("pdvf", "pandr", "pandr-c")


def statistics(results: Mapping[str, Any], reps: int) -> dict[str, Any]:
    """Interval estimates over (seed x variant) of the normalised scores (stats.py):
    per algorithm and selection (or per-model baseline) the mean and IQM with 95% CIs;
    paired differences of a selection and a baseline of the same models; P(X > Y)."""
    base = results["baselines"]
    low, high = base["random"]["mean"], base["oracle"]["mean"]
    variants = [str(v) for v in results["test_variants"]]
    matrices: dict[str, dict[str, np.ndarray]] = {}
    out: dict[str, Any] = {
        "normalisation": {"low": low, "high": high},
        "reps": reps,
        "confidence": stats.CONFIDENCE,
        "algorithms": {},
        "probability_of_improvement": {},
    }
    for name, entry in results["algorithms"].items():
        found = {
            sel: stats.score_matrix(row["per_seed_variant"], variants, low, high)
            for sel, row in score_rows(entry).items()
        }
        matrices[name] = {sel: m for sel, m in found.items() if m is not None}
        per = {sel: stats.aggregate_intervals(m, reps) for sel, m in matrices[name].items()}
        per["differences"] = {
            f"{a}-{b}": stats.paired_difference(matrices[name][a], matrices[name][b], reps)
            for a, b in PAIRED
            if a in matrices[name] and b in matrices[name]
        }
        out["algorithms"][name] = per
    for ref in REFERENCES:
        for name in matrices:
            if ref not in matrices or name == ref:
                continue
            out["probability_of_improvement"][f"{name}>{ref}"] = {
                sel: stats.probability_of_improvement(matrices[name][sel], matrices[ref][sel], reps)
                for sel in SELECTIONS
                if sel in matrices[name] and sel in matrices[ref]
            }
    return out
