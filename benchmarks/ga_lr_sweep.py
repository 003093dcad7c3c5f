"""Gradient-ascent lr against the zero-shot return, on a server's pandr models.

    .venv/bin/python benchmarks/ga_lr_sweep.py --server URL [--domain spaceship-charge]
        [--models 3] [--lr 0.01 0.05 0.2 1.0]

For the first `--models` pandr models of the domain: per test variant a 50-step probe with
a training collector, /infer-context, one /adapt per lr (100 steps, starts at the
collectors' z_pi, 8 initial states), and each answer's z_pi decoded and rolled out for 5
episodes, with the paper benchmark's reset seeds. Prints the mean return per model and
over all, and writes JSON (default benchmarks/results/ga-lr-<domain>.json).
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


def variant_returns(api: PandrClient, model: dict[str, Any], variant: int,
                    lrs: list[float]) -> list[float]:
    domain = model["domain"]

    def make():
        return make_env(domain, variant)

    probe_policy = probe_collector(api, model, None, int(model.get("seed", 0)))
    actor = actor_from_safetensors(api.get_policy_weights(probe_policy["id"]),
                                   probe_policy["architecture"])
    context = rollout.probe(make, actor, 50, seed=variant * 1_000_000 + 400_000)
    z_e = api.infer_context(model["id"], context, domain=domain)["z_e"]
    starts = rollout.initial_states(make, [variant * 1_000_000 + 300_000 + i for i in range(8)])
    z_pis = [api.adapt(model["id"], starts, z_e=z_e, domain=domain, steps=100, lr=lr,
                       init="policies", seed=0)["z_pi"] for lr in lrs]
    decoded = DecodedSet(fetch_decoder(api, model), np.array(z_pis))
    rows = returns_by_row(make, decoded, [variant * 1_000_000 + i for i in range(5)], 64)
    return [float(np.mean(row)) for row in rows]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--server", required=True)
    parser.add_argument("--domain", default="spaceship-charge")
    parser.add_argument("--models", type=int, default=3)
    parser.add_argument("--lr", type=float, nargs="+", default=[0.01, 0.05, 0.2, 1.0])
    parser.add_argument("--output", type=Path)
    args = parser.parse_args()
    tests = get_domain(args.domain).test_variants
    with PandrClient(args.server, timeout=300) as api:
        models = [m for m in api.list_models(domain=args.domain)
                  if m["algorithm"] == "pandr"][: args.models]
        per_model = {}
        for model in models:
            by_variant = [variant_returns(api, model, v, args.lr) for v in tests]
            per_model[model["id"]] = [float(np.mean(col)) for col in zip(*by_variant,
                                                                       strict=True)]
    means = [float(np.mean(col)) for col in zip(*per_model.values(), strict=True)]
    print("| model | " + " | ".join(f"lr {lr:g}" for lr in args.lr) + " |")
    print("|---|" + "---|" * len(args.lr))
    for name, row in [*per_model.items(), ("mean", means)]:
        print(f"| {name} | " + " | ".join(f"{x:.3f}" for x in row) + " |")
    output = args.output or RESULTS / f"ga-lr-{args.domain}.json"
    output.write_text(json.dumps({"domain": args.domain, "lr": args.lr, "test_variants": tests,
                                  "per_model": per_model, "mean": means}, indent=1))
    print(f"wrote {output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
