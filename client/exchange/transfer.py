"""A dataset between the server and the file formats: fetch it, check it, upload it."""

from __future__ import annotations

import os
import shutil
import uuid
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

from client.api import PandrClient
from client.errors import ApiError, Rejected, UsageError
from shared.codec import batch_from_episodes
from shared.domains import get_domain, variant_params

T = TypeVar("T")


@dataclass(frozen=True)
class Exported:
    """A dataset as the formats write and read it. `episodes` are EPISODE dicts whose
    `policy` is the exporting server's policy id; `policy_names` maps those ids to their
    names there (None: unnamed)."""

    domain: str
    episodes: list[dict[str, Any]]
    policy_names: dict[int, str | None] = field(default_factory=dict)
    name: str | None = None
    description: str | None = None

    @property
    def steps(self) -> int:
        return sum(len(episode["rewards"]) for episode in self.episodes)


@dataclass(frozen=True)
class Imported:
    dataset: str
    created: bool
    ids: list[int]
    dropped_policies: list[int]
    """Exported policy ids this server does not hold (same id, domain and name)."""
    without_policy: int
    """Episodes stored without a collector policy."""


def fetch(api: PandrClient, name: str) -> Exported:
    """Every episode of dataset `name` (in id order, binary), with its policies' names."""
    info = api.get_dataset(name)
    episodes = []
    for meta in api.iter_episodes(name):
        episode = api.get_episode(meta["id"], binary=True)
        del episode["id"]
        episodes.append(episode)
    if not episodes:
        raise Rejected(f"--dataset: dataset {name!r} holds no episodes: nothing to export")
    used = {episode["policy"] for episode in episodes if episode["policy"] is not None}
    names = {p["id"]: p["name"] for p in api.list_policies(info["domain"]) if p["id"] in used}
    return Exported(info["domain"], episodes, names, name, info.get("description"))


def check(exported: Exported, source: str) -> None:
    """What the server would refuse, refused here first (nothing is sent): array shapes
    and values for the domain, variant ids, parameter names and bounds."""
    try:
        spec = get_domain(exported.domain)
        batch_from_episodes(exported.episodes, spec.observation_dim, spec.action_dim)
    except ValueError as error:  # CodecError is one
        raise UsageError(f"{source}: {error}") from None
    for i, episode in enumerate(exported.episodes):
        try:
            variant_params(exported.domain, episode["variant"], **episode["params"])
        except ValueError as error:
            raise UsageError(f"{source}: episodes[{i}]: {error}") from None


def upload(api: PandrClient, dataset: str, exported: Exported) -> Imported:
    """Store the episodes in `dataset` (created if missing), with content-derived
    Idempotency-Keys: a resend, or the same import run again, stores nothing twice."""
    kept = kept_policies(api, exported.domain, exported.policy_names)
    episodes = [{**episode, "policy": kept.get(episode["policy"])} for episode in exported.episodes]
    created = _ensure_dataset(api, dataset, exported)
    ids = api.post_episodes(dataset, episodes, content_keys=True)
    return Imported(
        dataset=dataset,
        created=created,
        ids=ids,
        dropped_policies=sorted(p for p, new in kept.items() if new is None),
        without_policy=sum(episode["policy"] is None for episode in episodes),
    )


def kept_policies(
    api: PandrClient, domain: str, names: Mapping[int, str | None]
) -> dict[int, int | None]:
    """Exported policy id -> the id to store: itself where this server holds a policy with
    that id, in the domain, under the same name; None (no policy) elsewhere."""
    held = {policy["id"]: policy["name"] for policy in api.list_policies(domain)}
    return {
        policy: policy if policy in held and held[policy] == name else None
        for policy, name in names.items()
    }


def _ensure_dataset(api: PandrClient, name: str, exported: Exported) -> bool:
    """Whether the dataset was created; Rejected if it exists with another domain."""
    try:
        api.create_dataset(name, exported.domain, exported.description)
        return True
    except ApiError as error:
        if error.status != 409:
            raise
    domain = api.get_dataset(name)["domain"]
    if domain != exported.domain:
        raise Rejected(
            f"--dataset: dataset {name!r} belongs to {domain!r}, the files to {exported.domain!r}"
        )
    return False


def check_out(out: Path) -> None:
    """`--out` is a folder to create, or an empty one."""
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise UsageError(f"--out: {out} exists and is not an empty folder")


def write_atomically(out: Path, write: Callable[[Path], T]) -> T:
    """Run `write(folder)` on a fresh folder beside `out`, then rename it to `out` (which
    must be missing or empty): `out` holds the whole export or nothing new."""
    check_out(out)
    partial = out.with_name(f".{out.name}.partial-{uuid.uuid4().hex[:8]}")
    try:
        result = write(partial)
        if out.exists():
            out.rmdir()
        os.replace(partial, out)
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    return result
