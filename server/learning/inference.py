"""What the server's inference endpoints call on a trained model: encode a probe context,
adapt z_pi (Eq. 8 or the closed form), predict values, decode actions."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from server.learning.adaptation import (
    gradient_ascent,
    initial_embeddings,
    quadratic_optimum,
    value_objective,
)
from server.learning.encoders import SetEncoder
from server.learning.model import TrainedModel
from server.learning.value import QuadraticValue


def _tensor(array: Any, name: str, columns: int) -> torch.Tensor:
    tensor = torch.as_tensor(np.asarray(array, dtype=np.float32))
    if tensor.ndim != 2 or tensor.shape[1] != columns:
        raise ValueError(
            f"inference: {name} must have shape (T, {columns}), got {tuple(tensor.shape)}"
        )
    return tensor


@torch.no_grad()
def _encode_chunks(
    encoder: SetEncoder, features: torch.Tensor, chunk: int, renormalise: bool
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
    return (F.normalize(mean, dim=0) if renormalise else mean).numpy()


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
        model.env_encoder, features, model.config.segment_length, spec.normalize_env
    )


def encode_behaviour(model: TrainedModel, obs: Any, act: Any) -> np.ndarray:
    """z_pi (policy_dim,) of a behaviour of T pairs (s, a)."""
    spec = model.spec
    s, a = _tensor(obs, "obs", spec.obs_dim), _tensor(act, "act", spec.act_dim)
    if s.shape[0] != a.shape[0]:
        raise ValueError("inference: obs and act must have the same number of rows")
    features = torch.cat([s, a], dim=-1)
    return _encode_chunks(
        model.policy_encoder, features, model.config.segment_length, spec.normalize_policy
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
    return model.policy_decoder(s, z).numpy()


def adapt(
    model: TrainedModel,
    z_e: Any,
    initial_states: Any,
    steps: int | None = None,
    lr: float | None = None,
    starts: int | None = None,
    init: str = "random",
    record_every: int | None = None,
    seed: int = 0,
    given: Any = None,
) -> dict[str, Any]:
    """Optimise z_pi for the env embedding z_e from the given initial states.

    Neural models: batched gradient ascent (Eq. 8) from `starts` points (init "random",
    "policies" or "given"); at step 0, every `record_every` steps and at the last, the
    start with the highest predicted value at that step becomes a candidate; the answer
    is the best iterate over all steps and starts. Quadratic models: the closed form
    (+u1, -u1), whatever the other arguments.
    Returns {"method", "z_pi", "predicted_value", "step", "candidates": [{"step", "start",
    "z_pi", "predicted_value"}]}; predicted values are in return units (mean over states).
    """
    config = model.config
    states = _tensor(initial_states, "initial_states", model.spec.obs_dim)
    env = torch.as_tensor(np.asarray(z_e, dtype=np.float32)).view(1, -1)
    if isinstance(model.value, QuadraticValue):
        return _closed_form(model, states, env)
    steps = config.adapt_steps if steps is None else steps
    lr = config.adapt_lr if lr is None else lr
    starts = config.adapt_starts if starts is None else starts
    record_every = config.adapt_record_every if record_every is None else record_every
    generator = torch.Generator().manual_seed(seed)
    given_tensor = None if given is None else torch.as_tensor(np.asarray(given, np.float32))
    z_init = initial_embeddings(init, starts, generator, model.policy_centroids, given_tensor)
    trace = gradient_ascent(value_objective(model.value, states, env), z_init, steps, lr)
    values = model.normaliser.denormalise(trace.values)
    recorded = sorted({*range(0, steps + 1, max(record_every, 1)), steps})
    candidates = [_candidate(trace.iterates, values, step) for step in recorded]
    best_step, best_start = trace.best()
    return {
        "method": "gradient_ascent",
        "z_pi": trace.iterates[best_step, best_start].tolist(),
        "predicted_value": float(values[best_step, best_start]),
        "step": best_step,
        "candidates": candidates,
    }


def _candidate(iterates: torch.Tensor, values: torch.Tensor, step: int) -> dict[str, Any]:
    start = int(torch.argmax(values[step]))
    return {
        "step": step,
        "start": start,
        "z_pi": iterates[step, start].tolist(),
        "predicted_value": float(values[step, start]),
    }


def _closed_form(model: TrainedModel, states: torch.Tensor, env: torch.Tensor) -> dict[str, Any]:
    candidates, values = quadratic_optimum(model.value, states, env)
    returns = model.normaliser.denormalise(values)
    listed = [
        {
            "step": 0,
            "start": i,
            "z_pi": candidates[i].tolist(),
            "predicted_value": float(returns[i]),
        }
        for i in range(candidates.shape[0])
    ]
    return {
        "method": "closed_form",
        "z_pi": listed[0]["z_pi"],
        "predicted_value": listed[0]["predicted_value"],
        "step": 0,
        "candidates": listed,
    }
