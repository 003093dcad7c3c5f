"""Is the value heads' spread of a predicted gain honest off the train range? On held-out
train variants only.

Per bootstrap unit (`value_bootstrap_unit`: episodes, variants) one pandr-c validation
model is trained without one block of train variants and the collectors trained there
(client tune's first fold). In each held-out variant, `--probes` probes each with their
own collector of the model: 50 probe steps, z_e, `/adapt` at 0 steps (the V-ranked
collector) with the probe collector as `incumbent`. The answer's predicted gain and its
paired spread are set against the realised gain (V-ranked minus probe collector, mean
return over `--episodes` episodes on the same seeds). No test variant is used.

    python -m benchmarks.incumbent_calibration --server URL --domain swimmer-fluid \\
        --dataset swimmer-fluid-quick --preset quick

Writes benchmarks/results/incumbent-calibration-<dataset>.json and prints one line per
unit: the mean predicted and realised gain, the mean spread, the share of cases whose
realised gain lies within 2 spreads of the prediction, and what the incumbent rule
(kappa 1) gave against always switching.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.mixture_validation import trainer, validation_parser
from client import rollout
from client.adaptation import collector_actor, training_collectors
from client.api import PandrClient
from client.tuning import held_out_collectors, validation_folds
from shared.domains import make_env

RESULTS = Path(__file__).resolve().parent / "results"
UNITS = ("episodes", "variants")


def cases(
    api: PandrClient, model: dict[str, Any], variant: int, probes: int, episodes: int, seed: int
) -> list[dict[str, Any]]:
    """One row per probe in `variant`: predicted gain, spread, realised gain."""
    domain = model["domain"]

    def make():
        return make_env(domain, variant)

    known = set(model["config"]["policy_ids"])
    collectors = {row["id"]: row for row in training_collectors(api, model) if row["id"] in known}
    ids = sorted(collectors)
    rng = np.random.default_rng([seed, variant])
    seeds = [seed * 1000 + 700 + i for i in range(episodes)]
    returns: dict[int, float] = {}

    def realised(policy: int) -> float:
        if policy not in returns:  # V's pick may be any policy of the data (a mixture)
            actor = collector_actor(api, collectors.get(policy) or api.get_policy(policy))
            returns[policy] = float(np.mean(rollout.evaluate(make, actor, seeds)))
        return returns[policy]

    rows = []
    for probe in rng.choice(ids, size=min(probes, len(ids)), replace=False).tolist():
        actor = collector_actor(api, collectors[probe])
        context = rollout.probe(make, actor, 50, seed=seed * 1000 + variant * 10 + len(rows))
        z_e = api.infer_context(model["id"], context, domain=domain)["z_e"]
        answer = api.adapt(
            model["id"],
            rollout.initial_states(make, seeds),
            z_e=z_e,
            domain=domain,
            steps=0,
            kappa=0.0,
            radius=0.0,
            incumbent=probe,
        )
        rule, ranked = answer["incumbent"], answer["ranked"]["policy"]
        rows.append(
            {
                "variant": variant,
                "probe": probe,
                "ranked": ranked,
                "predicted_gain": rule["gain"],
                "gain_std": rule["gain_std"],
                "confident": rule["confident"],
                "realised_gain": realised(ranked) - realised(probe),
            }
        )
    return rows


def summary(rows: list[dict[str, Any]]) -> dict[str, float]:
    predicted = np.array([r["predicted_gain"] for r in rows])
    realised = np.array([r["realised_gain"] for r in rows])
    spread = np.array([r["gain_std"] for r in rows])
    confident = np.array([r["confident"] for r in rows])
    return {
        "cases": len(rows),
        "predicted_gain": float(predicted.mean()),
        "realised_gain": float(realised.mean()),
        "gain_std": float(spread.mean()),
        "within_2_std": float(np.mean(np.abs(realised - predicted) <= 2 * spread)),
        "confident_share": float(confident.mean()),
        # acting with the rule: the V-ranked collector where confident, else the probe
        "rule_gain": float(np.mean(np.where(confident, realised, 0.0))),
        "always_switch_gain": float(realised.mean()),
    }


def main() -> None:
    parser = validation_parser((__doc__ or "").split("\n\n")[0], episodes=2)
    args = parser.parse_args()
    started = time.perf_counter()
    api = PandrClient(args.server)
    block = list(validation_folds(args.domain)[0])
    excluded = held_out_collectors(api, args.domain, args.dataset, block)
    train = trainer(api, args.dataset, args.preset)
    result: dict[str, Any] = {"dataset": args.dataset, "held_out": block, "units": {}}
    for unit in UNITS:
        config = {
            "exclude_variants": block,
            "exclude_policies": excluded,
            "value_bootstrap_unit": unit,
        }
        model = train(config)
        rows = [
            row
            for variant in block
            for row in cases(api, model, variant, args.probes, args.episodes, args.seed)
        ]
        result["units"][unit] = {"model": model["id"], "rows": rows, "summary": summary(rows)}
        print(unit, json.dumps(result["units"][unit]["summary"]))
    result["wall_s"] = time.perf_counter() - started
    RESULTS.mkdir(exist_ok=True)
    out = RESULTS / f"incumbent-calibration-{args.dataset}.json"
    out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {out} ({result['wall_s']:.0f} s)")


if __name__ == "__main__":
    main()
