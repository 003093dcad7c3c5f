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
from server.store.checks import has_nul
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
    """What the store accepts as weights (server/store/policies.py, `_decode_weights`)."""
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


def operations(schema: dict[str, Any]) -> Iterator[tuple[str, dict[str, Any]]]:
    for path, methods in schema["paths"].items():
        for method, operation in methods.items():
            yield f"{method.upper()} {path}", operation


def links(schema: dict[str, Any]) -> Iterator[tuple[dict[str, Any], str, dict[str, Any]]]:
    """(source operation, status, link) for every link in the document."""
    for _label, operation in operations(schema):
        for status, answer in operation["responses"].items():
            for link in answer.get("links", {}).values():
                yield operation, status, link


def field_schema(document: dict[str, Any], schema: dict[str, Any], pointer: str) -> dict[str, Any]:
    """The schema of the value at JSON pointer `pointer` in an instance of `schema`; a
    free-form object (the domain catalogue's entries) holds any field, as its schema."""
    for token in pointer.strip("/").split("/"):
        if "$ref" in schema:
            schema = resolve(document, schema["$ref"])
        if token.isdigit():
            schema = schema["items"]
        elif "properties" in schema or schema.get("additionalProperties") is not True:
            schema = schema["properties"][token]
    return schema


def body_schema(operation: dict[str, Any], status: str) -> dict[str, Any]:
    content = operation["responses"][status]["content"]["application/json"]
    return content["schema"]


def test_the_document_has_links(schema: dict[str, Any]) -> None:
    assert len(list(links(schema))) >= 20


def test_each_link_names_an_operation_and_its_parameters(schema: dict[str, Any]) -> None:
    by_id = {operation["operationId"]: operation for _label, operation in operations(schema)}
    for source, status, link in links(schema):
        target = by_id[link["operationId"]]
        declared = {(p["in"], p["name"]) for p in target.get("parameters", [])}
        for parameter in link.get("parameters", {}):
            location, name = parameter.split(".")
            assert (location, name) in declared, (link["operationId"], parameter)
        if "requestBody" in link:
            ref = target["requestBody"]["content"]["application/json"]["schema"]["$ref"]
            assert link["requestBody"].keys() <= resolve(schema, ref)["properties"].keys()
        assert status.isdigit() and 200 <= int(status) < 300, (source["operationId"], status)


def expressions(link: dict[str, Any]) -> list[str]:
    return [*link.get("parameters", {}).values(), *link.get("requestBody", {}).values()]


def test_each_link_takes_values_its_source_has(schema: dict[str, Any]) -> None:
    for source, status, link in links(schema):
        source_path = {p["name"] for p in source.get("parameters", []) if p["in"] == "path"}
        for expression in expressions(link):
            if expression.startswith("$request.path."):
                assert expression.removeprefix("$request.path.") in source_path, expression
                continue
            prefix, pointer = expression.split("#")
            assert prefix == "$response.body", expression
            field_schema(schema, body_schema(source, status), pointer)  # KeyError if absent


def test_every_operation_with_a_path_parameter_is_a_links_target(schema: dict[str, Any]) -> None:
    targets = {link["operationId"] for _source, _status, link in links(schema)}
    needing = {
        operation["operationId"]
        for _label, operation in operations(schema)
        if any(p["in"] == "path" for p in operation.get("parameters", []))
    }
    assert needing - targets == set()
