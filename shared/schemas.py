"""Request and response bodies of the store API, shared by the server and the client.

The server validates requests and documents responses with these models; the client
parses responses into them. Field names are the wire names (docs/api.md), except
`return_`, which is `"return"` on the wire.
"""

from __future__ import annotations

import math
from datetime import datetime
from typing import Annotated, Any

from pydantic import AfterValidator, BaseModel, ConfigDict, Field

DATASET_NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$"
MAX_JSON_DEPTH = 32
"""Objects and lists nested in one free-form JSON field (architecture, stats, config)."""


def _check_plain_json(value: Any, depth: int = 0) -> None:
    if isinstance(value, float) and not math.isfinite(value):
        raise ValueError("NaN or infinity is not allowed")
    if not isinstance(value, dict | list):
        return
    if depth + 1 > MAX_JSON_DEPTH:
        raise ValueError(f"nested deeper than {MAX_JSON_DEPTH} levels")
    for child in value.values() if isinstance(value, dict) else value:
        _check_plain_json(child, depth + 1)


def _plain_json(value: dict[str, Any]) -> dict[str, Any]:
    _check_plain_json(value)
    return value


JsonObject = Annotated[dict[str, Any], AfterValidator(_plain_json)]
"""A free-form JSON object that stores and serves back as it came: finite numbers only,
nested at most MAX_JSON_DEPTH levels (a deeper one could be stored but not answered)."""


class _Request(BaseModel):
    model_config = ConfigDict(extra="forbid")


class _Response(BaseModel):
    model_config = ConfigDict(populate_by_name=True)


class DatasetIn(_Request):
    name: str = Field(pattern=DATASET_NAME_PATTERN, description="letters, digits, . _ -")
    domain: str
    description: str | None = Field(default=None, max_length=10_000)


class DatasetOut(_Response):
    id: int
    name: str
    domain: str
    description: str | None
    created: datetime
    episodes: int
    transitions: int


class EpisodeIn(_Request):
    """EPISODE: T steps, so T+1 observations and T actions and rewards."""

    variant: int | None = None
    params: dict[str, float] = Field(default_factory=dict)
    policy: int | None = None
    seed: int | None = None
    observations: list[list[float]]
    actions: list[list[float]]
    rewards: list[float]
    terminated: bool = False
    truncated: bool = False


class EpisodeBatchIn(_Request):
    episodes: list[EpisodeIn]


class EpisodeIds(_Response):
    ids: list[int]


class EpisodeMeta(_Response):
    id: int
    dataset: str
    variant: int | None
    params: dict[str, float]
    policy: int | None
    seed: int | None
    length: int
    return_: float = Field(alias="return")
    terminated: bool
    truncated: bool
    created: datetime


class EpisodePage(_Response):
    total: int
    limit: int
    offset: int
    episodes: list[EpisodeMeta]


class EpisodeOut(_Response):
    """EPISODE as served by `GET /episodes/{id}` (JSON), with its id and derived fields."""

    id: int
    dataset: str
    variant: int | None
    params: dict[str, float]
    policy: int | None
    seed: int | None
    length: int
    return_: float = Field(alias="return")
    observations: list[list[float]]
    actions: list[list[float]]
    rewards: list[float]
    terminated: bool
    truncated: bool


class PairSummary(_Response):
    variant: int | None
    policy: int | None
    episodes: int
    return_mean: float
    return_std: float = Field(description="population standard deviation (ddof=0)")


class DatasetSummary(_Response):
    dataset: str
    episodes: int
    transitions: int
    pairs: list[PairSummary]


class PolicyIn(_Request):
    domain: str
    variant: int | None = Field(default=None, description="the variant it was trained on")
    name: str | None = Field(default=None, max_length=200)
    architecture: JsonObject
    stats: JsonObject = Field(default_factory=dict, description="training statistics")
    weights: str = Field(description="the safetensors file, base64-encoded (RFC 4648)")


class PolicyCreated(_Response):
    id: int


class PolicyOut(_Response):
    id: int
    domain: str
    variant: int | None
    name: str | None
    architecture: dict[str, Any]
    stats: dict[str, Any]
    weights_bytes: int
    weights_sha256: str
    created: datetime


class Health(_Response):
    status: str


class Ready(_Response):
    status: str
    schema_revision: str | None
    head_revision: str
