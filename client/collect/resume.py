"""Finished collector trainings kept on the client's disk until they are uploaded.

`client collect` uploads collectors only once all of them are trained and gated (the gate
compares each with the others), so a run stopped before that point used to lose every
PPO run it had finished. Each finished training is written here at once (the actor's
safetensors bytes as they are, its stats and snapshots beside them, atomically); a rerun
of the same plan loads the ones whose job matches field for field instead of training
them again, and the files go once the collector is on the server.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from dataclasses import asdict
from pathlib import Path
from typing import Any

from client.collect.units import CollectorJob, CollectorResult, Snapshot


def cache_root() -> Path:
    root = os.environ.get("PANDR_CACHE_DIR") or Path.home() / ".cache" / "pandr"
    return Path(root) / "collect"


class TrainedCollectors:
    """Finished trainings of one dataset on one server, keyed by the job that made them."""

    def __init__(self, directory: Path) -> None:
        self.directory = directory

    @classmethod
    def for_run(cls, server_url: str, dataset: str) -> TrainedCollectors:
        server_key = hashlib.sha256(server_url.encode()).hexdigest()[:12]
        dataset_key = hashlib.sha256(dataset.encode()).hexdigest()[:12]
        return cls(cache_root() / server_key / dataset_key)

    def _stem(self, job: CollectorJob) -> Path:
        return self.directory / f"v{job.variant}-a{job.attempt}"

    def save(self, job: CollectorJob, result: CollectorResult) -> None:
        stem = self._stem(job)
        stem.parent.mkdir(parents=True, exist_ok=True)
        _write(stem.with_suffix(".actor"), result.weights)
        for snapshot in result.snapshots:
            _write(stem.with_suffix(f".s{snapshot.index}"), snapshot.weights)
        meta = {
            "job": _job_json(job),
            "architecture": result.architecture,
            "stats": result.stats,
            "snapshots": [
                {"index": s.index, "architecture": s.architecture, "stats": s.stats}
                for s in result.snapshots
            ],
        }
        _write(stem.with_suffix(".json"), json.dumps(meta).encode())  # last: marks it whole

    def load(self, job: CollectorJob) -> CollectorResult | None:
        """The stored result of exactly this job, or None."""
        stem = self._stem(job)
        try:
            meta = json.loads(stem.with_suffix(".json").read_text())
            if meta["job"] != _job_json(job):
                return None
            snapshots = [
                Snapshot(
                    s["index"],
                    stem.with_suffix(f".s{s['index']}").read_bytes(),
                    s["architecture"],
                    s["stats"],
                )
                for s in meta["snapshots"]
            ]
            return CollectorResult(
                job.domain,
                job.variant,
                stem.with_suffix(".actor").read_bytes(),
                meta["architecture"],
                meta["stats"],
                snapshots,
            )
        except (OSError, ValueError, KeyError, TypeError):
            return None

    def clear(self) -> None:
        """Forget every stored training (they are on the server now)."""
        shutil.rmtree(self.directory, ignore_errors=True)


def _job_json(job: CollectorJob) -> dict[str, Any]:
    data = asdict(job)
    # An oracle's start candidates carry weights: a digest stands for them.
    return json.loads(json.dumps(data, sort_keys=True, default=_digest))


def _digest(value: object) -> str:
    if isinstance(value, bytes):
        return hashlib.sha256(value).hexdigest()
    return str(value)


def _write(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    tmp.replace(path)
