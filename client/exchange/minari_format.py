"""Minari datasets ([minari] extra): one per (variant, collector policy) pair of a dataset.

`write(root, exported)` lays `root` out as a Minari datasets folder (what
`MINARI_DATASETS_PATH` names): `root/pandr/<dataset>/variant-<v>-policy-<p>-v0/data/`,
one HDF5 Minari dataset per pair whose `env_spec` is the pair's own env (its physical
parameters in the kwargs, so `recover_environment()` rebuilds it) and whose metadata
holds the pandr facts under "pandr". `read(path)` takes such a folder, one Minari dataset,
or any folder above some, whoever wrote them (e.g. Minari's `DataCollector` on a pandr
env): the domain comes from the env id, the variant from the env's parameters, unless
pandr's metadata names them. docs/exchange.md has the why.
"""

from __future__ import annotations

import dataclasses
import json
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.envs.registration import EnvSpec
from minari import EpisodeData, MinariDataset
from minari import __version__ as MINARI_VERSION
from minari.data_collector import EpisodeBuffer
from minari.dataset.minari_storage import MinariStorage

from client.errors import UsageError
from client.exchange.transfer import Exported
from shared.domains import DOMAINS, get_domain, make_env, register_domains, variant_params

METADATA_KEY = "pandr"
FORMAT_NAME = "pandr.minari"
FORMAT_VERSION = 1
NAMESPACE = "pandr"
Pair = tuple[int | None, int | None, str]
"""(variant, policy, params as sorted JSON): the episodes of one Minari dataset."""


def write(root: Path, exported: Exported) -> list[str]:
    """One Minari dataset per pair under `root`; returns their dataset ids."""
    env = make_env(exported.domain)
    spaces = _float64_box(env.observation_space), _float64_box(env.action_space)
    env.close()
    written = []
    for name, episodes in _pairs(exported.episodes):
        dataset_id = f"{NAMESPACE}/{_namespace(exported.name)}/{name}-v0"
        data_path = root / dataset_id / "data"
        data_path.parent.mkdir(parents=True)
        first = episodes[0]
        storage = MinariStorage.new(
            data_path,
            *spaces,
            env_spec=_env_spec(exported.domain, first["variant"], first["params"]),
            data_format="hdf5",
        )
        storage.update_metadata(_metadata(exported, dataset_id, first))
        storage.update_episodes(_buffer(episode) for episode in episodes)
        written.append(dataset_id)
    return written


def read(path: Path) -> Exported:
    """Every Minari dataset at or under `path`, as one domain's episodes."""
    parts = [_read_one(data_path) for data_path in _data_paths(path)]
    domains = sorted({part.domain for part in parts})
    if len(domains) > 1:
        raise UsageError(f"PATH: {path} holds Minari datasets of several domains: {domains}")
    names = {p: n for part in parts for p, n in part.policy_names.items()}
    episodes = [episode for part in parts for episode in part.episodes]
    return Exported(domains[0], episodes, names, parts[0].name, parts[0].description)


def _pairs(episodes: list[dict[str, Any]]) -> Iterator[tuple[str, list[dict[str, Any]]]]:
    """(name, episodes) per pair, pairs in the server's summary order; a pair whose
    episodes have several parameter sets (possible without a variant) is split, the
    later parts named `-params-2`, ..."""
    groups: dict[Pair, list[dict[str, Any]]] = {}
    for episode in episodes:
        key = (episode["variant"], episode["policy"], json.dumps(episode["params"], sort_keys=True))
        groups.setdefault(key, []).append(episode)
    seen: dict[str, int] = {}
    for (variant, policy, _), members in sorted(groups.items(), key=_pair_order):
        base = f"variant-{_label(variant)}-policy-{_label(policy)}"
        seen[base] = seen.get(base, 0) + 1
        yield (base if seen[base] == 1 else f"{base}-params-{seen[base]}"), members


def _pair_order(item: tuple[Pair, Any]) -> tuple[bool, int, bool, int, str]:
    (variant, policy, params), _ = item
    return (variant is None, variant or 0, policy is None, policy or 0, params)


def _label(value: int | None) -> str:
    return "none" if value is None else str(value)


def _namespace(name: str | None) -> str:
    """A dataset name as a Minari namespace part (no dots)."""
    return re.sub(r"[^-\w]", "_", name or "dataset")


def _float64_box(space: gym.Space) -> gym.spaces.Box:
    """The env's Box with float64 values: pandr stores float64, and so does the export."""
    assert isinstance(space, gym.spaces.Box)
    return gym.spaces.Box(space.low.astype(np.float64), space.high.astype(np.float64))


def _env_spec(domain: str, variant: int | None, params: dict[str, float]) -> EnvSpec:
    register_domains()
    base = gym.spec(get_domain(domain).env_id)
    return dataclasses.replace(base, kwargs=variant_params(domain, variant, **params))


def _metadata(exported: Exported, dataset_id: str, first: dict[str, Any]) -> dict[str, Any]:
    policy = first["policy"]
    policy_name = exported.policy_names.get(policy) if policy is not None else None
    return {
        "dataset_id": dataset_id,
        "minari_version": MINARI_VERSION,
        "algorithm_name": policy_name or f"pandr collector policy {_label(policy)}",
        "description": f"pandr dataset {exported.name!r}: variant {_label(first['variant'])}, "
        f"collector policy {_label(policy)}",
        METADATA_KEY: {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "dataset": exported.name,
            "dataset_description": exported.description,
            "domain": exported.domain,
            "variant": first["variant"],
            "params": first["params"],
            "policy": policy,
            "policy_name": policy_name,
        },
    }


def _buffer(episode: dict[str, Any]) -> EpisodeBuffer:
    steps = len(episode["rewards"])
    terminations = np.zeros(steps, dtype=bool)
    truncations = np.zeros(steps, dtype=bool)
    terminations[-1] = episode["terminated"]
    truncations[-1] = episode["truncated"]
    return EpisodeBuffer(
        seed=episode["seed"],
        observations=np.asarray(episode["observations"], dtype=np.float64),
        actions=np.asarray(episode["actions"], dtype=np.float64),
        rewards=np.asarray(episode["rewards"], dtype=np.float64),
        terminations=terminations,
        truncations=truncations,
    )


def _data_paths(path: Path) -> list[Path]:
    if (path / "metadata.json").is_file():
        return [path]
    found = sorted(p.parent for p in path.rglob("data/metadata.json"))
    if not found:
        raise UsageError(f"PATH: no Minari dataset at or under {path} (no data/metadata.json)")
    return found


def _read_one(data_path: Path) -> Exported:
    try:
        dataset = MinariDataset(data_path)
        metadata = dataset.storage.metadata
        episode_meta = dataset.storage.get_episode_metadata(dataset.episode_indices)
        seeds = [meta.get("seed") for meta in episode_meta]
        episodes = list(dataset.iterate_episodes())
    except (ValueError, ImportError, OSError, KeyError) as error:
        raise UsageError(f"PATH: {data_path} is not a readable Minari dataset: {error}") from None
    source = f"PATH: Minari dataset {metadata['dataset_id']!r}"
    domain = _domain(dataset.env_spec, source)
    pandr = metadata.get(METADATA_KEY)
    pair, policy_name = _pair_facts(pandr, dataset.env_spec, domain, source)
    converted = [
        {**pair, "seed": seed, **_arrays(episode, f"{source}, episode {episode.id}")}
        for seed, episode in zip(seeds, episodes, strict=True)
    ]
    names = {} if pair["policy"] is None else {pair["policy"]: policy_name}
    if pandr is None:
        return Exported(domain, converted, names, None, metadata.get("description"))
    return Exported(domain, converted, names, pandr["dataset"], pandr["dataset_description"])


def _domain(env_spec: EnvSpec | None, source: str) -> str:
    by_env_id = {spec.env_id: name for name, spec in DOMAINS.items()}
    env_id = env_spec.id if env_spec is not None else None
    if env_id not in by_env_id:
        known = ", ".join(by_env_id)
        raise UsageError(f"{source}: env {env_id!r} is not a pandr domain's (known: {known})")
    return by_env_id[env_id]


def _pair_facts(
    pandr: dict[str, Any] | None, env_spec: EnvSpec, domain: str, source: str
) -> tuple[dict[str, Any], str | None]:
    """({variant, params, policy}, policy name) of the dataset's episodes: pandr's own
    metadata where it wrote it, else the env's parameters and no policy."""
    if pandr is not None:
        if pandr.get("format") != FORMAT_NAME or pandr.get("version") != FORMAT_VERSION:
            raise UsageError(
                f"{source}: metadata.{METADATA_KEY}: expected format {FORMAT_NAME!r} version "
                f"{FORMAT_VERSION}, got {pandr.get('format')!r} version {pandr.get('version')!r}"
            )
        facts = {key: pandr[key] for key in ("variant", "params", "policy")}
        return facts, pandr["policy_name"]
    spec = get_domain(domain)
    params = {k: float(v) for k, v in env_spec.kwargs.items() if k in spec.param_bounds}
    try:
        resolved = variant_params(domain, None, **params)
    except ValueError as error:
        raise UsageError(f"{source}: env_spec.kwargs: {error}") from None
    variant = next((v.id for v in spec.variants if variant_params(domain, v.id) == resolved), None)
    return {"variant": variant, "params": params, "policy": None}, None


def _arrays(episode: EpisodeData, source: str) -> dict[str, Any]:
    for name in ("observations", "actions"):
        if not isinstance(getattr(episode, name), np.ndarray):
            raise UsageError(f"{source}: {name}: not one array (only Box spaces import)")
    terminations = np.asarray(episode.terminations, dtype=bool)
    truncations = np.asarray(episode.truncations, dtype=bool)
    if not terminations.size:
        raise UsageError(f"{source}: it has no steps")
    if terminations[:-1].any() or truncations[:-1].any():
        raise UsageError(f"{source}: it ends before its last step")
    return {
        "observations": np.asarray(episode.observations, dtype=np.float64),
        "actions": np.asarray(episode.actions, dtype=np.float64),
        "rewards": np.asarray(episode.rewards, dtype=np.float64),
        "terminated": bool(terminations[-1]),
        "truncated": bool(truncations[-1]),
    }
