"""The adaptation service: probe context -> z_e, z_e -> adapted z_pi, the policy decoder and
the value function for clients.

It bridges the store (model rows, checkpoint files, adaptation rows) and learning's
inference functions. Loaded models stay in a small LRU cache; the server never touches
an environment.

`AdaptationService.infer_context_json` and `.adapt_json` are what the routes call (on
the event loop or in one worker thread): model lookup, computation, the Adaptation row
and the JSON answer in one go. The lookup and the write each take an ORM session of their
own (server/store/adaptations.py), so no transaction or pooled connection is held while
the model computes. Everything around the computation is on the request's critical
path: docs/api.md, "Serving latency", has what it costs.
"""

from __future__ import annotations

import json
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import safetensors.numpy
from pydantic import BaseModel
from sqlalchemy import Engine

from server.db import make_sessionmaker
from server.store import adaptations as store
from server.store.adaptations import ModelRef, NewAdaptation
from server.store.errors import Conflict, Invalid, NotFound
from server.store.files import read_verified
from server.store.tables import utc_now
from shared.domains import get_domain
from shared.domains.rules import RULES
from shared.policy import actor_from_safetensors
from shared.training_schemas import (
    AdaptIn,
    AdaptOut,
    Candidate,
    Context,
    InferContextIn,
    InferContextOut,
    NearestVariant,
)

if TYPE_CHECKING:
    from server.learning.inference import Rollouts
    from server.learning.model import TrainedModel
    from server.learning.world_model import Actor

# server.learning (torch) is imported at the first model load, not at start-up: the
# server is ready without it

NEAREST = 5
DECODER_CONFIG_KEY = "pandr_decoder_config"
VALUE_CONFIG_KEY = "pandr_value_config"


@dataclass(frozen=True)
class CacheStats:
    hits: int
    misses: int
    loaded: int


class ModelCache:
    """Loaded models by id and weights digest, least recently used evicted first; safe
    across threads. It counts its hits and misses (the /metrics page reads them)."""

    def __init__(self, checkpoints_dir: Path, capacity: int = 8) -> None:
        self.checkpoints_dir = checkpoints_dir
        self.capacity = capacity
        self._models: OrderedDict[tuple[int, str], TrainedModel] = OrderedDict()
        self._lock = threading.Lock()
        self._hits = self._misses = 0

    def stats(self) -> CacheStats:
        with self._lock:
            return CacheStats(self._hits, self._misses, len(self._models))

    def get(self, ref: ModelRef, read_config: Callable[[], dict[str, Any]]) -> TrainedModel:
        """The model of `ref`, loaded (config from `read_config()`) if not cached."""
        key = (ref.id, ref.weights_sha256)
        with self._lock:
            if key in self._models:
                self._hits += 1
                self._models.move_to_end(key)
                return self._models[key]
            self._misses += 1
        import torch

        from server.learning.checkpoint import model_from_safetensors

        torch.set_num_threads(1)  # inference runs in request threads: one intra-op thread
        blob = read_verified(self.checkpoints_dir, ref.weights_file, ref.weights_sha256)
        model = model_from_safetensors(blob, read_config())
        with self._lock:
            self._models[key] = model
            while len(self._models) > self.capacity:
                self._models.popitem(last=False)
        return model


@dataclass(frozen=True)
class Served:
    """An answer's JSON bytes and where its time went, in seconds: the computation
    (encoder pass or adaptation) and the whole service call around it (model lookup,
    Adaptation row, JSON encoding included). The routes send both as Server-Timing."""

    content: bytes
    compute_s: float
    service_s: float

    def server_timing(self) -> str:
        return f"compute;dur={self.compute_s * 1e3:.3f}, service;dur={self.service_s * 1e3:.3f}"


def _served(call: Callable[[Any], tuple[BaseModel, float]], request: Any) -> Served:
    start = time.perf_counter()
    answer, compute_s = call(request)
    content = answer.model_dump_json().encode()
    return Served(content, compute_s, time.perf_counter() - start)


class AdaptationService:
    """`/infer-context`, `/adapt`, the decoder and the value files over one engine and model
    cache."""

    def __init__(self, engine: Engine, cache: ModelCache) -> None:
        self.engine = engine
        self.cache = cache
        self.sessions = make_sessionmaker(engine)
        self._actor_cache: dict[tuple[int, str], dict[int, Actor]] = {}
        self._actors_lock = threading.Lock()

    def _lookup(self, model_id: int, domain: str | None) -> tuple[ModelRef, TrainedModel]:
        """The model row's reference and the loaded model, in a read session of their own."""
        with self.sessions() as session:
            ref = store.model_ref(session, model_id)
            if ref is None:
                raise NotFound(f"model: no model with id {model_id}")
            if domain is not None and domain != ref.domain:
                raise Invalid(
                    f"model: model {model_id} belongs to domain {ref.domain!r}, not {domain!r}"
                )
            return ref, self.cache.get(ref, lambda: store.model_config(session, ref.id))

    def infer_context(self, request: InferContextIn) -> tuple[InferContextOut, float]:
        """The answer, and the seconds spent encoding."""
        ref, model = self._lookup(request.model, request.domain)
        start = time.perf_counter()
        z_e = _embed_context(model, request.context, "context")
        compute_s = time.perf_counter() - start
        return InferContextOut(
            model=ref.id, z_e=z_e.tolist(), nearest=_nearest(model, z_e)
        ), compute_s

    def adapt(self, request: AdaptIn) -> tuple[AdaptOut, float]:
        """Adapt z_pi, record the Adaptation row (committed before this returns); the
        answer, and the seconds spent adapting."""
        ref, model = self._lookup(request.model, request.domain)
        homes = self._homes(model) if _acts(model, request, "nearest") else None
        rollouts = self._rollouts(ref, model, request) if _acts(model, request, "rollout") else None
        result, compute_s, row = _adapted(ref, model, request, homes, rollouts)
        with self.sessions() as session:
            adaptation_id = store.insert_adaptation(session, row)
        candidates = row.candidates
        z_e_list = row.z_e
        answer = AdaptOut(
            adaptation=adaptation_id,
            model=ref.id,
            method=result["method"],
            z_e=z_e_list,
            z_pi=result["z_pi"],
            predicted_value=result["predicted_value"],
            predicted_std=result["predicted_std"],
            step=result["step"],
            candidates=[Candidate(**c) for c in candidates],
            policies=result["policies"],
            ranked=result["ranked"],
            gain_confident=result["gain_confident"],
            mixture=result.get("mixture"),
            nearest_variant=result.get("nearest_variant"),
            rollout_returns=result.get("rollout_returns"),
            incumbent=result.get("incumbent"),
        )
        return answer, compute_s

    def _homes(self, model: TrainedModel) -> dict[int, int]:
        """The model's train variants that have their own collector among its policies
        (variant -> policy id): what act "nearest" chooses from."""
        with self.sessions() as session:
            homes = store.collector_homes(session, model.policy_ids)
        trained = set(model.variant_ids)
        homes = {variant: policy for variant, policy in homes.items() if variant in trained}
        if not homes:
            raise Conflict(
                "act: 'nearest' needs a train variant of the model with its own collector "
                "among the model's policies; this model has none"
            )
        return homes

    def _rollouts(self, ref: ModelRef, model: TrainedModel, request: AdaptIn) -> Rollouts:
        """What act "rollout" needs: the probe's context, the collectors' own policies,
        the start states, the domain's episode length and rules."""
        from server.learning.inference import Rollouts

        if model.world_model is None:
            raise Conflict(
                f"act: 'rollout' needs a world model (pandr-cm); model {ref.id} "
                f"({model.algorithm}) has none"
            )
        if request.context is None:
            raise Invalid(
                "context: act 'rollout' needs the probe's context (give it instead of z_e)"
            )
        obs, act, next_obs = _context_arrays(model, request.context, "context")
        return Rollouts(
            context=np.concatenate([obs, act, next_obs - obs], axis=1),
            actors=self._actors(ref, model),
            starts=_matrix(request.initial_states, "initial_states", model.spec.obs_dim),
            horizon=get_domain(ref.domain).episode_length,
            rules=RULES.get(ref.domain),
        )

    def _actors(self, ref: ModelRef, model: TrainedModel) -> dict[int, Actor]:
        """The model's collectors' own policies (policy id -> act), loaded once per model."""
        key = (ref.id, ref.weights_sha256)
        with self._actors_lock:
            if key in self._actor_cache:
                return self._actor_cache[key]
        with self.sessions() as session:
            files = store.policy_files(session, model.policy_ids)
        actors: dict[int, Actor] = {
            policy: actor_from_safetensors(weights, architecture).act
            for policy, (architecture, weights) in files.items()
        }
        with self._actors_lock:
            self._actor_cache[key] = actors
            while len(self._actor_cache) > self.cache.capacity:
                self._actor_cache.pop(next(iter(self._actor_cache)))
        return actors

    def infer_context_json(self, request: InferContextIn) -> Served:
        """infer_context answered as JSON bytes."""
        return _served(self.infer_context, request)

    def adapt_json(self, request: AdaptIn) -> Served:
        """adapt answered as JSON bytes."""
        return _served(self.adapt, request)

    def decoder_file(self, model_id: int) -> bytes:
        """The policy decoder as safetensors, its JSON config in the header metadata."""
        from server.learning.checkpoint import decoder_to_safetensors

        _, model = self._lookup(model_id, None)
        return _with_config(*decoder_to_safetensors(model), DECODER_CONFIG_KEY)

    def value_file(self, model_id: int) -> bytes:
        """The neural value (every head) as safetensors, its JSON config in the header
        metadata; a model with a quadratic value (pdvf) is a 409."""
        from server.learning.checkpoint import value_to_safetensors

        ref, model = self._lookup(model_id, None)
        try:
            blob, config = value_to_safetensors(model)
        except ValueError as error:
            raise Conflict(
                f"model: model {ref.id} ({model.algorithm}) has no value file: {error}"
            ) from None
        return _with_config(blob, config, VALUE_CONFIG_KEY)


def _acts(model: TrainedModel, request: AdaptIn, act: str) -> bool:
    """Whether a conservative model acts `act` ("nearest", "rollout"), asked for or its
    config's."""
    return model.algorithm_spec.conservative and (request.act or model.config.adapt_act) == act


def _adapted(
    ref: ModelRef,
    model: TrainedModel,
    request: AdaptIn,
    homes: dict[int, int] | None,
    rollouts: Rollouts | None = None,
) -> tuple[dict[str, Any], float, NewAdaptation]:
    """The adaptation's result, the seconds it took, and its row to write."""
    from server.learning import inference

    z_e = _resolve_z_e(model, request)
    states = _matrix(request.initial_states, "initial_states", model.spec.obs_dim)
    _check_incumbent(model, request.incumbent)
    start = time.perf_counter()
    result = inference.adapt(
        model,
        z_e,
        states,
        steps=request.steps,
        lr=request.lr,
        starts=request.starts,
        init=request.init,
        record_every=request.record_every,
        seed=request.seed,
        kappa=request.kappa,
        radius=request.radius,
        act=request.act,
        pool=request.pool,
        mixture_embedding=request.mixture_embedding,
        incumbent=request.incumbent,
        homes=homes,
        rollouts=rollouts,
    )
    compute_s = time.perf_counter() - start
    candidates = [
        {
            "step": c["step"],
            "z_pi": c["z_pi"],
            "predicted_value": c["predicted_value"],
            "predicted_std": c["predicted_std"],
            **({"mixture": c["mixture"]} if "mixture" in c else {}),
        }
        for c in result["candidates"]
    ]
    row = NewAdaptation(
        model_id=ref.id,
        request=request.model_dump(exclude={"context", "initial_states"}),
        z_e=z_e.tolist(),
        z_pi=result["z_pi"],
        predicted_value=result["predicted_value"],
        candidates=candidates,
        created=utc_now(),
    )
    return result, compute_s, row


def _with_config(blob: bytes, config: dict[str, Any], key: str) -> bytes:
    """The safetensors file `blob` with `config` as JSON under `key` in its header metadata."""
    return safetensors.numpy.save(safetensors.numpy.load(blob), metadata={key: json.dumps(config)})


def _matrix(rows: list[list[float]], field: str, columns: int) -> np.ndarray:
    widths = {len(r) for r in rows}
    if widths != {columns}:
        bad = next(i for i, r in enumerate(rows) if len(r) != columns)
        raise Invalid(f"{field}[{bad}]: expected {columns} numbers, got {len(rows[bad])}")
    return np.asarray(rows, dtype=np.float32)


def _context_arrays(model: TrainedModel, context: Context, field: str) -> tuple[np.ndarray, ...]:
    spec = model.spec
    steps = len(context.actions)
    for name in ("observations", "rewards", "next_observations"):
        if len(getattr(context, name)) != steps:
            raise Invalid(
                f"{field}.{name}: has {len(getattr(context, name))} rows but "
                f"actions has {steps}; every field needs one row per transition"
            )
    return (
        _matrix(context.observations, f"{field}.observations", spec.obs_dim),
        _matrix(context.actions, f"{field}.actions", spec.act_dim),
        _matrix(context.next_observations, f"{field}.next_observations", spec.obs_dim),
    )


def _embed_context(model: TrainedModel, context: Context, field: str) -> np.ndarray:
    from server.learning import inference

    obs, act, next_obs = _context_arrays(model, context, field)
    return inference.encode_context(model, obs, act, next_obs)


def _nearest(model: TrainedModel, z_e: np.ndarray) -> list[NearestVariant]:
    from server.learning import inference

    distances = inference.variant_distances(model, z_e)
    order = np.argsort(distances, kind="stable")[:NEAREST]
    return [
        NearestVariant(variant=model.variant_ids[i], distance=float(distances[i])) for i in order
    ]


def _check_incumbent(model: TrainedModel, policy: int | None) -> None:
    from server.learning import inference

    if policy is None:
        return
    try:
        inference.policy_index(model, policy)
    except ValueError as error:
        raise Invalid(str(error)) from None


def _resolve_z_e(model: TrainedModel, request: AdaptIn) -> np.ndarray:
    z_e, context = request.z_e, request.context
    if context is not None and z_e is None:
        return _embed_context(model, context, "context")
    if z_e is None or context is not None:
        raise Invalid("z_e: give exactly one of z_e and context")
    if len(z_e) != model.spec.env_dim:
        raise Invalid(f"z_e: expected {model.spec.env_dim} numbers, got {len(z_e)}")
    return np.asarray(z_e, dtype=np.float32)
