"""Does an ensemble of independently trained models pick a better collector than one model?
On held-out train variants only.

pandr-c's value heads share one z_e and one z_pi encoder, so where the probe's z_e lies
off the train variants their errors are shared, not spread (docs/learner.md). Here each
of `client tune`'s validation blocks gets `--members` pandr-c validation models that
differ only by their training seed (encoders, heads, batches: everything), each trained
without the block's variants and the collectors trained there. In each held-out variant,
`--probes` probes (each its own probe collector and seed; the same context for every
member) go to every member: z_e, then `/adapt` at 0 steps scores every remaining
collector. Picks compared, each by the realised mean return of the picked collector's
own policy over `--episodes` episodes on fixed seeds:

- `single`: each member's own V-ranked collector (the mean over members is what one
  model gives);
- `mean`: the highest mean predicted value over members;
- `rank`: the best mean rank over members (each member's scale drops out);
- `probe` (not adapting) and `perfect` (the best collector by the same rollouts).

No test variant is used. Finished validation models of the dataset are reused.

    python -m benchmarks.model_ensemble --server URL --domain spaceship-charge \\
        --dataset spaceship-charge-bench

Writes benchmarks/results/model-ensemble-<dataset>.json and prints one line per pick.
"""

from __future__ import annotations

import itertools
import json
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.stats import rankdata, spearmanr

from benchmarks.mixture_validation import matching_job, validation_parser, write_result
from client import rollout
from client.adaptation import collector_actor, fetch_value, training_collectors
from client.api import PandrClient
from client.commands.train import follow_job
from client.tuning import held_out_collectors, validation_folds
from shared.domains import make_env
from shared.policy import ActorMixture
from shared.value import ValueFunction

PICKS = ("probe", "single", "mean", "rank", "single_mixture", "mean_mixture", "perfect")
LIVE = ("succeeded", "running", "queued")  # job states whose model will be there


def member_jobs(
    api: PandrClient, dataset: str, preset: str, config: dict[str, Any], seeds: list[int]
) -> dict[int, int]:
    """seed -> the pandr-c job of `config` at that seed: a finished, running or queued
    one where it exists, else a new one (the server runs PANDR_MAX_JOBS at once)."""
    jobs: dict[int, int] = {}
    for seed in seeds:
        job = matching_job(api, dataset, preset, seed, config, LIVE) or api.submit_job(
            dataset, "pandr-c", seed=seed, preset=preset, config=config
        )
        jobs[seed] = job["id"]
    return jobs


def members(api: PandrClient, jobs: dict[int, int]) -> list[dict[str, Any]]:
    """The models of `jobs` (seed -> job id), each followed to its end."""
    models = []
    for seed in sorted(jobs):
        job = follow_job(api, jobs[seed], quiet=True, poll_s=5.0)
        if job["state"] != "succeeded":
            raise SystemExit(f"job {job['id']} ended {job['state']}: {job['error']}")
        models.append(api.get_model(job["model"]))
    return models


def picks(predicted: np.ndarray) -> dict[str, int]:
    """predicted: members x collectors -> the column each ensemble rule picks."""
    ranks = np.stack([rankdata(row) for row in predicted])
    return {
        "mean": int(np.argmax(predicted.mean(axis=0))),
        "rank": int(np.argmax(ranks.mean(axis=0))),
    }


WEIGHTS = np.linspace(1.0, 0.0, 11)  # of the pair's first (higher-ranked) collector; ties go to it


@dataclass(frozen=True)
class Member:
    """One member's view of a probe: its z_e, V, and every collector's centroid."""

    value: ValueFunction
    z_e: np.ndarray
    centroids: dict[int, np.ndarray]
    predicted: np.ndarray  # predicted value of each collector of the case, in its order
    nearest: tuple[dict[str, Any], ...] = ()  # /infer-context's nearest train variants


def member_view(
    api: PandrClient,
    model: dict[str, Any],
    value: ValueFunction,
    context: dict[str, np.ndarray],
    states: np.ndarray,
    ids: list[int],
) -> Member:
    domain = model["domain"]
    inferred = api.infer_context(model["id"], context, domain=domain)
    z_e = inferred["z_e"]
    answer = api.adapt(model["id"], states, z_e=z_e, domain=domain, steps=0, kappa=0.0)
    rows = {row["policy"]: row for row in answer["policies"]}
    return Member(
        value,
        np.asarray(z_e),
        {i: np.asarray(rows[i]["z_pi"]) for i in ids},
        np.array([rows[i]["predicted_value"] for i in ids]),
        tuple(inferred["nearest"]),
    )


def mixture_weight(members: list[Member], pair: tuple[int, int], states: np.ndarray) -> float:
    """The weight of pair[0] in the two-collector mixture that the members' mean value
    (at the interpolated centroids, as mixture ascent's objective) rates highest."""
    a, b = pair
    total = np.zeros(len(WEIGHTS))
    for m in members:
        z = WEIGHTS[:, None] * m.centroids[a] + (1.0 - WEIGHTS[:, None]) * m.centroids[b]
        total += m.value.bound(states, m.z_e, z).mean(axis=0)
    return float(WEIGHTS[int(np.argmax(total))])


def top_pair(predicted: np.ndarray, ids: list[int]) -> tuple[int, int]:
    order = np.argsort(-predicted, kind="stable")
    return ids[int(order[0])], ids[int(order[1])]


class Case:
    """A held-out variant: its collectors, their realised returns, mixtures on demand."""

    def __init__(self, api: PandrClient, models: list[dict[str, Any]], variant: int, seeds):
        self.api, self.variant, self.seeds = api, variant, list(seeds)
        domain = models[0]["domain"]
        self.make = lambda: make_env(domain, variant)
        env = self.make()
        self.low, self.high = env.action_space.low, env.action_space.high
        env.close()
        known = set(models[0]["config"]["policy_ids"])
        rows = {row["id"]: row for row in training_collectors(api, models[0])}
        self.ids = sorted(i for i in rows if i in known)
        self.rows = {i: rows[i] for i in self.ids}  # the collectors' policy rows
        self.actors = {i: collector_actor(api, rows[i]) for i in self.ids}
        self.realised = np.array([self.evaluate(self.actors[i]) for i in self.ids])
        self._mixtures: dict[tuple[int, int, float], float] = {}

    def evaluate(self, actor) -> float:
        return float(np.mean(rollout.evaluate(self.make, actor, self.seeds)))

    def of(self, policy: int) -> float:
        return float(self.realised[self.ids.index(policy)])

    def mixture(self, pair: tuple[int, int], weight: float) -> float:
        """Realised return of weight x pair[0] + (1 - weight) x pair[1]'s actions."""
        if weight in (0.0, 1.0):
            return self.of(pair[0] if weight == 1.0 else pair[1])
        key = (*pair, weight)
        if key not in self._mixtures:
            members = [self.actors[pair[0]], self.actors[pair[1]]]
            actor = ActorMixture(members, [weight, 1.0 - weight], self.low, self.high)
            self._mixtures[key] = self.evaluate(actor)
        return self._mixtures[key]


def block_cases(
    api: PandrClient,
    models: list[dict[str, Any]],
    values: list[ValueFunction],
    variant: int,
    probes: int,
    episodes: int,
    seed: int,
) -> list[dict[str, Any]]:
    """One row per probe in `variant`: every pick's realised return, each member's
    Spearman correlation of predicted and realised returns over the collectors."""
    case = Case(api, models, variant, [seed * 1000 + 700 + i for i in range(episodes)])
    ids, realised = case.ids, case.realised
    states = rollout.initial_states(case.make, case.seeds[:8])
    rng = np.random.default_rng([seed, variant])
    rows = []
    for n, probe in enumerate(rng.choice(ids, size=min(probes, len(ids)), replace=False)):
        context = rollout.probe(
            case.make, case.actors[int(probe)], 50, seed=seed * 1000 + variant * 10 + n
        )
        views = [
            member_view(api, m, v, context, states, ids)
            for m, v in zip(models, values, strict=True)
        ]
        predicted = np.stack([view.predicted for view in views])
        chosen = picks(predicted)
        singles = [float(realised[int(np.argmax(row))]) for row in predicted]
        single_mixtures = []
        for view in views:
            pair = top_pair(view.predicted, ids)
            single_mixtures.append(case.mixture(pair, mixture_weight([view], pair, states)))
        pair = top_pair(predicted.mean(axis=0), ids)
        weight = mixture_weight(views, pair, states)
        rows.append(
            {
                "variant": variant,
                "probe_policy": int(probe),
                "probe": case.of(int(probe)),
                "single": float(np.mean(singles)),
                "members": singles,
                "mean": float(realised[chosen["mean"]]),
                "rank": float(realised[chosen["rank"]]),
                "single_mixture": float(np.mean(single_mixtures)),
                "mean_mixture": case.mixture(pair, weight),
                "mixture": {"pair": list(pair), "weight": weight},
                "perfect": float(realised.max()),
                "spearman": [float(spearmanr(row, realised).statistic) for row in predicted],
                "spearman_mean": float(spearmanr(predicted.mean(axis=0), realised).statistic),
                "policies": ids,
                "predicted": predicted.tolist(),
                "realised": realised.tolist(),
            }
        )
    return rows


def by_size(rows: list[dict[str, Any]], members_n: int) -> dict[str, float]:
    """Ensemble size k -> the mean realised return of the `mean` pick, averaged over
    every k-subset of the members (k = 1 is one model on its own)."""
    out = {}
    for k in range(1, members_n + 1):
        picked = [
            row["realised"][int(np.argmax(np.asarray(row["predicted"])[list(subset)].mean(0)))]
            for row in rows
            for subset in itertools.combinations(range(members_n), k)
        ]
        out[str(k)] = float(np.mean(picked))
    return out


def summary(rows: list[dict[str, Any]], members_n: int) -> dict[str, Any]:
    """Mean realised return per pick; each ensemble pick minus `single`, mean and
    standard error over the cases."""
    out: dict[str, Any] = {"cases": len(rows)}
    for pick in PICKS:
        if all(pick in r for r in rows):
            out[pick] = float(np.mean([r[pick] for r in rows]))
    for pick, base in (("mean", "single"), ("rank", "single"), ("mean_mixture", "mean")):
        if not all(pick in r for r in rows):
            continue
        diff = np.array([r[pick] - r[base] for r in rows])
        out[f"{pick}-{base}"] = {
            "mean": float(diff.mean()),
            "se": float(diff.std(ddof=1) / np.sqrt(len(diff))),
        }
    out["per_member"] = [float(np.mean([r["members"][k] for r in rows])) for k in range(members_n)]
    out["spearman_member"] = float(np.nanmean([np.nanmean(r["spearman"]) for r in rows]))
    out["spearman_ensemble"] = float(np.nanmean([r["spearman_mean"] for r in rows]))
    if all("predicted" in r for r in rows):
        out["mean_by_size"] = by_size(rows, members_n)
    return out


def main() -> None:
    parser = validation_parser((__doc__ or "").split("\n\n")[0], episodes=5)
    parser.add_argument("--members", type=int, default=5)
    args = parser.parse_args()
    started = time.perf_counter()
    api = PandrClient(args.server)
    seeds = list(range(args.members))
    result: dict[str, Any] = {"dataset": args.dataset, "members": seeds, "blocks": []}
    rows: list[dict[str, Any]] = []
    blocks = validation_folds(args.domain)
    # every block's jobs queued first, seed by seed, so training never waits on
    # evaluation and a run cut short has as many members finished in every block
    configs = [
        {
            "exclude_variants": block,
            "exclude_policies": held_out_collectors(api, args.domain, args.dataset, block),
        }
        for block in blocks
    ]
    jobs: list[dict[int, int]] = [{} for _ in blocks]
    for seed in seeds:
        for i, config in enumerate(configs):
            jobs[i].update(member_jobs(api, args.dataset, args.preset, config, [seed]))
    for block, block_jobs in zip(blocks, jobs, strict=True):
        models = members(api, block_jobs)
        values = [fetch_value(api, m) for m in models]
        block_rows = [
            row
            for variant in block
            for row in block_cases(
                api, models, values, variant, args.probes, args.episodes, args.seed
            )
        ]
        rows.extend(block_rows)
        result["blocks"].append(
            {
                "variants": block,
                "models": [m["id"] for m in models],
                "rows": block_rows,
                "summary": summary(block_rows, args.members),
            }
        )
        print(block, json.dumps(result["blocks"][-1]["summary"]))
    result["summary"] = summary(rows, args.members)
    write_result(f"model-ensemble-{args.dataset}", result, started)


if __name__ == "__main__":
    main()
