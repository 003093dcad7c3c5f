"""Request and response bodies of the store API, shared by the server and the client.

The server validates requests and documents responses with these models; the client
parses responses into them. Field names are the wire names (docs/api.md), except
`return_`, which is `"return"` on the wire.
"""

from __future__ import annotations

import math
from datetime import datetime
from typing import Annotated, Any

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, WithJsonSchema

from shared.choices import DOMAINS

DATASET_NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$"
NO_NUL_PATTERN = r"^[^\x00]*$"
"""Free text the store keeps: no NUL character (Postgres text cannot hold one)."""
_B64 = "[A-Za-z0-9+/]"
BASE64_PATTERN = rf"^(?:(?:{_B64}{{4}})*(?:{_B64}{{2}}==|{_B64}{{3}}=)|(?:{_B64}{{4}})+={{0,2}})?$"
"""What `base64.b64decode(..., validate=True)` accepts: RFC 4648 base64, padded, and up to
two surplus `=` after a whole group (tests/server/api/test_openapi_schema.py holds the
two equal)."""
INT64_MIN, INT64_MAX = -(2**63), 2**63 - 1
"""The stores' integer range: ids, seeds and variants are 64-bit integers."""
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


def stated(**keywords: Any) -> Any:
    """JSON Schema keywords for a rule the server checks after the model, with a message
    of its own (the store or the codec): the schema states it, the check stays there."""
    return Field(json_schema_extra=keywords)


# OpenAPI's `format: int64` states the range (FastAPI would write minimum and maximum as
# floats, and 2**63 - 1 is not one).
Int64 = Annotated[
    int,
    Field(ge=INT64_MIN, le=INT64_MAX),
    WithJsonSchema({"type": "integer", "format": "int64"}),
]
"""An integer the server looks up or stores: outside 64 bits is refused here (422)."""
CodecInt64 = Annotated[int, stated(format="int64")]
"""An episode's integer: the codec refuses one outside 64 bits (`does not fit in 64 bits`)."""
DomainName = Annotated[str, stated(enum=list(DOMAINS))]
"""A domain of the catalogue; the store refuses another (`unknown domain`)."""
PlainText = Annotated[str, stated(pattern=NO_NUL_PATTERN)]
"""Free text; the store refuses a NUL character in it."""
Base64Text = Annotated[str, stated(pattern=BASE64_PATTERN, contentEncoding="base64")]
"""Bytes as base64 text; the store refuses text that does not decode (`not valid base64`)."""

JsonObject = Annotated[dict[str, Any], AfterValidator(_plain_json)]
"""A free-form JSON object that stores and serves back as it came: finite numbers only,
nested at most MAX_JSON_DEPTH levels (a deeper one could be stored but not answered)."""


class _Request(BaseModel):
    model_config = ConfigDict(extra="forbid")


class _Response(BaseModel):
    model_config = ConfigDict(populate_by_name=True)


class DatasetIn(_Request):
    name: str = Field(pattern=DATASET_NAME_PATTERN, description="letters, digits, . _ -")
    domain: DomainName
    description: PlainText | None = Field(default=None, max_length=10_000)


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

    variant: CodecInt64 | None = None
    params: dict[str, float] = Field(default_factory=dict)
    policy: CodecInt64 | None = None
    seed: CodecInt64 | None = None
    # the codec checks these lengths (T >= 1), and each row's width against the domain
    observations: list[list[float]] = stated(minItems=2)
    actions: list[list[float]] = stated(minItems=1)
    rewards: list[float] = stated(minItems=1)
    terminated: bool = False
    truncated: bool = False


class EpisodeBatchIn(_Request):
    episodes: list[EpisodeIn] = stated(minItems=1)  # the codec refuses an empty batch


class EpisodeIds(_Response):
    ids: list[int]


class _EpisodeHead(_Response):
    # What both the metadata and the whole episode begin with.
    id: int
    dataset: str
    variant: int | None
    params: dict[str, float]
    policy: int | None
    seed: int | None
    length: int
    return_: float = Field(alias="return")


class EpisodeMeta(_EpisodeHead):
    terminated: bool
    truncated: bool
    created: datetime


class EpisodePage(_Response):
    total: int
    limit: int
    offset: int
    episodes: list[EpisodeMeta]


class EpisodeOut(_EpisodeHead):
    """EPISODE as served by `GET /episodes/{id}` (JSON), with its id and derived fields."""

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
    domain: DomainName
    variant: int | None = Field(default=None, description="the variant it was trained on")
    name: PlainText | None = Field(default=None, max_length=200)
    architecture: JsonObject
    stats: JsonObject = Field(default_factory=dict, description="training statistics")
    weights: Base64Text = Field(description="the safetensors file, base64-encoded (RFC 4648)")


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
