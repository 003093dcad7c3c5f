"""The adaptation journey on the client: probe, infer z_e, adapt, decode, act, report.

Nothing is trained here: the server answers with embeddings, the client acts locally
with the decoded policy (phi_pi^dec, downloaded once per model and cached on disk).
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from client import rollout
from client.api import PandrClient
from shared.decoder import Decoder
from shared.domains import get_domain, make_env, variant_params
from shared.policy import actor_from_safetensors

PROBE_STEPS = 50
SELECTIONS = ("predicted", "online")


@dataclass(frozen=True)
class RunOptions:
    episodes: int = 5
    select: str = "predicted"
    probe_steps: int = PROBE_STEPS
    ga_steps: int = 100
    starts: int = 16
    record_every: int = 10
    lr: float | None = None
    init: str = "policies"  # GA starts from the training collectors' z_pi (see docs/results.md)
    online_episodes: int = 1
    seed: int = 0
    probe_policy: int | None = None


@dataclass
class RunReport:
    domain: str
    variant: int | None
    params: dict[str, float]
    model: int
    probe_policy: int
    probe_return: float
    adapted_return: float
    selection: str
    extra_episodes: int
    adaptation: int
    predicted_value: float
    nearest: list[dict[str, Any]] = field(default_factory=list)
    probe_returns: list[float] = field(default_factory=list)
    adapted_returns: list[float] = field(default_factory=list)
    chosen_step: int = 0

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def decoder_cache_dir() -> Path:
    root = os.environ.get("PANDR_CACHE_DIR") or Path.home() / ".cache" / "pandr"
    return Path(root) / "decoders"


def fetch_decoder(api: PandrClient, model: dict[str, Any]) -> Decoder:
    """The model's decoder, from the disk cache or downloaded once (keyed by weights hash)."""
    server_key = hashlib.sha256(api.base_url.encode()).hexdigest()[:12]
    path = decoder_cache_dir() / server_key / f"{model['id']}-{model['weights_sha256'][:16]}"
    if path.is_file():
        return Decoder.from_bytes(path.read_bytes())
    data = api.get_decoder(model["id"])
    decoder = Decoder.from_bytes(data)  # validate before caching
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_bytes(data)
    tmp.replace(path)
    return decoder


def newest_model(api: PandrClient, domain: str) -> dict[str, Any]:
    models = api.list_models(domain=domain)
    if not models:
        raise LookupError(f"model: no trained model for domain {domain!r}; run `client train`")
    return max(models, key=lambda m: m["id"])


def probe_collector(api: PandrClient, model: dict[str, Any], chosen: int | None,
                    seed: int) -> dict[str, Any]:
    """A training collector of the model's dataset (the paper probes with one of them)."""
    spec = get_domain(model["domain"])
    prefix = f"{model['dataset']}/collector-v"
    policies = [p for p in api.list_policies(model["domain"])
                if (p.get("name") or "").startswith(prefix) and p["variant"] in spec.train_variants]
    if chosen is not None:
        policies = [p for p in policies if p["id"] == chosen]
        if not policies:
            raise LookupError(f"probe_policy: {chosen} is not a training collector of "
                              f"dataset {model['dataset']!r}")
    if not policies:
        raise LookupError(f"probe_policy: dataset {model['dataset']!r} has no training "
                          "collectors on the server")
    policies.sort(key=lambda p: p["id"])
    return policies[np.random.default_rng(seed).integers(len(policies))]


def run(api: PandrClient, domain: str, variant: int | None, params: dict[str, float],
        model_id: int | None, options: RunOptions) -> RunReport:
    if options.select not in SELECTIONS:
        raise ValueError(f"select: expected one of {SELECTIONS}, got {options.select!r}")
    resolved = variant_params(domain, variant, **params)
    model = api.get_model(model_id) if model_id is not None else newest_model(api, domain)
    if model["domain"] != domain:
        raise ValueError(f"model: model {model['id']} belongs to {model['domain']!r}, "
                         f"not {domain!r}")

    def make():
        return make_env(domain, variant, **params)

    seeds = [options.seed * 1000 + 100 + i for i in range(options.episodes)]
    policy_row = probe_collector(api, model, options.probe_policy, options.seed)
    collector = actor_from_safetensors(api.get_policy_weights(policy_row["id"]),
                                       policy_row["architecture"])
    context = rollout.probe(make, collector, options.probe_steps, seed=options.seed * 1000)
    inferred = api.infer_context(model["id"], context, domain=domain)
    starts = rollout.initial_states(make, seeds[: min(len(seeds), 8)])
    answer = api.adapt(model["id"], starts, z_e=inferred["z_e"], domain=domain,
                       steps=options.ga_steps, starts=options.starts, lr=options.lr,
                       init=options.init, record_every=options.record_every, seed=options.seed)
    decoder = fetch_decoder(api, model)
    z_pi, chosen_step, extra = answer["z_pi"], answer["step"], 0
    if options.select == "online":
        z_pi, chosen_step, extra = select_online(make, decoder, answer["candidates"], options)
    adapted = rollout.evaluate(make, decoder.policy(np.asarray(z_pi)), seeds)
    probe_returns = rollout.evaluate(make, collector, seeds)
    api.record_outcome(answer["adaptation"], adapted, options.select)
    return RunReport(domain=domain, variant=variant, params=resolved, model=model["id"],
                     probe_policy=policy_row["id"], probe_return=float(np.mean(probe_returns)),
                     adapted_return=float(np.mean(adapted)), selection=options.select,
                     extra_episodes=extra, adaptation=answer["adaptation"],
                     predicted_value=answer["predicted_value"], nearest=inferred["nearest"],
                     probe_returns=probe_returns, adapted_returns=adapted,
                     chosen_step=chosen_step)


def select_online(make, decoder: Decoder, candidates: list[dict[str, Any]],
                  options: RunOptions) -> tuple[list[float], int, int]:
    """The paper's protocol: roll out every recorded candidate, keep the best measured one.
    Returns (z_pi, its GA step, the extra episodes this cost)."""
    seeds = [options.seed * 1000 + 900 + i for i in range(options.online_episodes)]
    scored = []
    for candidate in candidates:
        returns = rollout.evaluate(make, decoder.policy(np.asarray(candidate["z_pi"])), seeds)
        scored.append((float(np.mean(returns)), candidate))
    best = max(scored, key=lambda pair: pair[0])[1]
    return best["z_pi"], best["step"], len(candidates) * len(seeds)
