"""Gradient-ascent lr against the zero-shot return, on validation models.

    .venv/bin/python benchmarks/ga_lr_sweep.py --server URL --models ID [ID ...]
        [--lr 0.01 0.05 0.2 1.0]

Each model must hold train variants out of its training data (`exclude_variants`, as
`client tune`'s validation model does): the sweep runs in those variants only, so what it
shows may steer a choice; test variants are never used. Per held-out variant a 50-step
probe with a training collector, /infer-context, one /adapt per lr (100 steps, starts at
the collectors' z_pi, 8 initial states), and each answer's z_pi decoded and rolled out
for 5 episodes, with the paper benchmark's reset seeds. Prints the mean return per model
and over all, and writes JSON (default benchmarks/results/ga-lr-<domain>.json).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.paper.evaluation import DecodedSet, returns_by_row  # noqa: E402
from client import rollout  # noqa: E402
from client.adaptation import fetch_decoder, probe_collector  # noqa: E402
from client.api import PandrClient  # noqa: E402
from shared.domains import get_domain, make_env  # noqa: E402
from shared.policy import actor_from_safetensors  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"


def variant_returns(
    api: PandrClient, model: dict[str, Any], variant: int, lrs: list[float]
) -> list[float]:
    domain = model["domain"]

    def make():
        return make_env(domain, variant)

    probe_policy = probe_collector(api, model, None, int(model.get("seed", 0)))
    actor = actor_from_safetensors(
        api.get_policy_weights(probe_policy["id"]), probe_policy["architecture"]
    )
    context = rollout.probe(make, actor, 50, seed=variant * 1_000_000 + 400_000)
    z_e = api.infer_context(model["id"], context, domain=domain)["z_e"]
    starts = rollout.initial_states(make, [variant * 1_000_000 + 300_000 + i for i in range(8)])
    z_pis = [
        api.adapt(
            model["id"], starts, z_e=z_e, domain=domain, steps=100, lr=lr, init="policies", seed=0
        )["z_pi"]
        for lr in lrs
    ]
    decoded = DecodedSet(fetch_decoder(api, model), np.array(z_pis))
    rows = returns_by_row(make, decoded, [variant * 1_000_000 + i for i in range(5)], 64)
    return [float(np.mean(row)) for row in rows]


def held_out_variants(model: dict[str, Any]) -> list[int]:
    """The train variants the model's training left out (never a test variant)."""
    train = set(get_domain(model["domain"]).train_variants)
    excluded = model["config"]["train_config"].get("exclude_variants") or []
    return [v for v in excluded if v in train]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--server", required=True)
    parser.add_argument(
        "--models",
        type=int,
        nargs="+",
        required=True,
        help="validation models (trained with exclude_variants)",
    )
    parser.add_argument("--lr", type=float, nargs="+", default=[0.01, 0.05, 0.2, 1.0])
    parser.add_argument("--output", type=Path)
    args = parser.parse_args()
    with PandrClient(args.server, timeout=300) as api:
        models = [api.get_model(m) for m in args.models]
        domains = {m["domain"] for m in models}
        if len(domains) != 1:
            parser.error(f"--models: the models belong to several domains {sorted(domains)}")
        domain = domains.pop()
        held = {m["id"]: held_out_variants(m) for m in models}
        for model_id, variants in held.items():
            if not variants:
                parser.error(
                    f"--models: model {model_id} holds no train variant out of its "
                    "training (train it with exclude_variants, or use client tune's "
                    "validation model)"
                )
        per_model = {}
        for model in models:
            by_variant = [variant_returns(api, model, v, args.lr) for v in held[model["id"]]]
            per_model[model["id"]] = [float(np.mean(col)) for col in zip(*by_variant, strict=True)]
    means = [float(np.mean(col)) for col in zip(*per_model.values(), strict=True)]
    print("| model | " + " | ".join(f"lr {lr:g}" for lr in args.lr) + " |")
    print("|---|" + "---|" * len(args.lr))
    for name, row in [*per_model.items(), ("mean", means)]:
        print(f"| {name} | " + " | ".join(f"{x:.3f}" for x in row) + " |")
    output = args.output or RESULTS / f"ga-lr-{domain}.json"
    output.write_text(
        json.dumps(
            {
                "domain": domain,
                "lr": args.lr,
                "validation_variants": {str(k): v for k, v in held.items()},
                "per_model": per_model,
                "mean": means,
            },
            indent=1,
        )
    )
    print(f"wrote {output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
