"""The adaptation journey on the client: probe, infer z_e, adapt, decode, act, report.

Nothing is trained here: the server answers with embeddings, the client acts locally
with the decoded policy (phi_pi^dec, downloaded once per model and cached on disk), or,
where the server does not predict the adapted policy to beat the V-ranked training
collector with confidence (`gain_confident`), with that collector's own policy; and
where what it would switch to is not predicted to beat the probe collector it acts with
now with confidence (the incumbent rule, `incumbent.confident`), it keeps that probe
collector: adapting never switches on a guess. Models tuned to act by switching
(`adapt_act="switching"`) act with client.switching: at every state the best, by the
downloaded value function, of the V-ranked collectors' own policies; models tuned to act
"nearest" act with the own policy of the collector of the train variant whose z_e centroid
lies nearest the probe's (the server's answer names it; V is not asked which is best);
pandr-cm models tuned to act "rollout" act with the own policy of the collector whose
rollouts in the server's world model of the probe's variant predict the highest return
(the probe's context goes to /adapt instead of z_e).
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from client import rollout
from client.api import PandrClient
from client.mixture import mixture_policy
from client.switching import Member, SwitchingPolicy, pool
from shared.choices import ACTS
from shared.decoder import Decoder
from shared.domains import get_domain, make_env, variant_params
from shared.policy import ActorMixture, actor_from_safetensors
from shared.value import ValueFunction

PROBE_STEPS = 50
SELECTIONS = ("predicted", "online")


@dataclass(frozen=True)
class RunOptions:
    episodes: int = 5
    select: str = "predicted"
    probe_steps: int = PROBE_STEPS
    ga_steps: int | None = None  # None: the model's own (adapt_steps of its config)
    starts: int = 16
    record_every: int = 10
    lr: float | None = None
    init: str = "policies"  # GA starts from the training collectors' z_pi (see docs/results.md)
    online_episodes: int = 1
    seed: int = 0
    probe_policy: int | None = None
    # also roll out every training collector on the same seeds: what a blind pick and a
    # perfect pick among them return, beside the adapted policy
    baselines: bool = False
    act: str | None = None  # None: the model's own (adapt_act of its config)
    pool: int | None = None  # switching members; None: the model's adapt_pool
    # the incumbent rule: keep the probe collector unless /adapt predicts switching to beat
    # it with confidence; False: always act with what the model picks
    keep_incumbent: bool = True
    # the check by rollouts: roll out what the rule chose and the probe collector for this
    # many episodes each (their own seeds) and switch only if the choice measured higher;
    # 0: no check (zero extra episodes)
    verify_episodes: int = 0


_ASCENT_OPTIONS = ("starts", "lr", "init", "record_every", "seed")
"""RunOptions fields that /adapt takes under the same name."""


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
    # "decoded": the adapted z_pi through the decoder; "collector": the V-ranked training
    # collector's own policy (the fallback); "nearest": the own policy of the collector of
    # the train variant nearest the probe's z_e; "switching": the best by V at every state of
    # the pool's collectors; "probe": the probe collector, not adapted; chosen by
    # prediction or, online, by rollouts
    acted_with: str = "decoded"
    acting_policy: int | None = None
    ranked_policy: int | None = None
    predicted_std: float = 0.0
    gain_confident: bool = True
    # the answer's incumbent rule (the probe collector as incumbent): gain, gain_std,
    # kappa, confident; None where not asked
    incumbent: dict[str, Any] | None = None
    baselines: dict[str, Any] | None = None
    # switching: each member collector's share of the evaluation steps (policy id -> share)
    switch_shares: dict[str, float] | None = None
    # mixture: the collectors acted with and their weights
    mixture: dict[str, Any] | None = None
    # the check by rollouts (verify_episodes > 0): what the rule chose, the two measured
    # means, whether it switched; None where no check ran
    verification: dict[str, Any] | None = None

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def decoder_cache_dir() -> Path:
    root = os.environ.get("PANDR_CACHE_DIR") or Path.home() / ".cache" / "pandr"
    return Path(root) / "decoders"


def fetch_decoder(api: PandrClient, model: dict[str, Any]) -> Decoder:
    """The model's decoder, from the disk cache or downloaded once (keyed by weights hash)."""
    return _cached(api, model, "", api.get_decoder, Decoder.from_bytes)


def fetch_value(api: PandrClient, model: dict[str, Any]) -> ValueFunction:
    """The model's value function (numpy), cached on disk like the decoder."""
    return _cached(api, model, "-value", api.get_value, ValueFunction.from_bytes)


def _cached(api: PandrClient, model: dict[str, Any], suffix: str, download, parse):
    server_key = hashlib.sha256(api.base_url.encode()).hexdigest()[:12]
    name = f"{model['id']}-{model['weights_sha256'][:16]}{suffix}"
    path = decoder_cache_dir() / server_key / name
    if path.is_file():
        return parse(path.read_bytes())
    data = download(model["id"])
    parsed = parse(data)  # validate before caching
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_bytes(data)
    tmp.replace(path)
    return parsed


def acting_rule(model: dict[str, Any], options: RunOptions) -> tuple[str, int]:
    """(act, pool size): the options' where given, else the model's tuned adapt_act and
    adapt_pool (models trained before switching existed act decoded)."""
    config = model.get("config", {}).get("train_config", {})
    act = options.act or config.get("adapt_act", "decoded")
    if act not in ACTS:
        raise ValueError(f"act: expected one of {ACTS}, got {act!r}")
    size = options.pool if options.pool is not None else int(config.get("adapt_pool", 3))
    if size < 1:
        raise ValueError(f"pool: must be >= 1, got {size}")
    return act, size


def server_act(act: str, size: int, embedding: str | None = None) -> dict[str, Any]:
    """/adapt's `act` and `pool` for a client acting rule: the server ascends in the
    collectors' mixture weights for "mixture", in z_pi (for the decoder) otherwise, and
    answers the nearest variant's collector for "nearest" and the world model's pick for
    "rollout"; `embedding` names where a
    mixture is embedded (else the model's own setting)."""
    if act in ("nearest", "rollout"):
        return {"act": act}
    if act != "mixture":
        return {"act": "decoded"}
    return {"act": "mixture", "pool": size} | (
        {} if embedding is None else {"mixture_embedding": embedding}
    )


def probe_of(act: str, inferred: dict[str, Any], context: dict[str, Any]) -> dict[str, Any]:
    """/adapt's probe: its z_e, or for act "rollout" the context itself (the world model
    encodes the probe's transitions, not z_e)."""
    return {"context": context} if act == "rollout" else {"z_e": inferred["z_e"]}


def newest_model(api: PandrClient, domain: str) -> dict[str, Any]:
    models = api.list_models(domain=domain)
    if not models:
        raise LookupError(f"model: no trained model for domain {domain!r}; run `client train`")
    return max(models, key=lambda m: m["id"])


def probe_collector(
    api: PandrClient, model: dict[str, Any], chosen: int | None, seed: int
) -> dict[str, Any]:
    """A training collector of the model's dataset (the paper probes with one of them)."""
    policies = training_collectors(api, model)
    if chosen is not None:
        policies = [p for p in policies if p["id"] == chosen]
        if not policies:
            raise LookupError(
                f"probe_policy: {chosen} is not a training collector of "
                f"dataset {model['dataset']!r}"
            )
    if not policies:
        raise LookupError(
            f"probe_policy: dataset {model['dataset']!r} has no training collectors on the server"
        )
    return policies[np.random.default_rng(seed).integers(len(policies))]


def run(
    api: PandrClient,
    domain: str,
    variant: int | None,
    params: dict[str, float],
    model_id: int | None,
    options: RunOptions,
) -> RunReport:
    if options.select not in SELECTIONS:
        raise ValueError(f"select: expected one of {SELECTIONS}, got {options.select!r}")
    resolved = variant_params(domain, variant, **params)
    model = api.get_model(model_id) if model_id is not None else newest_model(api, domain)
    if model["domain"] != domain:
        raise ValueError(
            f"model: model {model['id']} belongs to {model['domain']!r}, not {domain!r}"
        )

    def make():
        return make_env(domain, variant, **params)

    seeds = [options.seed * 1000 + 100 + i for i in range(options.episodes)]
    policy_row = probe_collector(api, model, options.probe_policy, options.seed)
    collector = collector_actor(api, policy_row)
    context = rollout.probe(make, collector, options.probe_steps, seed=options.seed * 1000)
    inferred = api.infer_context(model["id"], context, domain=domain)
    starts = rollout.initial_states(make, seeds[: min(len(seeds), 8)])
    act, size = acting_rule(model, options)
    answer = api.adapt(
        model["id"],
        starts,
        **probe_of(act, inferred, context),
        domain=domain,
        steps=options.ga_steps,
        incumbent=incumbent_of(model, policy_row["id"], options),
        **{name: getattr(options, name) for name in _ASCENT_OPTIONS},
        **server_act(act, size),
    )
    decoder = fetch_decoder(api, model)
    switching = switching_policy(api, model, answer, inferred["z_e"], options)
    probe = (collector, policy_row["id"])
    choice = choose_policy(
        api, make, decoder, answer, options, switching, probe if act == "probe" else None, probe
    )
    ruled = choice
    choice, verification = verify_choice(make, ruled, probe, options)
    probe_returns = rollout.evaluate(make, collector, seeds)
    # the probe collector kept: the same policy on the same seeds, rolled out once
    adapted = (
        probe_returns
        if choice.policy is collector
        else rollout.evaluate(make, choice.policy, seeds)
    )
    if verification is not None and options.baselines:
        # what acting without the check would have returned on the evaluation seeds
        unchecked = (
            adapted if verification["switched"] else rollout.evaluate(make, ruled.policy, seeds)
        )
        verification["unchecked_return"] = float(np.mean(unchecked))
    baselines = collector_baselines(api, model, make, seeds) if options.baselines else None
    api.record_outcome(answer["adaptation"], adapted, options.select)
    ranked = answer.get("ranked") or {}
    return RunReport(
        domain=domain,
        variant=variant,
        params=resolved,
        model=model["id"],
        probe_policy=policy_row["id"],
        probe_return=float(np.mean(probe_returns)),
        adapted_return=float(np.mean(adapted)),
        selection=options.select,
        extra_episodes=choice.extra_episodes,
        adaptation=answer["adaptation"],
        predicted_value=answer["predicted_value"],
        nearest=inferred["nearest"],
        probe_returns=probe_returns,
        adapted_returns=adapted,
        chosen_step=choice.step,
        acted_with=choice.acted_with,
        acting_policy=choice.acting_policy,
        ranked_policy=ranked.get("policy"),
        predicted_std=float(answer.get("predicted_std", 0.0)),
        gain_confident=bool(answer.get("gain_confident", True)),
        incumbent=_without_embedding(answer.get("incumbent")),
        baselines=baselines,
        switch_shares=(
            choice.policy.shares() if isinstance(choice.policy, SwitchingPolicy) else None
        ),
        mixture=(
            {"policies": list(choice.policy.policies), "weights": list(choice.policy.weights)}
            if isinstance(choice.policy, ActorMixture)
            else None
        ),
        verification=verification,
    )


def verify_choice(
    make, choice: Choice, probe: tuple[Any, int], options: RunOptions
) -> tuple[Choice, dict[str, Any] | None]:
    """The check by rollouts: where the rule would switch away from the probe collector,
    roll both out on `verify_episodes` seeds of their own (neither the probe's nor the
    evaluation's) and switch only if the choice measured strictly higher; the episodes
    count as extra. Adapting then loses to not adapting only by the noise of those
    episodes, whatever V predicted."""
    if options.verify_episodes < 1 or choice.acted_with == "probe":
        return choice, None
    seeds = [options.seed * 1000 + 800 + i for i in range(options.verify_episodes)]
    switched = float(np.mean(rollout.evaluate(make, choice.policy, seeds)))
    kept = float(np.mean(rollout.evaluate(make, probe[0], seeds)))
    record = {
        "episodes": len(seeds),
        "chosen": choice.acted_with,
        "chosen_return": switched,
        "probe_return": kept,
        "switched": switched > kept,
    }
    spent = choice.extra_episodes + 2 * len(seeds)
    if switched > kept:
        return replace(choice, extra_episodes=spent), record
    return Choice(probe[0], "probe", probe[1], 0, spent), record


def incumbent_of(model: dict[str, Any], probe_policy: int, options: RunOptions) -> int | None:
    """/adapt's `incumbent`: the probe collector, where the incumbent rule is on and the
    model has its embedding (a validation model leaves some collectors out)."""
    policy_ids = model.get("config", {}).get("policy_ids") or []
    return probe_policy if options.keep_incumbent and probe_policy in policy_ids else None


def _without_embedding(row: dict[str, Any] | None) -> dict[str, Any] | None:
    return None if row is None else {k: v for k, v in row.items() if k != "z_pi"}


def switching_policy(
    api: PandrClient, model: dict[str, Any], answer: dict[str, Any], z_e: Any, options: RunOptions
) -> SwitchingPolicy | None:
    """The switching policy over the answer's top-`pool` collectors when the model (or
    the options) act by switching, else None."""
    act, size = acting_rule(model, options)
    rows = answer.get("policies") or []
    if act != "switching" or not rows:
        return None
    members = [
        Member(
            row["policy"],
            np.asarray(row["z_pi"]),
            collector_actor(api, api.get_policy(row["policy"])),
        )
        for row in pool(rows, size)
    ]
    config = model.get("config", {}).get("train_config", {})
    return SwitchingPolicy(
        fetch_value(api, model),
        np.asarray(z_e),
        members,
        kappa=float(config.get("adapt_kappa", 0.0)),
    )


def training_collectors(api: PandrClient, model: dict[str, Any]) -> list[dict[str, Any]]:
    """The policy rows of the model's dataset's collectors on train variants, by id (PPO
    snapshots of a `bench-snapshots` dataset are policies of the data, not collectors)."""
    spec = get_domain(model["domain"])
    prefix = f"{model['dataset']}/collector-v"
    rows = [
        p
        for p in api.list_policies(model["domain"])
        if _is_collector(p.get("name") or "", prefix) and p["variant"] in spec.train_variants
    ]
    return sorted(rows, key=lambda p: p["id"])


def _is_collector(name: str, prefix: str) -> bool:
    """`<dataset>/collector-v<variant>`; not a PPO snapshot (`...-v<variant>-s<k>`)."""
    return name.startswith(prefix) and name[len(prefix) :].isdigit()


def collector_baselines(
    api: PandrClient, model: dict[str, Any], make, seeds: list[int]
) -> dict[str, Any]:
    """Every training collector's mean return on these seeds; the blind pick (their mean)
    and the perfect pick (their best) in this variant."""
    returns = {
        row["id"]: float(np.mean(rollout.evaluate(make, collector_actor(api, row), seeds)))
        for row in training_collectors(api, model)
    }
    best = max(returns, key=returns.get)  # type: ignore[arg-type]  # dict.get is overloaded
    return {
        "blind_mean": float(np.mean(list(returns.values()))),
        "perfect_pick": returns[best],
        "perfect_pick_policy": best,
        "collectors": {str(k): v for k, v in returns.items()},
    }


def collector_actor(api: PandrClient, policy_row: dict[str, Any]):
    return actor_from_safetensors(
        api.get_policy_weights(policy_row["id"]), policy_row["architecture"]
    )


@dataclass(frozen=True)
class Choice:
    """What `client run` acts with, and what choosing it cost."""

    policy: Any
    # "decoded", "collector", "nearest", "rollout", "mixture", "switching" or "probe"
    acted_with: str
    # the collector's policy id (acted_with collector, nearest, rollout, probe)
    acting_policy: int | None
    step: int
    extra_episodes: int


def choose_policy(
    api: PandrClient,
    make,
    decoder: Decoder,
    answer: dict[str, Any],
    options: RunOptions,
    switching: SwitchingPolicy | None = None,
    probe: tuple[Any, int] | None = None,
    incumbent: tuple[Any, int] | None = None,
) -> Choice:
    """The fallback rule. Predicted selection: the probe collector (actor, policy id) where
    given (the model acts "probe": validation found no adaptation worth it); the
    incumbent (actor, policy id: the probe collector) where given and the answer's
    incumbent rule is not confident that switching beats it; the switching policy where
    the model acts by switching; the nearest variant's collector where the server
    answered method "nearest", the world model's pick where it answered "rollout"; else
    the decoded z_pi where the server predicts it
    beats the V-ranked collector with confidence, else that collector's own policy (no
    decoder loss). Online: every recorded candidate, that collector, the switching
    policy and the incumbent rolled out, the best measured kept. An answer with a
    `mixture` (the model acts "mixture") acts with the collectors' weighted mean action
    where the decoder would act."""
    ranked = answer.get("ranked")
    ranked_id = None if ranked is None else ranked["policy"]

    def ranked_actor():
        return collector_actor(api, api.get_policy(ranked_id))  # type: ignore[arg-type]  # ranked is given

    if options.select == "online":
        return select_online(
            make,
            decoder,
            answer["candidates"],
            options,
            None if ranked_id is None else ranked_actor(),
            ranked_id,
            switching,
            _mixtures(api, make) if answer.get("mixture") else None,
            incumbent if options.keep_incumbent else None,
        )
    if probe is not None:
        return Choice(probe[0], "probe", probe[1], 0, 0)
    rule = answer.get("incumbent")
    if incumbent is not None and rule is not None and not rule["confident"]:
        return Choice(incumbent[0], "probe", incumbent[1], 0, 0)
    if switching is not None:
        return Choice(switching, "switching", None, 0, 0)
    if answer.get("method") in ("nearest", "rollout"):  # one collector, chosen without V
        (chosen_id,) = answer["mixture"]["policies"]
        actor = collector_actor(api, api.get_policy(chosen_id))
        return Choice(actor, answer["method"], chosen_id, 0, 0)
    if ranked_id is not None and not answer.get("gain_confident", True):
        return Choice(ranked_actor(), "collector", ranked_id, 0, 0)
    if answer.get("mixture"):
        return Choice(_mixtures(api, make)(answer["mixture"]), "mixture", None, answer["step"], 0)
    return Choice(decoder.policy(np.asarray(answer["z_pi"])), "decoded", None, answer["step"], 0)


def _mixtures(api: PandrClient, make):
    """mixture dict -> ActorMixture, the members' actors downloaded once each."""
    space = make().action_space
    actors: dict[int, Any] = {}

    def actor_of(policy_id: int):
        if policy_id not in actors:
            actors[policy_id] = collector_actor(api, api.get_policy(policy_id))
        return actors[policy_id]

    def build(mixture: dict[str, Any]) -> ActorMixture:
        return mixture_policy(mixture, actor_of, space.low, space.high)

    return build


def select_online(
    make,
    decoder: Decoder,
    candidates: list[dict[str, Any]],
    options: RunOptions,
    collector: Any = None,
    collector_id: int | None = None,
    switching: SwitchingPolicy | None = None,
    mixtures: Any = None,
    incumbent: tuple[Any, int] | None = None,
) -> Choice:
    """The paper's protocol: roll out every recorded candidate (and the V-ranked collector's
    own policy, the switching policy and the incumbent, the probe collector, when given),
    keep the best measured one; extra episodes count them all."""
    seeds = [options.seed * 1000 + 900 + i for i in range(options.online_episodes)]
    options_list: list[tuple[Any, str, int | None, int]] = [
        (mixtures(c["mixture"]), "mixture", None, c["step"])
        if mixtures is not None and c.get("mixture")
        else (decoder.policy(np.asarray(c["z_pi"])), "decoded", None, c["step"])
        for c in candidates
    ]
    if collector is not None:
        options_list.append((collector, "collector", collector_id, 0))
    if switching is not None:
        options_list.append((switching, "switching", None, 0))
    if incumbent is not None:
        options_list.append((incumbent[0], "probe", incumbent[1], 0))
    scored = [
        (float(np.mean(rollout.evaluate(make, policy, seeds))), i)
        for i, (policy, *_rest) in enumerate(options_list)
    ]
    best = max(scored, key=lambda pair: pair[0])[1]
    policy, acted_with, acting, step = options_list[best]
    return Choice(policy, acted_with, acting, step, len(options_list) * len(seeds))
