"""What the server's inference endpoints call on a trained model: encode a probe context,
adapt z_pi (Eq. 8 or the closed form), predict values, decode actions."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
import torch

from server.learning.adaptation import (
    AscentTrace,
    EncodedMixture,
    EnsembleObjective,
    MixtureTrace,
    Objective,
    TrustRegion,
    gradient_ascent,
    initial_embeddings,
    mixture_ascent,
    paired_gain,
    quadratic_optimum,
    value_objective,
)
from server.learning.encoders import Encoder, renormalise_parts
from server.learning.model import TrainedModel
from server.learning.value import QuadraticValue
from server.learning.world_model import Actor, predicted_returns
from shared.domains.rules import EpisodeRules
from shared.value import beats

MAX_ROLLOUT_STARTS = 8  # act "rollout" rolls every collector out from at most this many


def _tensor(array: Any, name: str, columns: int) -> torch.Tensor:
    tensor = torch.as_tensor(np.asarray(array, dtype=np.float32))
    if tensor.ndim != 2 or tensor.shape[1] != columns:
        raise ValueError(
            f"inference: {name} must have shape (T, {columns}), got {tuple(tensor.shape)}"
        )
    return tensor


@torch.no_grad()
def _encode_chunks(
    encoder: Encoder, features: torch.Tensor, chunk: int, renormalise: bool, parts: int = 1
) -> np.ndarray:
    """Encode a long set as K-step chunks (the training segment length) and average the
    chunk embeddings weighted by their valid steps; exact for a set of K steps or fewer."""
    steps = features.shape[0]
    if steps == 0:
        raise ValueError("inference: an empty context has no embedding")
    count = -(-steps // chunk)
    padded = torch.zeros(count * chunk, features.shape[1])
    padded[:steps] = features
    mask = (torch.arange(count * chunk) < steps).view(count, chunk)
    z = encoder(padded.view(count, chunk, -1), mask)
    weights = mask.sum(dim=1, keepdim=True).float()
    mean = (z * weights).sum(dim=0) / weights.sum()
    return (renormalise_parts(mean, parts) if renormalise else mean).numpy()


def encode_context(model: TrainedModel, obs: Any, act: Any, next_obs: Any) -> np.ndarray:
    """z_e (env_dim,) of a context of T transitions (s, a, s')."""
    spec = model.spec
    s = _tensor(obs, "obs", spec.obs_dim)
    a = _tensor(act, "act", spec.act_dim)
    s_next = _tensor(next_obs, "next_obs", spec.obs_dim)
    if not s.shape[0] == a.shape[0] == s_next.shape[0]:
        raise ValueError("inference: obs, act and next_obs must have the same number of rows")
    features = torch.cat([s, a, s_next - s], dim=-1)
    return _encode_chunks(
        model.env_encoder, features, model.config.segment_length, spec.normalize_env, spec.members
    )


def encode_behaviour(model: TrainedModel, obs: Any, act: Any) -> np.ndarray:
    """z_pi (policy_dim,) of a behaviour of T pairs (s, a)."""
    spec = model.spec
    s, a = _tensor(obs, "obs", spec.obs_dim), _tensor(act, "act", spec.act_dim)
    if s.shape[0] != a.shape[0]:
        raise ValueError("inference: obs and act must have the same number of rows")
    features = torch.cat([s, a], dim=-1)
    return _encode_chunks(
        model.policy_encoder,
        features,
        model.config.segment_length,
        spec.normalize_policy,
        spec.members,
    )


@torch.no_grad()
def predict_value(model: TrainedModel, z_e: Any, z_pi: Any, initial_states: Any) -> np.ndarray:
    """Predicted return (denormalised) of each row of z_pi (S, d), mean over the states."""
    objective = value_objective(
        model.value,
        _tensor(initial_states, "initial_states", model.spec.obs_dim),
        torch.as_tensor(np.asarray(z_e, dtype=np.float32)).view(1, -1),
    )
    z = _tensor(np.atleast_2d(z_pi), "z_pi", model.spec.policy_dim)
    return model.normaliser.denormalise(objective(z)).numpy()


@torch.no_grad()
def decode_actions(model: TrainedModel, states: Any, z_pi: Any) -> np.ndarray:
    """phi_pi^dec(s, z_pi) for states (N, obs) -> actions (N, act)."""
    s = _tensor(states, "states", model.spec.obs_dim)
    z = torch.as_tensor(np.asarray(z_pi, dtype=np.float32)).view(1, -1)
    actions: np.ndarray = model.policy_decoder(s, z).numpy()
    return actions


def adapt(
    model: TrainedModel,
    z_e: Any,
    initial_states: Any,
    steps: int | None = None,
    lr: float | None = None,
    starts: int | None = None,
    init: str = "policies",
    record_every: int | None = None,
    seed: int = 0,
    given: Any = None,
    kappa: float | None = None,
    radius: float | None = None,
    act: str | None = None,
    pool: int | None = None,
    mixture_embedding: str | None = None,
    incumbent: int | None = None,
    homes: Mapping[int, int] | None = None,
    rollouts: Rollouts | None = None,
) -> dict[str, Any]:
    """Optimise z_pi for the env embedding z_e from the given initial states.

    Neural models: batched gradient ascent (Eq. 8) from `starts` points (init "random",
    "policies" or "given"); at step 0, every `record_every` steps and at the last, the
    start with the highest objective at that step becomes a candidate; the answer is the
    best iterate over all steps and starts. Conservative models (pandr-c) ascend the
    ensemble's lower confidence bound mean - kappa * std inside a trust region of radius
    `radius` around each start, and choose by that bound. Quadratic models: the closed
    form (+u1, -u1), whatever the other arguments.

    Returns {"method", "z_pi", "predicted_value", "predicted_std", "step", "candidates",
    "policies", "ranked", "gain_confident"}: predicted values are the value's mean in
    return units (mean over states), std the ensemble's spread (0 for one value);
    "policies" scores every training collector's embedding (each row carries it, the
    collector's centroid, as z_pi), "ranked" is the best of them (the V-ranked collector),
    and "gain_confident" says whether the answer's lower bound beats the V-ranked
    collector's predicted value (else a client should act with that collector's own
    policy). With `incumbent` (a policy id of the model's data: the collector the client
    acts with now), "incumbent" scores it and says whether the policy the client would
    switch to beats it with confidence (see `_incumbent`). A conservative model acting
    "nearest" does not ascend: it answers the own collector (`homes`: train variant ->
    policy id) of the train variant whose z_e centroid lies nearest z_e (`_nearest`).
    A pandr-cm model acting "rollout" answers the collector whose rollouts in its world
    model of the probe's variant predict the highest return (`rollouts`, `_rollout`).
    """
    index = None if incumbent is None else policy_index(model, incumbent)
    states = _tensor(initial_states, "initial_states", model.spec.obs_dim)
    env = torch.as_tensor(np.asarray(z_e, dtype=np.float32)).view(1, -1)
    conservative = model.algorithm_spec.conservative
    kappa = (model.config.adapt_kappa if kappa is None else kappa) if conservative else 0.0
    objective = value_objective(model.value, states, env, kappa)
    policies = _policy_scores(model, objective)
    answer = _answer(
        model,
        states,
        env,
        objective,
        policies,
        kappa,
        steps=steps,
        lr=lr,
        starts=starts,
        init=init,
        record_every=record_every,
        seed=seed,
        given=given,
        radius=radius,
        act=act,
        pool=pool,
        mixture_embedding=mixture_embedding,
        homes=homes,
        rollouts=rollouts,
    )
    if index is not None and answer["method"] == "rollout":
        answer["incumbent"] = _rollout_incumbent(answer, index, model.policy_ids[index])
    elif index is not None:
        incumbent_kappa = model.config.adapt_incumbent_kappa if conservative else 0.0
        answer["incumbent"] = _incumbent(model, objective, answer, index, incumbent_kappa)
    return answer


def _answer(
    model: TrainedModel,
    states: torch.Tensor,
    env: torch.Tensor,
    objective: Objective,
    policies: list[dict[str, Any]],
    kappa: float,
    *,
    steps: int | None,
    lr: float | None,
    starts: int | None,
    init: str,
    record_every: int | None,
    seed: int,
    given: Any,
    radius: float | None,
    act: str | None,
    pool: int | None,
    mixture_embedding: str | None,
    homes: Mapping[int, int] | None,
    rollouts: Rollouts | None = None,
) -> dict[str, Any]:
    """adapt()'s answer before the incumbent's test: closed form, nearest variant's
    collector, the world model's pick, mixture or z_pi ascent."""
    config = model.config
    conservative = model.algorithm_spec.conservative
    if isinstance(model.value, QuadraticValue):
        return _closed_form(model, states, env, objective, policies)
    steps = config.adapt_steps if steps is None else steps
    lr = config.adapt_lr if lr is None else lr
    starts = config.adapt_starts if starts is None else starts
    record_every = config.adapt_record_every if record_every is None else record_every
    act = (config.adapt_act if act is None else act) if conservative else "decoded"
    if act == "nearest":
        return _nearest(model, env, policies, homes or {})
    if act == "rollout":
        return _rollout(model, policies, rollouts)
    if act == "mixture":
        pool = config.adapt_pool if pool is None else pool
        embedding = (
            config.adapt_mixture_embedding if mixture_embedding is None else mixture_embedding
        )
        ascent = MixtureAscent(steps, lr, pool, embedding)
        return _mixture(model, objective, policies, ascent, record_every, kappa)
    generator = torch.Generator().manual_seed(seed)
    given_tensor = None if given is None else torch.as_tensor(np.asarray(given, np.float32))
    z_init = initial_embeddings(init, starts, generator, model.policy_centroids, given_tensor)
    region = None
    if conservative:
        radius = config.adapt_radius if radius is None else radius
        region = TrustRegion.around(z_init, model.policy_centroids, radius)
    trace = gradient_ascent(objective, z_init, steps, lr, region)
    answer = _ascent_answer(model, objective, trace, record_every, policies, kappa)
    if region is not None:
        answer.update(kappa=kappa, radius=region.radius)
    return answer


def _ascent_answer(
    model: TrainedModel,
    objective: Objective,
    trace: AscentTrace,
    record_every: int,
    policies: list[dict[str, Any]],
    kappa: float,
    members: list[int] | None = None,
) -> dict[str, Any]:
    """The answer of an ascent: a candidate (the best start) at step 0, every
    `record_every` steps and the last, and the best iterate over steps and starts; with
    `members` (a MixtureTrace over those collectors) each carries its mixture."""
    steps = trace.values.shape[0] - 1
    recorded = sorted({*range(0, steps + 1, max(record_every, 1)), steps})
    rows = [(step, int(torch.argmax(trace.values[step]))) for step in recorded]
    best_step, best_start = trace.best()
    rows.append((best_step, best_start))
    scored = _score(model, objective, torch.stack([trace.iterates[s, k] for s, k in rows]))
    if members is not None:
        weights = cast(MixtureTrace, trace).weights
        for row, (s, k) in zip(scored, rows, strict=True):
            row["mixture"] = _mixture_of(members, weights[s, k])
    candidates = [{"step": s, "start": k, **scored[i]} for i, (s, k) in enumerate(rows[:-1])]
    chosen, ranked = scored[-1], _ranked(policies)
    return {
        "method": "gradient_ascent",
        **chosen,
        "step": best_step,
        "candidates": candidates,
        "policies": policies,
        "ranked": ranked,
        "gain_confident": _confident(chosen, ranked, kappa),
    }


def variant_distances(model: TrainedModel, z_e: Any) -> np.ndarray:
    """(M,) Euclidean distance from z_e to each train variant's z_e centroid."""
    z = np.asarray(z_e, dtype=np.float32).reshape(1, -1)
    distances: np.ndarray = np.linalg.norm(model.env_centroids.numpy() - z, axis=1)
    return distances


def _nearest(
    model: TrainedModel,
    env: torch.Tensor,
    policies: list[dict[str, Any]],
    homes: Mapping[int, int],
) -> dict[str, Any]:
    """adapt() for a model acting "nearest": the own collector of the train variant whose
    z_e centroid lies nearest z_e, the first in order of distance that has one in `homes`.
    V is not asked which policy is best (gain_confident is true), only, by the caller's
    incumbent rule, whether switching to it beats the incumbent."""
    distances = variant_distances(model, env.numpy())
    known = set(model.policy_ids)
    for i in np.argsort(distances, kind="stable").tolist():
        variant = model.variant_ids[i]
        policy = homes.get(variant)
        if policy is not None and policy in known:
            break
    else:
        raise ValueError("act: no train variant of the model has its own collector in homes")
    return _collector_answer("nearest", model, policies, policy, nearest_variant=variant)


def _collector_answer(
    method: str, model: TrainedModel, policies: list[dict[str, Any]], policy: int, **extra: Any
) -> dict[str, Any]:
    """An answer that acts with one collector's own policy, chosen without V (so
    gain_confident is true); its z_pi and values are V's scores of that collector."""
    index = model.policy_ids.index(policy)
    row = policies[index]
    mixture = {"policies": [policy], "weights": [1.0]}
    scored = {key: row[key] for key in ("z_pi", "predicted_value", "predicted_std")}
    return {
        "method": method,
        **scored,
        "step": 0,
        "candidates": [{"step": 0, "start": index, **scored, "mixture": mixture}],
        "policies": policies,
        "ranked": _ranked(policies),
        "gain_confident": True,
        "mixture": mixture,
        **extra,
    }


@dataclass(frozen=True)
class Rollouts:
    """What act "rollout" needs beside the model: the probe's (T, 2 obs + act) rows of
    (s, a, s' - s), the collectors' own policies by policy id, the (S, obs) states to
    start from, the domain's episode length and its end and reward rules if it has any."""

    context: np.ndarray
    actors: Mapping[int, Actor]
    starts: np.ndarray
    horizon: int
    rules: EpisodeRules | None = None  # the domain's, where it states them


def _rollout(
    model: TrainedModel, policies: list[dict[str, Any]], rollouts: Rollouts | None
) -> dict[str, Any]:
    """adapt() for a pandr-cm model acting "rollout": every collector of the model's data
    with a policy in `rollouts.actors` rolls out in the world model of the probe's
    variant; the one predicted highest is the answer (V is not asked which is best:
    gain_confident is true). "rollout_returns" lists every predicted return."""
    world = model.world_model
    if world is None:
        raise ValueError(f"act: 'rollout' needs a world model; {model.algorithm} has none")
    if rollouts is None:
        raise ValueError("act: 'rollout' needs the probe's context and the collectors")
    ids = [policy for policy in model.policy_ids if policy in rollouts.actors]
    if not ids:
        raise ValueError("act: 'rollout' needs the own policy of a collector of the model")
    returns = predicted_returns(
        world,
        world.encode(rollouts.context),
        [rollouts.actors[policy] for policy in ids],
        rollouts.starts[:MAX_ROLLOUT_STARTS],
        rollouts.horizon,
        rollouts.rules,
    )
    predicted = [
        {"policy": p, "predicted_return": float(r)} for p, r in zip(ids, returns, strict=True)
    ]
    best = ids[int(np.argmax(returns))]
    return _collector_answer("rollout", model, policies, best, rollout_returns=predicted)


@dataclass(frozen=True)
class MixtureAscent:
    steps: int
    lr: float
    pool: int
    embedding: str  # presets.MIXTURE_EMBEDDINGS


def _mixture(
    model: TrainedModel,
    objective: Objective,
    policies: list[dict[str, Any]],
    ascent: MixtureAscent,
    record_every: int,
    kappa: float,
) -> dict[str, Any]:
    """adapt() for a model acting "mixture": ascent over the weights of the `pool`
    collectors V ranks first (by the bound), the best iterate over steps and starts."""
    order = sorted(
        range(len(policies)),
        key=lambda i: (-(policies[i]["predicted_value"] - kappa * policies[i]["predicted_std"]), i),
    )[: max(1, min(ascent.pool, len(policies)))]
    members = [policies[i]["policy"] for i in order]
    embedding = _mixture_embedding(model, order, ascent.embedding)
    trace = mixture_ascent(
        objective, model.policy_centroids[order], ascent.steps, ascent.lr, embedding
    )
    answer = _ascent_answer(model, objective, trace, record_every, policies, kappa, members)
    answer["kappa"] = kappa
    return answer


def _mixture_embedding(model: TrainedModel, order: list[int], kind: str) -> EncodedMixture | None:
    """The encoded embedding of the pool's mixtures, where asked for and the checkpoint
    holds the policies' segments (older ones interpolate)."""
    if kind != "encoded" or model.policy_states is None or model.policy_states_mask is None:
        return None
    states = model.policy_states[order].flatten(0, 1)
    mask = model.policy_states_mask[order].flatten(0, 1)
    return EncodedMixture(
        model.policy_centroids[order], states, mask, model.policy_encoder, model.policy_decoder
    )


def _mixture_of(members: list[int], weights: torch.Tensor) -> dict[str, Any]:
    """The collectors with a positive weight, and their weights (summing to 1)."""
    kept = [(p, float(w)) for p, w in zip(members, weights.tolist(), strict=True) if w > 1e-9]
    total = sum(w for _, w in kept)
    return {"policies": [p for p, _ in kept], "weights": [w / total for _, w in kept]}


def _score(model: TrainedModel, objective: Objective, z: torch.Tensor) -> list[dict[str, Any]]:
    """z_pi, predicted value (mean, return units) and std of each row of z (S, d)."""
    if isinstance(objective, EnsembleObjective):
        mean, std = objective.spread(z)
    else:
        mean, std = objective(z), torch.zeros(z.shape[0])
    scale = model.normaliser.high - model.normaliser.low
    values = model.normaliser.denormalise(mean)
    return [
        {
            "z_pi": z[i].tolist(),
            "predicted_value": float(values[i]),
            "predicted_std": float(std[i] * scale),
        }
        for i in range(z.shape[0])
    ]


def _policy_scores(model: TrainedModel, objective: Objective) -> list[dict[str, Any]]:
    """Every training collector's embedding (centroid) scored by the value; each row
    carries the embedding itself (z_pi), for clients that switch among the collectors."""
    scored = _score(model, objective, model.policy_centroids)
    return [
        {
            "policy": int(policy),
            "z_pi": row["z_pi"],
            "predicted_value": row["predicted_value"],
            "predicted_std": row["predicted_std"],
        }
        for policy, row in zip(model.policy_ids, scored, strict=True)
    ]


def policy_index(model: TrainedModel, policy: int) -> int:
    """The row of `policy` in the model's policy embeddings; a ValueError naming the
    `incumbent` field where the model has none for it (its episodes were left out)."""
    if policy not in model.policy_ids:
        raise ValueError(
            f"incumbent: policy {policy} has no embedding in this model (its episodes are "
            f"not in the model's data; its policies: {sorted(model.policy_ids)})"
        )
    return model.policy_ids.index(policy)


def _incumbent(
    model: TrainedModel,
    objective: Objective,
    answer: dict[str, Any],
    index: int,
    kappa: float,
) -> dict[str, Any]:
    """The incumbent rule: the policy a client would switch to (the answer's z_pi where
    gain_confident, else the V-ranked collector's embedding) against the incumbent's
    embedding, paired per value head (adaptation.paired_gain); "confident" where the
    gain's lower bound mean - kappa * std is above 0. If not, the client keeps its
    incumbent: adapting is not predicted to beat not adapting."""
    ranked = answer["ranked"]
    switch_to = answer["z_pi"] if answer["gain_confident"] or ranked is None else ranked["z_pi"]
    gain, spread = _paired(model, objective, switch_to, index)
    row = answer["policies"][index]
    value = row["predicted_value"]
    return {
        **row,
        "gain": gain,
        "gain_std": spread,
        "kappa": kappa,
        "confident": beats(value + gain - kappa * spread, value),
    }


def rollout_gain(
    rollout_returns: list[dict[str, Any]], chosen: int, incumbent: int
) -> float | None:
    """The world model's predicted return of `chosen` minus the incumbent's (act
    "rollout"'s incumbent rule: switch where this beats 0); None where the incumbent's
    own policy was not rolled out."""
    predicted = {row["policy"]: row["predicted_return"] for row in rollout_returns}
    return predicted[chosen] - predicted[incumbent] if incumbent in predicted else None


def _rollout_incumbent(answer: dict[str, Any], index: int, policy: int) -> dict[str, Any]:
    """The incumbent rule of act "rollout", judged by the world model, not by V: switch
    where the answer's collector is predicted to return more than the incumbent (where
    the incumbent's own policy was not rolled out, switch)."""
    (chosen,) = answer["mixture"]["policies"]
    gain = rollout_gain(answer["rollout_returns"], chosen, policy)
    return {
        **answer["policies"][index],
        "gain": 0.0 if gain is None else gain,
        "gain_std": 0.0,
        "kappa": 0.0,
        "confident": gain is None or beats(gain, 0.0),
    }


def _paired(
    model: TrainedModel, objective: Objective, switch_to: Any, index: int
) -> tuple[float, float]:
    """adaptation.paired_gain of switch_to over the policy at `index`, in return units."""
    z = torch.as_tensor(np.asarray(switch_to, dtype=np.float32))
    gain, spread = paired_gain(objective, z, model.policy_centroids[index])
    scale = float(model.normaliser.high - model.normaliser.low)
    return gain * scale, spread * scale


def switch_gain(
    model: TrainedModel, z_e: Any, initial_states: Any, switch_to: Any, incumbent: int
) -> tuple[float, float]:
    """The incumbent rule's (gain, gain_std) in process: V's heads' paired difference
    between switch_to (a z_pi) and the incumbent policy's embedding, in return units."""
    states = _tensor(initial_states, "initial_states", model.spec.obs_dim)
    env = torch.as_tensor(np.asarray(z_e, dtype=np.float32)).view(1, -1)
    objective = value_objective(model.value, states, env)
    return _paired(model, objective, switch_to, policy_index(model, incumbent))


def _ranked(policies: list[dict[str, Any]]) -> dict[str, Any] | None:
    return max(policies, key=lambda row: row["predicted_value"]) if policies else None


def _confident(chosen: dict[str, Any], ranked: dict[str, Any] | None, kappa: float) -> bool:
    """The fallback rule: the answer's lower bound (mean - kappa * std) above the V-ranked
    collector's predicted value. The collector's own policy needs no decoding, so an
    answer not predicted to beat it with confidence is not worth the decoder's loss."""
    if ranked is None:
        return True
    bound = chosen["predicted_value"] - kappa * chosen["predicted_std"]
    return beats(float(bound), float(ranked["predicted_value"]))


def _closed_form(
    model: TrainedModel,
    states: torch.Tensor,
    env: torch.Tensor,
    objective: Objective,
    policies: list[dict[str, Any]],
) -> dict[str, Any]:
    value = cast(QuadraticValue, model.value)  # adapt() answers in closed form for it only
    candidates, _ = quadratic_optimum(value, states, env, model.policy_centroids)
    scored, ranked = _score(model, objective, candidates), _ranked(policies)
    listed = [{"step": 0, "start": i, **row} for i, row in enumerate(scored)]
    return {
        "method": "closed_form",
        **scored[0],
        "step": 0,
        "candidates": listed,
        "policies": policies,
        "ranked": ranked,
        "gain_confident": _confident(scored[0], ranked, 0.0),
    }
