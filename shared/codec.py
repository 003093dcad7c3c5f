"""The binary episode-batch format both sides speak (content type `CONTENT_TYPE`).

A batch is one safetensors file holding four tensors, every episode's rows concatenated
in batch order:

- `observations` F64 `(sum(T_i + 1), obs_dim)`, `actions` F64 `(sum(T_i), act_dim)`,
- `rewards` F64 `(sum(T_i),)`, `lengths` I64 `(E,)` (T_i, each >= 1),

and in the header metadata, under the key `pandr`, a JSON object
`{"format": "pandr.episodes", "version": 1, "episodes": [META, ...]}` with one META per
episode: `{"variant", "params", "policy", "seed", "terminated", "truncated"}`.
Decoding checks every part of that layout and raises `CodecError` naming the field.
Nothing is unpickled: safetensors holds raw little-endian arrays and JSON.
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import safetensors

CONTENT_TYPE = "application/vnd.pandr.episodes+safetensors"
FORMAT_NAME = "pandr.episodes"
FORMAT_VERSION = 1
METADATA_KEY = "pandr"
ARRAY_FIELDS = ("observations", "actions", "rewards")
META_FIELDS = ("variant", "params", "policy", "seed", "terminated", "truncated")
_TENSOR_SPECS = {  # name -> (safetensors dtype, number of dimensions)
    "observations": ("F64", 2),
    "actions": ("F64", 2),
    "rewards": ("F64", 1),
    "lengths": ("I64", 1),
}
_INT64_MIN, _INT64_MAX = -(2**63), 2**63 - 1


class CodecError(ValueError):
    """A batch that does not follow the format; the message starts with the field."""


@dataclass(frozen=True)
class EpisodeBatch:
    """Episodes as concatenated arrays (see the module docstring for the layout)."""

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    lengths: np.ndarray
    meta: list[dict[str, Any]]

    def __len__(self) -> int:
        return len(self.meta)

    @property
    def offsets(self) -> np.ndarray:
        """Row offsets into actions/rewards: episode i is `offsets[i]:offsets[i+1]`."""
        return np.concatenate([[0], np.cumsum(self.lengths)]).astype(np.int64)

    def episode_slices(self) -> Iterator[tuple[slice, slice]]:
        """(observation rows, action/reward rows) of each episode."""
        offsets = self.offsets
        for i in range(len(self)):
            start, end = int(offsets[i]), int(offsets[i + 1])
            yield slice(start + i, end + i + 1), slice(start, end)

    def to_dicts(self) -> list[dict[str, Any]]:
        """One EPISODE dict per episode; arrays are views into the batch's arrays."""
        episodes = []
        for meta, (obs_rows, step_rows) in zip(self.meta, self.episode_slices(), strict=True):
            episodes.append(
                {
                    **meta,
                    "observations": self.observations[obs_rows],
                    "actions": self.actions[step_rows],
                    "rewards": self.rewards[step_rows],
                }
            )
        return episodes


def batch_from_episodes(
    episodes: Sequence[Mapping[str, Any]],
    observation_dim: int | None = None,
    action_dim: int | None = None,
) -> EpisodeBatch:
    """Concatenate EPISODE dicts (arrays or nested lists) into a checked batch.

    With `observation_dim` / `action_dim` each episode's widths are checked against them
    (so an error names the episode); without, every episode must match episode 0.
    """
    observations, actions, rewards, meta = _checked_parts(episodes, observation_dim, action_dim)
    batch = EpisodeBatch(
        observations=np.concatenate(observations),
        actions=np.concatenate(actions),
        rewards=np.concatenate(rewards),
        lengths=np.array([len(r) for r in rewards], dtype=np.int64),
        meta=meta,
    )
    check_batch(batch)
    return batch


def encode_episodes(episodes: Sequence[Mapping[str, Any]]) -> bytes:
    """EPISODE dicts -> safetensors bytes (see the module docstring), checked as
    batch_from_episodes checks them, written with one copy of the arrays."""
    observations, actions, rewards, meta = _checked_parts(episodes)
    lengths = np.array([len(r) for r in rewards], dtype=np.int64)
    return _safetensors_bytes(observations, actions, rewards, lengths, meta)


def _checked_parts(
    episodes: Sequence[Mapping[str, Any]],
    observation_dim: int | None = None,
    action_dim: int | None = None,
) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray], list[dict[str, Any]]]:
    if not episodes:
        raise CodecError("episodes: the batch is empty")
    observations, actions, rewards = [], [], []
    for i, episode in enumerate(episodes):
        obs, act, rew = (_episode_array(episode, i, name) for name in ARRAY_FIELDS)
        _check_lengths(obs, act, rew, i)
        _check_finite_episode(i, obs=obs, act=act, rew=rew)
        observations.append(obs)
        actions.append(act)
        rewards.append(rew)
    _check_widths(observations, "observations", observation_dim)
    _check_widths(actions, "actions", action_dim)
    meta = [_episode_meta(episode, i) for i, episode in enumerate(episodes)]
    return observations, actions, rewards, meta


def _safetensors_bytes(
    observations: list[np.ndarray],
    actions: list[np.ndarray],
    rewards: list[np.ndarray],
    lengths: np.ndarray,
    meta: list[dict[str, Any]],
) -> bytes:
    """The safetensors layout written directly: header, then each tensor's parts in turn.

    The header is padded with spaces to a multiple of 8 bytes, as the reference writer
    does, so the data after it stays 8-byte aligned for zero-copy reads.
    """
    tensors = [
        (
            "observations",
            "F64",
            (sum(len(o) for o in observations), observations[0].shape[1]),
            [np.ascontiguousarray(o, dtype="<f8") for o in observations],
        ),
        (
            "actions",
            "F64",
            (sum(len(a) for a in actions), actions[0].shape[1]),
            [np.ascontiguousarray(a, dtype="<f8") for a in actions],
        ),
        (
            "rewards",
            "F64",
            (sum(len(r) for r in rewards),),
            [np.ascontiguousarray(r, dtype="<f8") for r in rewards],
        ),
        ("lengths", "I64", (len(lengths),), [np.ascontiguousarray(lengths, dtype="<i8")]),
    ]
    body = {"format": FORMAT_NAME, "version": FORMAT_VERSION, "episodes": meta}
    header: dict[str, Any] = {
        "__metadata__": {METADATA_KEY: json.dumps(body, allow_nan=False, separators=(",", ":"))}
    }
    offset = 0
    for name, dtype, shape, parts in tensors:
        size = sum(part.nbytes for part in parts)
        header[name] = {
            "dtype": dtype,
            "shape": list(shape),
            "data_offsets": [offset, offset + size],
        }
        offset += size
    header_bytes = json.dumps(header, separators=(",", ":")).encode()
    header_bytes += b" " * (-len(header_bytes) % 8)
    data = [part.reshape(-1).view(np.uint8) for _, _, _, parts in tensors for part in parts]
    # an ndarray is a buffer; numpy's stubs declare its __buffer__ only from Python 3.12
    return b"".join([struct.pack("<Q", len(header_bytes)), header_bytes, *data])  # type: ignore[list-item]


def decode_batch(data: bytes) -> EpisodeBatch:
    """Safetensors bytes -> a checked batch; raises CodecError on anything malformed."""
    metadata = _read_metadata(data)
    tensors = _read_tensors(data)
    meta = _decode_meta(metadata)
    batch = EpisodeBatch(meta=meta, **tensors)
    check_batch(batch)
    return batch


def decode_episodes(data: bytes) -> list[dict[str, Any]]:
    """Safetensors bytes -> EPISODE dicts holding float64 numpy arrays."""
    return decode_batch(data).to_dicts()


def check_batch(batch: EpisodeBatch) -> None:
    """The layout rules every batch obeys, whichever way it was built."""
    episodes = len(batch.meta)
    if episodes == 0:
        raise CodecError("episodes: the batch is empty")
    if batch.lengths.shape != (episodes,):
        raise CodecError(
            f"lengths: {batch.lengths.shape[0]} lengths for {episodes} episodes in the metadata"
        )
    short = np.flatnonzero(batch.lengths < 1)
    if short.size:
        i = int(short[0])
        raise CodecError(
            f"episodes[{i}].actions: an episode needs at least one step (length {batch.lengths[i]})"
        )
    steps = int(batch.lengths.sum())
    for name, rows in (("actions", steps), ("rewards", steps), ("observations", steps + episodes)):
        got = getattr(batch, name).shape[0]
        if got != rows:
            raise CodecError(
                f"{name}: {got} rows, but the lengths call for {rows} "
                "(observations must be one row longer than actions and rewards per episode)"
            )
    _check_finite(batch)


def _check_finite(batch: EpisodeBatch) -> None:
    for name in ARRAY_FIELDS:
        array = getattr(batch, name)
        finite = np.isfinite(array)
        if finite.all():
            continue
        bad_row = int(np.flatnonzero(~finite.reshape(len(array), -1).all(axis=1))[0])
        episode, row = _locate_row(batch, name, bad_row)
        raise CodecError(f"episodes[{episode}].{name}: NaN or infinity is not allowed (row {row})")


def _locate_row(batch: EpisodeBatch, name: str, row: int) -> tuple[int, int]:
    """Which episode a concatenated row belongs to, and its row within the episode."""
    starts = batch.offsets[:-1]
    if name == "observations":
        starts = starts + np.arange(len(starts))
    episode = int(np.searchsorted(starts, row, side="right") - 1)
    return episode, row - int(starts[episode])


def _read_metadata(data: bytes) -> dict[str, str]:
    if len(data) < 8:
        raise CodecError("body: too short for a safetensors file (needs an 8-byte header size)")
    (header_size,) = struct.unpack("<Q", data[:8])
    if header_size > len(data) - 8:
        raise CodecError(f"body: malformed safetensors: header size {header_size} exceeds the body")
    try:
        header = json.loads(bytes(data[8 : 8 + header_size]))
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise CodecError(f"body: malformed safetensors header JSON: {error}") from None
    if not isinstance(header, dict):
        raise CodecError("body: malformed safetensors: the header is not a JSON object")
    metadata = header.get("__metadata__")
    if not isinstance(metadata, dict) or METADATA_KEY not in metadata:
        raise CodecError(f"metadata: the safetensors header lacks __metadata__.{METADATA_KEY}")
    return metadata


def _read_tensors(data: bytes) -> dict[str, np.ndarray]:
    try:
        entries = safetensors.deserialize(bytes(data))
    except Exception as error:  # the Rust side raises SafetensorError, or others on odd input
        raise CodecError(f"body: malformed safetensors: {error}") from None
    found = {name: info for name, info in entries}
    unexpected = sorted(set(found) - set(_TENSOR_SPECS))
    if unexpected:
        expected = ", ".join(_TENSOR_SPECS)
        raise CodecError(f"{unexpected[0]}: unexpected tensor (expected {expected})")
    tensors = {}
    for name, (dtype, ndim) in _TENSOR_SPECS.items():
        info = found.get(name)
        if info is None:
            raise CodecError(f"{name}: missing tensor")
        if info["dtype"] != dtype:
            raise CodecError(f"{name}: dtype {info['dtype']}, expected {dtype}")
        if len(info["shape"]) != ndim:
            raise CodecError(f"{name}: {len(info['shape'])}-D, expected {ndim}-D")
        numpy_dtype = "<f8" if dtype == "F64" else "<i8"
        tensors[name] = np.frombuffer(info["data"], dtype=numpy_dtype).reshape(info["shape"])
    return tensors


def _decode_meta(metadata: dict[str, str]) -> list[dict[str, Any]]:
    try:
        header = json.loads(metadata[METADATA_KEY])
    except (TypeError, json.JSONDecodeError) as error:
        raise CodecError(f"metadata: {METADATA_KEY} is not valid JSON: {error}") from None
    if not isinstance(header, dict):
        raise CodecError(f"metadata: {METADATA_KEY} is not a JSON object")
    if header.get("format") != FORMAT_NAME:
        raise CodecError(f"metadata.format: expected {FORMAT_NAME!r}, got {header.get('format')!r}")
    if header.get("version") != FORMAT_VERSION:
        raise CodecError(
            f"metadata.version: unsupported version {header.get('version')!r} "
            f"(this code reads {FORMAT_VERSION})"
        )
    episodes = header.get("episodes")
    if not isinstance(episodes, list):
        raise CodecError("metadata.episodes: expected a list of episode metadata")
    return [_episode_meta(episode, i, strict=True) for i, episode in enumerate(episodes)]


def _episode_array(episode: Mapping[str, Any], index: int, name: str) -> np.ndarray:
    field = f"episodes[{index}].{name}"
    if name not in episode:
        raise CodecError(f"{field}: missing")
    try:
        array = np.asarray(episode[name], dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise CodecError(f"{field}: not a rectangular array of numbers ({error})") from None
    ndim = 1 if name == "rewards" else 2
    if name != "observations" and array.size == 0:
        raise CodecError(f"{field}: an episode needs at least one step")
    if array.ndim != ndim:
        raise CodecError(f"{field}: {array.ndim}-D, expected {ndim}-D")
    return array


def _check_lengths(obs: np.ndarray, act: np.ndarray, rew: np.ndarray, index: int) -> None:
    if len(act) != len(rew):
        raise CodecError(
            f"episodes[{index}].rewards: {len(rew)} rewards for {len(act)} actions "
            "(they must be equally long)"
        )
    if len(obs) != len(act) + 1:
        raise CodecError(
            f"episodes[{index}].observations: {len(obs)} observations for {len(act)} actions "
            "(there must be exactly one more observation than actions)"
        )


def _check_finite_episode(index: int, obs: np.ndarray, act: np.ndarray, rew: np.ndarray) -> None:
    for name, array in zip(ARRAY_FIELDS, (obs, act, rew), strict=True):
        finite = np.isfinite(array)
        if not finite.all():
            row = int(np.flatnonzero(~finite.reshape(len(array), -1).all(axis=1))[0])
            raise CodecError(
                f"episodes[{index}].{name}: NaN or infinity is not allowed (row {row})"
            )


def _check_widths(arrays: list[np.ndarray], name: str, expected: int | None) -> None:
    width = arrays[0].shape[1] if expected is None else expected
    reference = "episode 0 has" if expected is None else "expected"
    for i, array in enumerate(arrays):
        if array.shape[1] != width:
            raise CodecError(f"episodes[{i}].{name}: width {array.shape[1]}, {reference} {width}")


def _episode_meta(episode: Any, index: int, strict: bool = False) -> dict[str, Any]:
    """Checked metadata of one episode; `strict` (decoding) also forbids unknown keys."""
    prefix = f"episodes[{index}]"
    if not isinstance(episode, Mapping):
        raise CodecError(f"{prefix}: expected an object")
    if strict:
        unknown = sorted(set(episode) - set(META_FIELDS))
        if unknown:
            raise CodecError(f"{prefix}.{unknown[0]}: unknown field")
    return {
        "variant": _optional_int(episode.get("variant"), f"{prefix}.variant"),
        "params": _params(episode.get("params") or {}, f"{prefix}.params"),
        "policy": _optional_int(episode.get("policy"), f"{prefix}.policy"),
        "seed": _optional_int(episode.get("seed"), f"{prefix}.seed"),
        "terminated": _bool(episode.get("terminated", False), f"{prefix}.terminated"),
        "truncated": _bool(episode.get("truncated", False), f"{prefix}.truncated"),
    }


def _optional_int(value: Any, field: str) -> int | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise CodecError(f"{field}: expected an integer or null, got {value!r}")
    if not _INT64_MIN <= int(value) <= _INT64_MAX:
        raise CodecError(f"{field}: {value} does not fit in 64 bits")
    return int(value)


def _bool(value: Any, field: str) -> bool:
    if not isinstance(value, bool | np.bool_):
        raise CodecError(f"{field}: expected true or false, got {value!r}")
    return bool(value)


def _params(value: Any, field: str) -> dict[str, float]:
    if not isinstance(value, Mapping):
        raise CodecError(f"{field}: expected an object of name: number")
    params = {}
    for name, number in value.items():
        if isinstance(number, bool) or not isinstance(number, int | float | np.number):
            raise CodecError(f"{field}.{name}: expected a number, got {number!r}")
        if not math.isfinite(float(number)):
            raise CodecError(f"{field}.{name}: NaN or infinity is not allowed")
        params[str(name)] = float(number)
    return params
