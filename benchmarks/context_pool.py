"""Does the probe's z_e pick better collectors than V does? On held-out train variants only.

Mixture ascent's pool is the collectors V ranks first. `/infer-context` also says which
train variants the probe's z_e lies nearest to (the context encoder's centroids), and every
train variant has its own collector. Here, per validation block of `client tune`, one
pandr-c validation model (trained without the block's variants and their collectors; seed
`--seed`) answers each probe, and these picks are scored by their realised mean return
over `--episodes` episodes on fixed seeds:

- `v_ranked`: V's top collector (what pick-only acts with);
- `v_mixture`: the two-collector mixture of V's top two, weight by V (mixture ascent's
  objective at the interpolated centroids);
- `context`: the collector of the nearest train variant;
- `context_mixture`: the collectors of the two nearest train variants, weight by V;
- `context_inverse`: the same pair, weights by inverse z_e distance (V not asked);
- `context_half`: the same pair, half and half;
- `context_projection`: the same pair, the weight where the probe's z_e projects onto the
  segment between the two variants' z_e (each the mean of `CENTROID_PROBES` probes there);
- `context_v_pick`: the one of the pair V rates higher;
- `snapped_v_pick`: V's pick with the nearest variant's z_e (the mean of
  `CENTROID_PROBES` probes there) in place of the probe's: V where it was trained;
- `projected_v_pick`: V's pick at the probe's z_e projected onto the pair's segment;
- `context_best`: the same pair at its best weight (by the rollouts: what the pair holds);
- `probe` (not adapting) and `perfect` (the best collector by the same rollouts).

No test variant is used. Finished validation models of the dataset are reused.

    python -m benchmarks.context_pool --server URL --domain spaceship-charge \\
        --dataset spaceship-charge-bench

Writes benchmarks/results/context-pool-<dataset>.json and prints one line per block.
"""

from __future__ import annotations

import json
import time
from typing import Any

import numpy as np

from benchmarks.mixture_validation import validation_parser, write_result
from benchmarks.model_ensemble import (
    WEIGHTS,
    Case,
    member_jobs,
    member_view,
    members,
    mixture_weight,
    top_pair,
)
from client import rollout
from client.adaptation import fetch_value
from client.api import PandrClient
from client.tuning import held_out_collectors, validation_folds
from shared.domains import make_env

PICKS = (
    "probe",
    "v_ranked",
    "v_mixture",
    "context",
    "context_mixture",
    "context_inverse",
    "context_half",
    "context_projection",
    "context_v_pick",
    "snapped_v_pick",
    "projected_v_pick",
    "context_best",
    "perfect",
)


def context_pair(
    nearest: list[dict[str, Any]], home: dict[int, int]
) -> tuple[tuple[int, int], float, list[dict[str, Any]]]:
    """The collectors of the two nearest train variants that have one, the first's
    inverse-distance weight (to 0.1), and those two `nearest` rows."""
    near = [row for row in nearest if row["variant"] in home][:2]
    if len(near) < 2:
        raise ValueError("fewer than two of the nearest variants have a collector")
    inverse = [1.0 / max(row["distance"], 1e-9) for row in near]
    pair = (home[near[0]["variant"]], home[near[1]["variant"]])
    return pair, round(inverse[0] / sum(inverse), 1), near


CENTROID_PROBES = 3


def variant_centroid(api, model, variant: int, actors: dict[int, Any], seed: int) -> np.ndarray:
    """The mean z_e of CENTROID_PROBES probes in a train variant, each with another
    collector (the first ones by id) and its own seed."""
    domain = model["domain"]
    z = []
    for k, policy in enumerate(sorted(actors)[:CENTROID_PROBES]):
        context = rollout.probe(
            lambda: make_env(domain, variant), actors[policy], 50, seed=seed * 1000 + 900 + k
        )
        z.append(api.infer_context(model["id"], context, domain=domain)["z_e"])
    return np.mean(np.asarray(z), axis=0)


def projection_weight(z: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """The weight of `a` at the point of the segment a-b nearest to z, to 0.1."""
    span = a - b
    w = float(np.dot(z - b, span) / max(float(np.dot(span, span)), 1e-12))
    return round(min(max(w, 0.0), 1.0), 1)


def v_pick_at(api, model, states: np.ndarray, z_e: np.ndarray, ids: list[int]) -> int:
    """The collector of `ids` that V scores highest with `z_e` as the environment."""
    answer = api.adapt(
        model["id"], states, z_e=z_e.tolist(), domain=model["domain"], steps=0, kappa=0.0
    )
    rows = [row for row in answer["policies"] if row["policy"] in ids]
    return int(max(rows, key=lambda row: row["predicted_value"])["policy"])


def block_rows(api, model, variant: int, probes: int, episodes: int, seed: int) -> list[dict]:
    value = fetch_value(api, model)
    case = Case(api, [model], variant, [seed * 1000 + 700 + i for i in range(episodes)])
    home = {row["variant"]: i for i, row in case.rows.items()}  # train variant -> its collector
    states = rollout.initial_states(case.make, case.seeds[:8])
    rng = np.random.default_rng([seed, variant])
    rows = []
    centroids: dict[int, np.ndarray] = {}
    for n, probe in enumerate(rng.choice(case.ids, size=min(probes, len(case.ids)), replace=False)):
        context = rollout.probe(
            case.make, case.actors[int(probe)], 50, seed=seed * 1000 + variant * 10 + n
        )
        view = member_view(api, model, value, context, states, case.ids)
        pair, inverse, near = context_pair(list(view.nearest), home)
        for row in near:
            if row["variant"] not in centroids:
                centroids[row["variant"]] = variant_centroid(
                    api, model, row["variant"], case.actors, seed
                )
        ends = [centroids[row["variant"]] for row in near]
        projected = projection_weight(view.z_e, *ends)
        on_segment = projected * ends[0] + (1.0 - projected) * ends[1]
        v_pair = top_pair(view.predicted, case.ids)
        row = {
            "variant": variant,
            "probe_policy": int(probe),
            "probe": case.of(int(probe)),
            "v_ranked": case.of(v_pair[0]),
            "v_mixture": case.mixture(v_pair, mixture_weight([view], v_pair, states)),
            "context": case.of(pair[0]),
            "context_mixture": case.mixture(pair, mixture_weight([view], pair, states)),
            "context_inverse": case.mixture(pair, inverse),
            "context_half": case.mixture(pair, 0.5),
            "context_projection": case.mixture(pair, projected),
            "projected_weight": projected,
            "context_v_pick": case.of(max(pair, key=lambda i: view.predicted[case.ids.index(i)])),
            "snapped_v_pick": case.of(v_pick_at(api, model, states, ends[0], case.ids)),
            "projected_v_pick": case.of(v_pick_at(api, model, states, on_segment, case.ids)),
            "context_best": max(case.mixture(pair, float(w)) for w in WEIGHTS),
            "perfect": float(case.realised.max()),
            "nearest": near,
            "pair": list(pair),
        }
        rows.append(row)
    return rows


def summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {"cases": len(rows)}
    for pick in PICKS:
        out[pick] = float(np.mean([r[pick] for r in rows]))
    for pick in PICKS[2:-1]:
        diff = np.array([r[pick] - r["v_ranked"] for r in rows])
        out[f"{pick}-v_ranked"] = {
            "mean": float(diff.mean()),
            "se": float(diff.std(ddof=1) / np.sqrt(len(diff))),
        }
    return out


def main() -> None:
    parser = validation_parser((__doc__ or "").split("\n\n")[0], episodes=5)
    args = parser.parse_args()
    started = time.perf_counter()
    api = PandrClient(args.server)
    result: dict[str, Any] = {"dataset": args.dataset, "seed": args.seed, "blocks": []}
    rows: list[dict[str, Any]] = []
    for block in validation_folds(args.domain):
        config = {
            "exclude_variants": block,
            "exclude_policies": held_out_collectors(api, args.domain, args.dataset, block),
        }
        (model,) = members(api, member_jobs(api, args.dataset, args.preset, config, [args.seed]))
        cases = [
            row
            for variant in block
            for row in block_rows(api, model, variant, args.probes, args.episodes, args.seed)
        ]
        rows.extend(cases)
        result["blocks"].append(
            {
                "variants": block,
                "model": model["id"],
                "rows": cases,
                "summary": summary(cases),
            }
        )
        print(block, json.dumps(result["blocks"][-1]["summary"]))
    result["summary"] = summary(rows)
    write_result(f"context-pool-{args.dataset}-seed{args.seed}", result, started)


if __name__ == "__main__":
    main()
