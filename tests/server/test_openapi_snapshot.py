"""The OpenAPI document is the committed snapshot (tests/server/openapi.snapshot.json).

It guards against changing the API by accident (a refactoring, a moved module, a renamed
model): any difference fails with the JSON paths that differ. A deliberate change to the
API regenerates the snapshot, and the diff of the JSON file goes in the same commit:

    PANDR_UPDATE_OPENAPI_SNAPSHOT=1 .venv/bin/pytest -q tests/server/test_openapi_snapshot.py

Two documents are kept: the open server (no `PANDR_TOKEN`) and one with a token, whose
operations declare the bearer scheme and a 401 answer (server/auth.py).
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from server.app import create_app
from server.settings import Settings

SNAPSHOT = Path(__file__).with_name("openapi.snapshot.json")
UPDATE_VARIABLE = "PANDR_UPDATE_OPENAPI_SNAPSHOT"
VARIANTS: dict[str, dict[str, Any]] = {"open": {}, "token": {"token": "t"}}
SHOWN = 20


def current_documents(data_dir: Path) -> dict[str, Any]:
    """Each variant's OpenAPI document, as JSON would read it back."""
    documents = {}
    for name, settings in VARIANTS.items():
        app = create_app(Settings(data_dir=data_dir / name, run_jobs=False, **settings))
        documents[name] = json.loads(json.dumps(app.openapi()))
    return documents


def differences(expected: Any, actual: Any, path: str = "") -> Iterator[str]:
    """The JSON paths (`/paths/~1adapt/post/...`) where the two documents differ."""
    if isinstance(expected, dict) and isinstance(actual, dict):
        for key in sorted(expected.keys() | actual.keys()):
            child = f"{path}/{str(key).replace('~', '~0').replace('/', '~1')}"
            if key not in actual:
                yield f"{child}: removed"
            elif key not in expected:
                yield f"{child}: added"
            else:
                yield from differences(expected[key], actual[key], child)
    elif isinstance(expected, list) and isinstance(actual, list) and len(expected) == len(actual):
        for index, (left, right) in enumerate(zip(expected, actual, strict=True)):
            yield from differences(left, right, f"{path}/{index}")
    elif expected != actual:
        yield f"{path or '/'}: {json.dumps(expected)[:80]} -> {json.dumps(actual)[:80]}"


def test_the_openapi_document_is_the_snapshot(tmp_path: Path) -> None:
    documents = current_documents(tmp_path)
    if os.environ.get(UPDATE_VARIABLE) == "1":
        SNAPSHOT.write_text(json.dumps(documents, indent=2, sort_keys=True) + "\n")
        pytest.skip(f"{UPDATE_VARIABLE}=1: wrote {SNAPSHOT.name}; commit it with the change")
    assert SNAPSHOT.is_file(), f"no {SNAPSHOT.name}: write it with {UPDATE_VARIABLE}=1"
    found = list(differences(json.loads(SNAPSHOT.read_text()), documents))
    assert not found, (
        f"the OpenAPI document differs from tests/server/{SNAPSHOT.name} at {len(found)} "
        "place(s):\n  "
        + "\n  ".join(found[:SHOWN])
        + ("\n  ..." if len(found) > SHOWN else "")
        + f"\nIf the API change is deliberate, regenerate it with {UPDATE_VARIABLE}=1 "
        "(tests/server/test_openapi_snapshot.py) and commit the JSON with the change."
    )


def test_the_comparison_names_the_paths_that_differ() -> None:
    before = {"paths": {"/adapt": {"post": {"summary": "Adapt", "tags": ["a"]}}}}
    after = {"paths": {"/adapt": {"post": {"summary": "Adapt z", "x": 1}}}}
    assert list(differences(before, after)) == [
        '/paths/~1adapt/post/summary: "Adapt" -> "Adapt z"',
        "/paths/~1adapt/post/tags: removed",
        "/paths/~1adapt/post/x: added",
    ]
