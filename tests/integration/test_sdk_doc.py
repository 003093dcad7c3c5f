"""docs/sdk.md runs as it stands: its python blocks, in order and in one namespace, against
the shared live server with the smoke models; the SDK's names come from client.sdk."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

import client.sdk

pytestmark = pytest.mark.slow

REPO_ROOT = Path(__file__).resolve().parents[2]
SDK_DOC = REPO_ROOT / "docs" / "sdk.md"
BLOCK = re.compile(r"^```python\n(.*?)^```", re.DOTALL | re.MULTILINE)
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def python_blocks(text: str) -> list[str]:
    return BLOCK.findall(text)


def test_the_doc_names_only_what_client_sdk_exports() -> None:
    text = SDK_DOC.read_text()
    imported = {
        name.strip()
        for line in re.findall(r"from client\.sdk import (.+)", text)
        for name in line.split(",")
    }
    table = {
        name
        for row in re.findall(r"^\| (`.+?) \|", text, re.MULTILINE)
        for name in re.findall(r"`(\w+)`", row)
    }
    assert imported and table
    assert imported | table <= set(client.sdk.__all__)
    for name in client.sdk.__all__:
        assert getattr(client.sdk, name) is not None


def test_the_sdk_doc_runs_against_a_live_server(
    live_server, smoke_models, tmp_path, monkeypatch
) -> None:
    monkeypatch.setenv("PANDR_SERVER", live_server.url)
    monkeypatch.setenv("PANDR_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.chdir(tmp_path)
    blocks = python_blocks(SDK_DOC.read_text())
    assert len(blocks) >= 6
    namespace: dict = {"__name__": "sdk_doc"}
    for number, code in enumerate(blocks, start=1):
        exec(compile(code, f"docs/sdk.md, python block {number}", "exec"), namespace)
    assert namespace["model"]["id"] >= smoke_models["pandr"]["model"]
    assert namespace["variant"] in client.sdk.get_domain("spaceship-charge").test_variants
    assert len(namespace["returns"]) == 5
    assert namespace["report"].model == namespace["model"]["id"]
    assert (tmp_path / "curves.png").read_bytes()[:8] == PNG_SIGNATURE
    assert any((tmp_path / "cache" / "decoders").rglob("*")), "the decoder was cached"
