"""The OpenAPI document as tools read it: every reference resolves, and the rules the
server checks after its models (the store, the codec) are the ones the schema states."""

from __future__ import annotations

import base64
import binascii
import re
from collections.abc import Iterator
from typing import Any

import pytest
from fastapi.testclient import TestClient
from hypothesis import given, settings
from hypothesis import strategies as st

from server.app import create_app
from server.settings import Settings
from server.store.queries import has_nul
from shared.schemas import BASE64_PATTERN, INT64_MAX, NO_NUL_PATTERN


@pytest.fixture(scope="module")
def schema(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    data_dir = tmp_path_factory.mktemp("openapi")
    return create_app(Settings(data_dir=data_dir, token="t")).openapi()


def nodes(node: Any) -> Iterator[dict[str, Any]]:
    """Every object in a JSON document, depth first."""
    if isinstance(node, dict):
        yield node
        children = node.values()
    elif isinstance(node, list):
        children = node
    else:
        return
    for child in children:
        yield from nodes(child)


def resolve(document: dict[str, Any], ref: str) -> Any:
    """A local reference (`#/a/b~1c`) in `document`; KeyError or IndexError if it is not there."""
    assert ref.startswith("#/"), f"not a local reference: {ref}"
    target: Any = document
    for token in ref[2:].split("/"):
        token = token.replace("~1", "/").replace("~0", "~")
        target = target[int(token)] if isinstance(target, list) else target[token]
    return target


def test_every_reference_resolves_in_the_document(schema: dict[str, Any]) -> None:
    refs = [node["$ref"] for node in nodes(schema) if "$ref" in node]
    assert refs, "the schema has no references: the walk is broken"
    unresolved = []
    for ref in refs:
        try:
            resolve(schema, ref)
        except (KeyError, IndexError):
            unresolved.append(ref)
    assert unresolved == []
    assert not any("$defs" in node for node in nodes(schema["paths"]))


def test_the_episode_body_refers_to_its_episode_schema(schema: dict[str, Any]) -> None:
    body = schema["paths"]["/datasets/{name}/episodes"]["post"]["requestBody"]
    episodes = body["content"]["application/json"]["schema"]["properties"]["episodes"]
    assert resolve(schema, episodes["items"]["$ref"])["title"] == "EpisodeIn"


def ecma_matches(pattern: str, text: str) -> bool:
    """JSON Schema's (ECMA-262) `$` ends the text; Python's also matches before a last newline."""
    return re.search(pattern.removesuffix("$") + r"\Z", text) is not None


def decodes(text: str) -> bool:
    """What the store accepts as weights (server/store/queries.py, `_decode_weights`)."""
    try:
        base64.b64decode(text, validate=True)
    except (binascii.Error, ValueError):
        return False
    return True


@settings(max_examples=400, deadline=None)
@given(st.text(alphabet="AZaz09+/=\n -_", max_size=13))
def test_the_base64_pattern_is_what_the_store_decodes(text: str) -> None:
    assert ecma_matches(BASE64_PATTERN, text) == decodes(text)


@settings(max_examples=100, deadline=None)
@given(st.from_regex(BASE64_PATTERN, fullmatch=True))
def test_text_the_base64_pattern_generates_decodes(text: str) -> None:
    assert decodes(text)


@settings(max_examples=100, deadline=None)
@given(st.text(alphabet=st.sampled_from("a\x00\n\u00e9")))
def test_the_text_pattern_refuses_what_the_store_refuses(text: str) -> None:
    assert ecma_matches(NO_NUL_PATTERN, text) == (not has_nul(text))


@pytest.mark.parametrize(
    "path",
    ["/episodes/{}", "/policies/{}", "/jobs/{}", "/models/{}", "/datasets/d/episodes?variant={}"],
)
def test_integers_past_64_bits_are_refused_as_the_schema_says(api: TestClient, path: str) -> None:
    assert api.get(path.format(INT64_MAX + 1)).status_code == 422
    assert api.get(path.format(INT64_MAX)).status_code == 404


def test_a_model_id_past_64_bits_is_refused_in_a_body(api: TestClient) -> None:
    body = {"model": INT64_MAX + 1, "context": {}}
    response = api.post("/infer-context", json=body)
    assert response.status_code == 422
    assert response.json()["detail"].startswith("model: ")
