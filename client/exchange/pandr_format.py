"""pandr's own format: the episodes as one batch of the wire format (shared/codec.py,
what `POST /datasets/{name}/episodes` takes) and a manifest beside it.

`root/episodes.safetensors` holds every episode, float64, with its metadata;
`root/manifest.json` holds `{"format": "pandr.dataset", "version": 1, "dataset",
"description", "domain", "policies": {"<id>": name}}`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from client.errors import UsageError
from client.exchange.transfer import Exported
from shared.codec import CodecError, decode_episodes, encode_episodes

FORMAT_NAME = "pandr.dataset"
FORMAT_VERSION = 1
MANIFEST = "manifest.json"
EPISODES = "episodes.safetensors"


def write(root: Path, exported: Exported) -> list[str]:
    """The two files under `root`; returns their names."""
    root.mkdir(parents=True)
    (root / EPISODES).write_bytes(encode_episodes(exported.episodes))
    manifest = {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "dataset": exported.name,
        "description": exported.description,
        "domain": exported.domain,
        "policies": {str(policy): name for policy, name in exported.policy_names.items()},
    }
    (root / MANIFEST).write_text(json.dumps(manifest, indent=2) + "\n")
    return [EPISODES, MANIFEST]


def read(path: Path) -> Exported:
    manifest = _manifest(path)
    try:
        episodes = decode_episodes((path / EPISODES).read_bytes())
    except (OSError, CodecError) as error:
        raise UsageError(f"PATH: {path / EPISODES}: {error}") from None
    policies = {int(policy): name for policy, name in manifest["policies"].items()}
    return Exported(
        manifest["domain"], episodes, policies, manifest["dataset"], manifest["description"]
    )


def _manifest(path: Path) -> dict[str, Any]:
    file = path / MANIFEST
    if not file.is_file():
        raise UsageError(f"PATH: {path} holds no {MANIFEST} of a pandr export")
    try:
        manifest = json.loads(file.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise UsageError(f"PATH: {file}: not valid JSON ({error})") from None
    if not isinstance(manifest, dict) or (manifest.get("format"), manifest.get("version")) != (
        FORMAT_NAME,
        FORMAT_VERSION,
    ):
        raise UsageError(f"PATH: {file}: not a {FORMAT_NAME} manifest of version {FORMAT_VERSION}")
    return manifest
