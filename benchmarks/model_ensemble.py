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
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import rankdata, spearmanr

from benchmarks.mixture_validation import validation_parser
from client import rollout
from client.adaptation import collector_actor, training_collectors
from client.api import PandrClient
from client.commands.train import follow_job
from client.tuning import held_out_collectors, validation_folds
from shared.domains import make_env

RESULTS = Path(__file__).resolve().parent / "results"
PICKS = ("probe", "single", "mean", "rank", "perfect")


def members(
    api: PandrClient, dataset: str, preset: str, config: dict[str, Any], seeds: list[int]
) -> list[dict[str, Any]]:
    """The pandr-c models of `config` at each seed: finished jobs' where they exist, the
    rest queued together (the server runs PANDR_MAX_JOBS at once) and followed."""
    wanted = json.loads(json.dumps(config))  # as the job resource holds it
    done: dict[int, int] = {}
    for job in api.list_jobs(state="succeeded"):
        if (job["dataset"], job["algorithm"], job["preset"]) == (dataset, "pandr-c", preset):
            if job["config"] == wanted and job["seed"] in seeds:
                done.setdefault(job["seed"], job["model"])
    queued = {
        seed: api.submit_job(dataset, "pandr-c", seed=seed, preset=preset, config=config)["id"]
        for seed in seeds
        if seed not in done
    }
    for seed, job_id in queued.items():
        job = follow_job(api, job_id, quiet=True, poll_s=5.0)
        if job["state"] != "succeeded":
            raise SystemExit(f"job {job_id} ended {job['state']}: {job['error']}")
        done[seed] = job["model"]
    return [api.get_model(done[seed]) for seed in seeds]


def picks(predicted: np.ndarray) -> dict[str, int]:
    """predicted: members x collectors -> the column each ensemble rule picks."""
    ranks = np.stack([rankdata(row) for row in predicted])
    return {
        "mean": int(np.argmax(predicted.mean(axis=0))),
        "rank": int(np.argmax(ranks.mean(axis=0))),
    }


def block_cases(
    api: PandrClient,
    models: list[dict[str, Any]],
    variant: int,
    probes: int,
    episodes: int,
    seed: int,
) -> list[dict[str, Any]]:
    """One row per probe in `variant`: every pick's realised return, each member's
    Spearman correlation of predicted and realised returns over the collectors."""
    domain = models[0]["domain"]

    def make():
        return make_env(domain, variant)

    known = set(models[0]["config"]["policy_ids"])
    collectors = {row["id"]: row for row in training_collectors(api, models[0])}
    ids = sorted(i for i in collectors if i in known)
    seeds = [seed * 1000 + 700 + i for i in range(episodes)]
    realised = np.array(
        [np.mean(rollout.evaluate(make, collector_actor(api, collectors[i]), seeds)) for i in ids]
    )
    states = rollout.initial_states(make, seeds[:8])
    rng = np.random.default_rng([seed, variant])
    rows = []
    for n, probe in enumerate(rng.choice(ids, size=min(probes, len(ids)), replace=False)):
        actor = collector_actor(api, collectors[int(probe)])
        context = rollout.probe(make, actor, 50, seed=seed * 1000 + variant * 10 + n)
        predicted = np.stack([member_scores(api, m, context, states, ids) for m in models])
        chosen = picks(predicted)
        singles = [float(realised[int(np.argmax(row))]) for row in predicted]
        rows.append(
            {
                "variant": variant,
                "probe_policy": int(probe),
                "probe": float(realised[ids.index(int(probe))]),
                "single": float(np.mean(singles)),
                "members": singles,
                "mean": float(realised[chosen["mean"]]),
                "rank": float(realised[chosen["rank"]]),
                "perfect": float(realised.max()),
                "spearman": [float(spearmanr(row, realised).statistic) for row in predicted],
                "spearman_mean": float(spearmanr(predicted.mean(axis=0), realised).statistic),
                "policies": ids,
                "predicted": predicted.tolist(),
                "realised": realised.tolist(),
            }
        )
    return rows


def member_scores(
    api: PandrClient,
    model: dict[str, Any],
    context: dict[str, np.ndarray],
    states: np.ndarray,
    ids: list[int],
) -> np.ndarray:
    """The member's predicted value of each collector in `ids` for the probe's z_e."""
    domain = model["domain"]
    z_e = api.infer_context(model["id"], context, domain=domain)["z_e"]
    answer = api.adapt(model["id"], states, z_e=z_e, domain=domain, steps=0, kappa=0.0)
    scored = {row["policy"]: row["predicted_value"] for row in answer["policies"]}
    return np.array([scored[i] for i in ids])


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
        out[pick] = float(np.mean([r[pick] for r in rows]))
    for pick in ("mean", "rank"):
        diff = np.array([r[pick] - r["single"] for r in rows])
        out[f"{pick}-single"] = {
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
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    started = time.perf_counter()
    api = PandrClient(args.server)
    seeds = list(range(args.members))
    result: dict[str, Any] = {"dataset": args.dataset, "members": seeds, "blocks": []}
    rows: list[dict[str, Any]] = []
    for block in validation_folds(args.domain):
        excluded = held_out_collectors(api, args.domain, args.dataset, block)
        config = {"exclude_variants": block, "exclude_policies": excluded}
        models = members(api, args.dataset, args.preset, config, seeds)
        block_rows = [
            row
            for variant in block
            for row in block_cases(api, models, variant, args.probes, args.episodes, args.seed)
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
    result["wall_s"] = round(time.perf_counter() - started, 1)
    RESULTS.mkdir(exist_ok=True)
    out = RESULTS / f"model-ensemble-{args.dataset}.json"
    out.write_text(json.dumps(result, indent=1) + "\n")
    print("all", json.dumps(result["summary"]))
    print(f"wrote {out} ({result['wall_s']:.0f} s)")


if __name__ == "__main__":
    main()
