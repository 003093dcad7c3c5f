"""The arithmetic of the paper benchmark: selections from GA candidates, aggregation over
test variants and seeds, normalised scores, headroom. Pure functions of numbers.

Conventions (docs/results.md repeats them):
- A candidate list is the `/adapt` answer's, recorded every step (`record_every=1`):
  candidate t is the start with the highest predicted value at GA step t.
- "z_pi after N steps" (zero-shot) is the best-predicted candidate with step <= N: what
  `/adapt` with `steps=N` answers (the iterates do not depend on the total step count).
- Online selection with frequency K evaluates the candidates at steps 0, K, 2K, ... and
  the last step, and keeps the best measured one; K = "last" takes the last candidate
  without any selection episodes.
- A table entry is the mean over seeds of the mean over test variants; std is the sample
  standard deviation over seeds (0 for one seed).
- Ranking diagnostics: Spearman's rank correlation between V's predicted value of each
  train collector's embedding and that collector's measured return; the exploitation gap of
  a choice is its predicted value minus its measured return, both normalised by the
  domain's (random, oracle) means.
- The equal-budget online pick spends B selection episodes on the train collectors,
  episode i on the collector V ranks (i mod N)-th (every collector gets B // N or one
  more; with B < N only V's top B are tried), and keeps the best mean.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from scipy import stats

Candidate = Mapping[str, Any]
Every = int | str  # an int K, or "last"


def mean_std(values: Sequence[float]) -> dict[str, float]:
    """Mean and sample std (ddof 1; 0 for a single value)."""
    array = np.asarray(values, dtype=np.float64)
    if array.size == 0:
        raise ValueError("mean_std: no values")
    std = float(array.std(ddof=1)) if array.size > 1 else 0.0
    return {"mean": float(array.mean()), "std": std, "n": int(array.size)}


def steps_for_every(every: Every, last_step: int) -> list[int]:
    """The GA steps whose candidates an online selection with frequency `every` evaluates."""
    if every == "last":
        return [last_step]
    if not isinstance(every, int) or every < 1:
        raise ValueError(f"every: expected a positive int or 'last', got {every!r}")
    return sorted({*range(0, last_step + 1, every), last_step})


def bound(candidate: Candidate, kappa: float = 0.0) -> float:
    """The candidate's lower confidence bound: predicted value - kappa * predicted std (a
    candidate without a std, from one value head, has std 0)."""
    return candidate["predicted_value"] - kappa * candidate.get("predicted_std", 0.0)


def best_predicted(candidates: Sequence[Candidate], max_step: int, kappa: float = 0.0) -> int:
    """Index of the candidate with the highest predicted value (lower bound, for a
    conservative model's kappa) among steps <= max_step (the earliest on ties, as the
    server's argmax)."""
    eligible = [i for i, c in enumerate(candidates) if c["step"] <= max_step]
    if not eligible:
        raise ValueError(f"best_predicted: no candidate at or before step {max_step}")
    return max(eligible, key=lambda i: (bound(candidates[i], kappa), -i))


def best_measured(measured: Mapping[int, float], indices: Sequence[int]) -> int:
    """Of the candidate indices, the one with the highest measured return (earliest on ties)."""
    if not indices:
        raise ValueError("best_measured: no candidates to choose from")
    return max(indices, key=lambda i: (measured[i], -i))


def normalised(value: float, low: float, high: float) -> float | None:
    """(value - low) / (high - low); None where high == low (the score is undefined)."""
    span = high - low
    if span == 0 or not math.isfinite(span):
        return None
    return (value - low) / span


def aggregate(
    per_seed: Mapping[int, Mapping[int, float]], variants: Sequence[int]
) -> dict[str, Any]:
    """{seed: {variant: mean return}} -> mean/std over seeds of the mean over variants,
    and per variant mean/std over seeds."""
    seeds = sorted(per_seed)
    seed_means = {s: float(np.mean([per_seed[s][v] for v in variants])) for s in seeds}
    result: dict[str, Any] = mean_std([seed_means[s] for s in seeds])
    result["per_variant"] = {str(v): mean_std([per_seed[s][v] for s in seeds]) for v in variants}
    result["per_seed"] = {str(s): seed_means[s] for s in seeds}
    # every (seed, variant) cell: what the interval estimates (benchmarks/paper/stats.py) use
    result["per_seed_variant"] = {
        str(s): {str(v): float(per_seed[s][v]) for v in variants} for s in seeds
    }
    return result


def seed_scores(
    seed_means: Mapping[str, float], low: float, high: float
) -> dict[str, float] | None:
    """A normalised score per seed, then mean/std over seeds; None if undefined."""
    values = [normalised(m, low, high) for m in seed_means.values()]
    if not values or any(v is None for v in values):
        return None
    return mean_std([float(v) for v in values if v is not None])


def fixed_policy(returns: Mapping[int, Sequence[float]]) -> dict[str, Any]:
    """A fixed policy's returns per variant over the evaluation episodes: mean over
    variants; std is the per-variant std over episodes averaged over variants."""
    per_variant = {str(v): mean_std(r) for v, r in returns.items()}
    return {
        "mean": float(np.mean([p["mean"] for p in per_variant.values()])),
        "std": float(np.mean([p["std"] for p in per_variant.values()])),
        "per_variant": per_variant,
    }


def train_collectors(
    returns: Mapping[int, Mapping[int, Sequence[float]]], variants: Sequence[int]
) -> dict[str, Any]:
    """returns[collector][variant] -> episodes. `mean`: the mean over collectors (picking
    one blindly); `best`: per variant the best collector there (a perfect choice among
    them), averaged over variants; `best_single`: the one collector best on average."""
    means = {c: {v: float(np.mean(returns[c][v])) for v in variants} for c in returns}
    per_variant: dict[str, Any] = {}
    for v in variants:
        column = {c: means[c][v] for c in means}
        best = max(column, key=lambda c: (column[c], -c))
        per_variant[str(v)] = {
            "mean": float(np.mean(list(column.values()))),
            "best": column[best],
            "best_policy": best,
        }
    overall = {c: float(np.mean(list(means[c].values()))) for c in means}
    single = max(overall, key=lambda c: (overall[c], -c))
    return {
        "mean": float(np.mean([p["mean"] for p in per_variant.values()])),
        "best": float(np.mean([p["best"] for p in per_variant.values()])),
        "best_single": {"policy": single, "mean": overall[single]},
        "per_variant": per_variant,
        "per_collector": {str(c): overall[c] for c in sorted(overall)},
    }


def headroom(
    oracle: Mapping[int, Sequence[float]],
    train: Mapping[int, Mapping[int, Sequence[float]]],
    variants: Sequence[int],
) -> dict[str, Any]:
    """The oracle against the mean train collector, paired by evaluation episode (every
    policy ran on the same reset seeds): gap = mean over variants and episodes of
    oracle - mean over collectors; gap_se = std over episodes of the per-episode gap
    (averaged over variants) / sqrt(episodes). Evaluation noise only, not PPO's."""
    collectors = sorted(train)
    per_episode = []
    episodes = len(oracle[variants[0]])
    for e in range(episodes):
        diffs = [
            oracle[v][e] - float(np.mean([train[c][v][e] for c in collectors])) for v in variants
        ]
        per_episode.append(float(np.mean(diffs)))
    gap = float(np.mean(per_episode))
    se = float(np.std(per_episode, ddof=1) / math.sqrt(episodes)) if episodes > 1 else math.nan
    per_variant = {
        str(v): float(np.mean(oracle[v]) - np.mean([np.mean(train[c][v]) for c in collectors]))
        for v in variants
    }
    return {
        "gap": gap,
        "gap_se": se,
        "per_variant": per_variant,
        "significant": bool(math.isfinite(se) and abs(gap) > 2 * se),
    }


def spearman(predicted: Sequence[float], realised: Sequence[float]) -> float | None:
    """Spearman's rank correlation (average ranks on ties); None where it is undefined
    (fewer than 2 pairs, or either side constant)."""
    x, y = np.asarray(predicted, np.float64), np.asarray(realised, np.float64)
    if x.shape != y.shape:
        raise ValueError(f"spearman: {x.shape} predictions against {y.shape} returns")
    if x.size < 2 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return None
    return float(stats.spearmanr(x, y).statistic)


def exploitation_gap(predicted: float, realised: float, low: float, high: float) -> float | None:
    """Predicted minus realised return, both normalised by (low, high): how much V
    overrates the choice, in units of oracle - random. None where the span is 0."""
    top, bottom = normalised(predicted, low, high), normalised(realised, low, high)
    return None if top is None or bottom is None else top - bottom


def ranked(values: Mapping[int, float]) -> list[int]:
    """Keys by value, highest first (the smallest key first on ties)."""
    return sorted(values, key=lambda k: (-values[k], k))


def budget_counts(order: Sequence[int], budget: int) -> dict[int, int]:
    """Episodes per collector for an equal-budget pick: episode i goes to order[i % N]."""
    if budget < 0:
        raise ValueError(f"budget: expected >= 0 episodes, got {budget}")
    if not order:
        raise ValueError("budget_counts: no collectors")
    base, extra = divmod(budget, len(order))
    counts = {c: base + int(rank < extra) for rank, c in enumerate(order)}
    return {c: k for c, k in counts.items() if k > 0}


def best_by_rollouts(
    selection: Mapping[int, Sequence[float]], counts: Mapping[int, int], order: Sequence[int]
) -> int:
    """The collector with the best mean over its first counts[c] selection returns
    (on ties the one V ranks higher)."""
    if not counts:
        raise ValueError("best_by_rollouts: no episodes to choose with")
    position = {c: i for i, c in enumerate(order)}
    means = {c: float(np.mean(selection[c][:k])) for c, k in counts.items()}
    return max(means, key=lambda c: (means[c], -position[c]))


def mean_of_defined(
    per_seed: Mapping[int, Mapping[int, float | None]], variants: Sequence[int]
) -> dict[str, Any]:
    """Like `aggregate` for a diagnostic that may be undefined in some cells (None):
    mean/std over the defined (seed, variant) cells, per variant over seeds, and the cells."""
    cells = [per_seed[s][v] for s in per_seed for v in variants]
    defined = [float(c) for c in cells if c is not None]
    result: dict[str, Any] = mean_std(defined) if defined else {"mean": None, "std": None, "n": 0}
    result["undefined"] = len(cells) - len(defined)
    per_variant = {}
    for v in variants:
        column = [float(per_seed[s][v]) for s in per_seed if per_seed[s][v] is not None]
        per_variant[str(v)] = mean_std(column) if column else {"mean": None, "std": None, "n": 0}
    result["per_variant"] = per_variant
    result["per_seed_variant"] = {
        str(s): {str(v): per_seed[s][v] for v in variants} for s in sorted(per_seed)
    }
    return result
