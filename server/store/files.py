"""The store's files beside the database: checkpoints, written atomically (temporary
file, fsync, rename, directory fsync) and read back verified against their recorded hash.

A model is one safetensors file (tensors plus its JSON config in the header metadata)
and a JSON sidecar with config and metrics. Nothing here unpickles anything.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any


def atomic_write(path: Path, data: bytes) -> None:
    """Write `data` to `path` so that readers see the old file or the new one, never a part."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


def _fsync_dir(directory: Path) -> None:
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def write_model_files(
    directory: Path, stem: str, weights: bytes, sidecar: dict[str, Any]
) -> tuple[str, str]:
    """Write `<stem>.safetensors` and `<stem>.json`; returns (weights file name, sha256)."""
    weights_name = f"{stem}.safetensors"
    atomic_write(directory / weights_name, weights)
    atomic_write(directory / f"{stem}.json", json.dumps(sidecar, indent=2).encode())
    return weights_name, sha256(weights)


def read_verified(directory: Path, name: str, expected_sha256: str) -> bytes:
    """The bytes of a checkpoint file, refusing a file whose hash is not the recorded one."""
    data = (directory / name).read_bytes()
    if sha256(data) != expected_sha256:
        raise OSError(f"checkpoint {name}: sha256 mismatch (file corrupted or replaced)")
    return data
