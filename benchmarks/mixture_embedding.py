"""Where mixture ascent puts a mixture, against where its data puts it (train variants only).

A `bench-mixtures` dataset holds two-collector mixtures as policies of the data, so a model
trained on it has each mixture's own centroid (its mean z_pi over its episodes). For every
mixture this compares that centroid with the two embeddings mixture ascent can use for
its weights: the interpolation of its members' centroids, and the encoded embedding
(`adaptation.EncodedMixture`: the members' decoded actions at their stored training
states, mixed and encoded). Distances are relative to the distance between the members'
centroids. Then, per train variant, Spearman's rho between the model's V at each
embedding and the mixtures' measured returns in the data (mean over variants).

    python benchmarks/mixture_embedding.py --server URL --model ID \\
        --dataset spaceship-charge-bench-mixtures

Writes benchmarks/results/mixture-embedding-<dataset>.json and prints it.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
from scipy.stats import spearmanr

from benchmarks.serve import load_model
from client.api import PandrClient
from server.learning.adaptation import EncodedMixture, value_objective
from server.learning.model import TrainedModel

RESULTS = Path(__file__).resolve().parent / "results"
STATES_PER_VARIANT = 5  # initial states (of the data's episodes) V is averaged over


def mixtures_of(api: PandrClient, model: TrainedModel, domain: str) -> list[dict[str, Any]]:
    """The model's mixture policies: index, member indices and weights."""
    rows = {p["id"]: p for p in api.list_policies(domain)}
    found = []
    for index, policy in enumerate(model.policy_ids):
        stats = rows[policy].get("stats") or {}
        if stats.get("role") == "mixture":
            members = [model.policy_ids.index(p) for p in stats["member_policies"]]
            found.append({"index": index, "members": members, "weights": stats["weights"]})
    return found


def embeddings(model: TrainedModel, mixtures: list[dict[str, Any]]) -> dict[str, torch.Tensor]:
    """Per mixture (N, d): its own centroid, the interpolation, the encoded embedding."""
    if model.policy_states is None or model.policy_states_mask is None:
        raise SystemExit("the model holds no policy segments: train it with this code")
    own, interpolated, encoded = [], [], []
    with torch.no_grad():
        for mixture in mixtures:
            members, w = mixture["members"], torch.tensor([mixture["weights"]])
            vertices = model.policy_centroids[members]
            embed = EncodedMixture(
                vertices,
                model.policy_states[members].flatten(0, 1),
                model.policy_states_mask[members].flatten(0, 1),
                model.policy_encoder,
                model.policy_decoder,
            )
            own.append(model.policy_centroids[mixture["index"]])
            interpolated.append((w @ vertices)[0])
            encoded.append(embed(w)[0])
    return {
        "own": torch.stack(own),
        "interpolated": torch.stack(interpolated),
        "encoded": torch.stack(encoded),
    }


def relative_distances(
    model: TrainedModel, mixtures: list[dict[str, Any]], found: dict[str, torch.Tensor]
) -> dict[str, dict[str, float]]:
    spans = torch.stack(
        [
            (
                model.policy_centroids[m["members"][0]] - model.policy_centroids[m["members"][1]]
            ).norm()
            for m in mixtures
        ]
    )
    out = {}
    for name in ("interpolated", "encoded"):
        ratio = ((found[name] - found["own"]).norm(dim=-1) / spans).numpy()
        out[name] = {
            "median": float(np.median(ratio)),
            "mean": float(ratio.mean()),
            "max": float(ratio.max()),
        }
    return out


def ranking(
    api: PandrClient,
    model: TrainedModel,
    dataset: str,
    mixtures: list[dict[str, Any]],
    found: dict[str, torch.Tensor],
) -> dict[str, float]:
    returns = {
        (p["variant"], p["policy"]): p["return_mean"] for p in api.dataset_summary(dataset)["pairs"]
    }
    rho: dict[str, list[float]] = {name: [] for name in found}
    for position, variant in enumerate(model.variant_ids):
        episodes = api.list_episodes(dataset, variant=variant, limit=STATES_PER_VARIANT)
        states = torch.tensor(
            np.stack(
                [
                    np.asarray(api.get_episode(e["id"], binary=True)["observations"])[0]
                    for e in episodes["episodes"]
                ]
            ),
            dtype=torch.float32,
        )
        objective = value_objective(
            model.value, states, model.env_centroids[position : position + 1]
        )
        measured = [returns[(variant, model.policy_ids[m["index"]])] for m in mixtures]
        for name, z in found.items():
            rho[name].append(float(spearmanr(objective(z).numpy(), measured)[0]))
    return {name: float(np.mean(values)) for name, values in rho.items()}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--server", required=True)
    p.add_argument("--model", type=int, required=True)
    p.add_argument("--dataset", required=True)
    args = p.parse_args()
    api = PandrClient(args.server)
    info = api.get_model(args.model)
    model = load_model(api, args.model).eval()
    mixtures = mixtures_of(api, model, info["domain"])
    found = embeddings(model, mixtures)
    result = {
        "dataset": args.dataset,
        "model": args.model,
        "algorithm": info["algorithm"],
        "seed": info.get("seed"),
        "mixtures": len(mixtures),
        "distance_to_own_centroid": relative_distances(model, mixtures, found),
        "spearman_with_returns": ranking(api, model, args.dataset, mixtures, found),
    }
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"mixture-embedding-{args.dataset}.json").write_text(
        json.dumps(result, indent=2) + "\n"
    )
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
