"""Request and response bodies of the training API (jobs, models), shared by both sides."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from shared.choices import ALGORITHMS, TRAIN_PRESETS
from shared.schemas import DATASET_NAME_PATTERN, DomainName, Int64, JsonObject, stated

JobState = Literal["queued", "running", "succeeded", "failed", "cancelled", "interrupted"]
# The server checks these names against its tables (`unknown algorithm`, `unknown preset`).
AlgorithmName = Annotated[str, stated(enum=list(ALGORITHMS))]
PresetName = Annotated[str, stated(enum=list(TRAIN_PRESETS))]


class JobIn(BaseModel):
    model_config = ConfigDict(extra="forbid")

    dataset: str = Field(pattern=DATASET_NAME_PATTERN)
    algorithm: AlgorithmName
    seed: int = Field(default=0, ge=0, le=2**31 - 1)
    preset: PresetName = "bench"
    config: JsonObject = Field(
        default_factory=dict, description="overrides of the preset's training config"
    )


class LossPoint(BaseModel):
    """One progress report of a training stage: its step and the losses at that step."""

    step: int
    losses: dict[str, float]


HISTORY_POINTS = 200
"""At most this many LossPoints per stage in JobOut.history (server.worker.LossHistory)."""


class JobOut(BaseModel):
    id: int
    state: JobState
    dataset: str
    algorithm: str
    seed: int
    preset: str
    config: dict[str, Any]
    progress: dict[str, Any]
    losses: dict[str, Any]
    history: dict[str, list[LossPoint]] | None = Field(
        default=None,
        description="the loss curves: per stage, up to 200 points "
        "{step, losses} in step order, evenly thinned as training goes on (one every "
        "progress_every steps until then); the stage's latest report is last. Null in "
        "the list (GET /jobs)",
    )
    model: int | None
    error: str | None
    created: datetime
    started: datetime | None
    finished: datetime | None


class ModelOut(BaseModel):
    id: int
    domain: str
    dataset: str
    algorithm: str
    seed: int
    job: int | None
    config: dict[str, Any]
    metrics: dict[str, Any]
    weights_sha256: str
    created: datetime


# Adaptation: probe context -> z_e; z_e -> adapted z_pi

MAX_CONTEXT_STEPS = 1000
MAX_INITIAL_STATES = 64
MAX_ADAPT_STEPS = 1000
MAX_ADAPT_STARTS = 256


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class Context(_Strict):
    """K transitions of a probe: s_t, a_t, r_t, s_{t+1} (1 <= K <= MAX_CONTEXT_STEPS)."""

    observations: list[list[float]] = Field(min_length=1, max_length=MAX_CONTEXT_STEPS)
    actions: list[list[float]] = Field(min_length=1, max_length=MAX_CONTEXT_STEPS)
    rewards: list[float] = Field(min_length=1, max_length=MAX_CONTEXT_STEPS)
    next_observations: list[list[float]] = Field(min_length=1, max_length=MAX_CONTEXT_STEPS)


class InferContextIn(_Strict):
    model: Int64
    domain: DomainName | None = Field(
        default=None, description="if given, must be the model's domain"
    )
    context: Context


class NearestVariant(BaseModel):
    variant: int
    distance: float


class InferContextOut(BaseModel):
    model: int
    z_e: list[float]
    nearest: list[NearestVariant]


class AdaptIn(_Strict):
    model: Int64
    domain: DomainName | None = Field(
        default=None, description="if given, must be the model's domain"
    )
    z_e: list[float] | None = Field(default=None, description="the env embedding, or give context")
    context: Context | None = None
    initial_states: list[list[float]] = Field(min_length=1, max_length=MAX_INITIAL_STATES)
    steps: int | None = Field(
        default=None,
        ge=0,
        le=MAX_ADAPT_STEPS,
        description="GA steps; default: the model's (adapt_steps)",
    )
    lr: float | None = Field(default=None, gt=0, le=1e4)
    starts: int | None = Field(default=None, ge=1, le=MAX_ADAPT_STARTS)
    init: Literal["random", "policies"] = Field(
        default="policies",
        description="GA starts: the training collectors' embeddings "
        "(measured best, docs/results.md) or random draws around them",
    )
    record_every: int | None = Field(default=None, ge=1, le=MAX_ADAPT_STEPS)
    seed: int = Field(default=0, ge=0, le=2**31 - 1)
    kappa: float | None = Field(
        default=None,
        ge=0,
        le=100,
        description="conservative models: weight of the ensemble's std; default: the model's",
    )
    radius: float | None = Field(
        default=None,
        ge=0,
        le=100,
        description="conservative models: trust radius; default: the model's",
    )
    act: Literal["decoded", "mixture", "nearest", "rollout"] | None = Field(
        default=None,
        description="conservative models: where the ascent runs: 'decoded' (z_pi, for the "
        "decoder) or 'mixture' (weights of the pool V-ranked collectors); or 'nearest': no "
        "ascent, the own collector of the train variant whose z_e centroid is nearest "
        "z_e; or 'rollout' (pandr-cm, give context, not z_e): the collector whose "
        "rollouts in the world model of the context's variant predict the highest return; "
        "default: the model's adapt_act ('mixture', 'nearest' or 'rollout' if it is, else "
        "'decoded')",
    )
    pool: int | None = Field(
        default=None,
        ge=1,
        le=MAX_ADAPT_STARTS,
        description="act 'mixture': how many V-ranked collectors; default: the model's",
    )
    mixture_embedding: Literal["interpolated", "encoded"] | None = Field(
        default=None,
        description="act 'mixture': where a mixture's embedding is taken: 'interpolated' "
        "(the weighted mean of the members' embeddings) or 'encoded' (the policy encoder's "
        "embedding of the mixed actions at the members' training states); default: the "
        "model's adapt_mixture_embedding",
    )
    incumbent: Int64 | None = Field(
        default=None,
        description="a policy of the model's data that the client acts with now (its probe "
        "collector): the answer says whether switching is predicted to beat it with "
        "confidence (`incumbent.confident`)",
    )


class Mixture(BaseModel):
    """A policy that acts with the weighted mean of collectors' own actions."""

    policies: list[int]
    weights: list[float] = Field(description="one per policy, summing to 1")


class Candidate(BaseModel):
    step: int
    z_pi: list[float]
    predicted_value: float
    predicted_std: float = 0.0
    mixture: Mixture | None = Field(
        default=None, description="act 'mixture', 'nearest' or 'rollout' only"
    )


class PolicyScore(BaseModel):
    """A training collector's embedding as the value scores it for this z_e."""

    policy: int
    z_pi: list[float] = Field(
        description="the collector's embedding: the model's mean z_pi "
        "of its data (its policy centroid)"
    )
    predicted_value: float
    predicted_std: float


class IncumbentScore(PolicyScore):
    """The incumbent rule: the policy a client would switch to (z_pi where gain_confident,
    else the V-ranked collector) against the incumbent, paired per value head."""

    gain: float = Field(description="the heads' mean of V(switch to) - V(incumbent), return units")
    gain_std: float = Field(description="the heads' spread of that difference (0 for one head)")
    kappa: float = Field(description="the model's adapt_incumbent_kappa (0 for one head)")
    confident: bool = Field(
        description="gain - kappa * gain_std > 0; if not, keep acting with the incumbent"
    )


class RolloutReturn(BaseModel):
    """A collector's return as the world model predicts it (act 'rollout')."""

    policy: int
    predicted_return: float


class AdaptOut(BaseModel):
    adaptation: int
    model: int
    method: Literal["gradient_ascent", "closed_form", "nearest", "rollout"]
    z_e: list[float]
    z_pi: list[float]
    predicted_value: float
    predicted_std: float = Field(
        description="the value ensemble's spread at z_pi (0 for one value head)"
    )
    step: int
    candidates: list[Candidate]
    policies: list[PolicyScore] = Field(description="every training collector scored")
    ranked: PolicyScore | None = Field(
        description="the V-ranked collector: the best of policies by predicted value"
    )
    gain_confident: bool = Field(
        description="z_pi's lower bound beats the V-ranked "
        "collector's predicted value; if not, act with that "
        "collector's own policy (methods 'nearest' and 'rollout' do not ask V: always true)"
    )
    mixture: Mixture | None = Field(
        default=None,
        description="act 'mixture': the collectors and weights to act with; methods "
        "'nearest' and 'rollout': the collector chosen, weight 1",
    )
    nearest_variant: int | None = Field(
        default=None, description="method 'nearest': the train variant whose collector it is"
    )
    rollout_returns: list[RolloutReturn] | None = Field(
        default=None, description="method 'rollout': every collector's predicted return"
    )
    incumbent: IncumbentScore | None = Field(
        default=None, description="where the request named an incumbent: the incumbent rule"
    )


class OutcomeIn(_Strict):
    returns: list[float] = Field(min_length=1, max_length=10_000)
    selection: Literal["predicted", "online"] = "predicted"


class AdaptationOut(BaseModel):
    id: int
    model: int
    z_e: list[float]
    z_pi: list[float]
    predicted_value: float
    candidates: list[Candidate]
    returns: list[float] | None
    selection: str | None
    return_mean: float | None
    created: datetime
    outcome_recorded: datetime | None
