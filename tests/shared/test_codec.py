"""The binary episode-batch format: exact round trips and a CodecError for each defect."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest
import safetensors.numpy

from shared.codec import (
    METADATA_KEY,
    CodecError,
    batch_from_episodes,
    decode_batch,
    decode_episodes,
    encode_episodes,
)


def awkward_floats(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """Values across the whole float64 range, with -0.0, subnormals and extremes."""
    values = rng.standard_normal(shape) * 10.0 ** rng.uniform(-300, 300, shape)
    flat = values.reshape(-1)
    specials = [-0.0, 5e-324, -2.2250738585072014e-308, 1.7976931348623157e308, 0.1, 1 / 3]
    flat[: min(len(specials), flat.size)] = specials[: flat.size]
    return values


def make_episode(
    rng: np.random.Generator, steps: int = 5, obs_dim: int = 3, act_dim: int = 2, **meta
) -> dict:
    episode = {
        "variant": 1,
        "params": {"angle": 18.0},
        "policy": None,
        "seed": 7,
        "observations": awkward_floats(rng, (steps + 1, obs_dim)),
        "actions": awkward_floats(rng, (steps, act_dim)),
        "rewards": awkward_floats(rng, (steps,)),
        "terminated": True,
        "truncated": False,
    }
    episode.update(meta)
    return episode


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and np.array_equal(
        np.asarray(a, "<f8").view("<u8"), np.asarray(b, "<f8").view("<u8")
    )


def raw_file(tensors: dict[str, np.ndarray], header: dict | str | None) -> bytes:
    metadata = (
        None
        if header is None
        else {METADATA_KEY: header if isinstance(header, str) else json.dumps(header)}
    )
    return safetensors.numpy.save(tensors, metadata=metadata)


def valid_parts(episodes: int = 2, steps: int = 3) -> tuple[dict[str, np.ndarray], dict]:
    tensors = {
        "observations": np.zeros((episodes * (steps + 1), 3)),
        "actions": np.zeros((episodes * steps, 2)),
        "rewards": np.zeros(episodes * steps),
        "lengths": np.full(episodes, steps, dtype=np.int64),
    }
    meta = {
        "variant": None,
        "params": {},
        "policy": None,
        "seed": None,
        "terminated": False,
        "truncated": True,
    }
    header = {"format": "pandr.episodes", "version": 1, "episodes": [meta] * episodes}
    return tensors, header


def test_round_trip_is_bit_exact_and_keeps_metadata() -> None:
    rng = np.random.default_rng(1)
    episodes = [
        make_episode(rng, steps=s, seed=s, variant=s % 3, policy=s or None) for s in (1, 4, 9)
    ]
    decoded = decode_episodes(encode_episodes(episodes))
    assert len(decoded) == 3
    for sent, got in zip(episodes, decoded, strict=True):
        for key in ("observations", "actions", "rewards"):
            assert same_bits(sent[key], got[key]), key
        for key in ("variant", "params", "policy", "seed", "terminated", "truncated"):
            assert got[key] == sent[key], key


def test_layout_concatenates_episodes_in_order() -> None:
    rng = np.random.default_rng(2)
    episodes = [make_episode(rng, steps=2), make_episode(rng, steps=3)]
    batch = decode_batch(encode_episodes(episodes))
    assert batch.observations.shape == (3 + 4, 3)
    assert batch.actions.shape == (5, 2) and batch.rewards.shape == (5,)
    assert batch.lengths.tolist() == [2, 3]
    assert batch.offsets.tolist() == [0, 2, 5]
    assert same_bits(batch.observations[3:], episodes[1]["observations"])


def test_nested_lists_are_accepted() -> None:
    episode = {"observations": [[0.0], [1.5]], "actions": [[2.0]], "rewards": [3.0]}
    (got,) = decode_episodes(encode_episodes([episode]))
    assert got["observations"].tolist() == [[0.0], [1.5]]
    assert got["terminated"] is False and got["variant"] is None and got["params"] == {}


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda e: e.update(observations=e["observations"][:-1]), "episodes[0].observations"),
        (lambda e: e.update(rewards=e["rewards"][:-1]), "episodes[0].rewards"),
        (lambda e: e["observations"].__setitem__((2, 1), np.nan), "NaN or infinity"),
        (lambda e: e["rewards"].__setitem__(0, np.inf), "episodes[0].rewards"),
        (lambda e: e.update(actions=e["actions"][:, 0]), "episodes[0].actions: 1-D"),
        (lambda e: e.update(variant=1.5), "episodes[0].variant"),
        (lambda e: e.update(terminated="yes"), "episodes[0].terminated"),
        (lambda e: e.update(params={"a": float("nan")}), "episodes[0].params.a"),
        (lambda e: e.update(seed=2**64), "episodes[0].seed"),
    ],
)
def test_encoding_refuses_bad_episodes(change, message: str) -> None:
    episode = make_episode(np.random.default_rng(3))
    change(episode)
    with pytest.raises(CodecError, match=message.replace("[", r"\[").replace("]", r"\]")):
        encode_episodes([episode])


def test_encoding_names_the_episode_whose_width_differs() -> None:
    rng = np.random.default_rng(4)
    episodes = [make_episode(rng), make_episode(rng, obs_dim=4)]
    with pytest.raises(CodecError, match=r"episodes\[1\]\.observations: width 4"):
        batch_from_episodes(episodes, observation_dim=3)
    with pytest.raises(CodecError, match="the batch is empty"):
        encode_episodes([])


def test_nan_is_located_in_its_episode() -> None:
    rng = np.random.default_rng(5)
    episodes = [make_episode(rng, steps=2), make_episode(rng, steps=2)]
    episodes[1]["observations"][1, 0] = np.nan
    with pytest.raises(CodecError, match=r"episodes\[1\]\.observations: .* \(row 1\)"):
        encode_episodes(episodes)


def _drop(name):
    def change(tensors, header):
        del tensors[name]

    return change


def _set_tensor(name, value):
    def change(tensors, header):
        tensors[name] = value

    return change


def _set_header(key, value):
    def change(tensors, header):
        header[key] = value

    return change


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (_drop("lengths"), "lengths: missing tensor"),
        (_set_tensor("extra", np.zeros(1)), "extra: unexpected tensor"),
        (_set_tensor("rewards", np.zeros(6, np.float32)), "rewards: dtype F32"),
        (_set_tensor("observations", np.zeros(24)), "observations: 1-D"),
        (_set_tensor("lengths", np.array([3, 4])), "actions: 6 rows, but the lengths call for 7"),
        (_set_tensor("rewards", np.zeros(5)), "rewards: 5 rows"),
        (_set_tensor("lengths", np.array([3])), "lengths: 1 lengths for 2 episodes"),
        (_set_tensor("lengths", np.array([6, 0])), r"episodes\[1\].actions: .*at least one step"),
        (_set_tensor("observations", np.zeros((7, 3))), "observations: 7 rows"),
        (_set_tensor("rewards", np.array([0, 0, 0, 0, 0, np.nan])), "NaN or infinity"),
        (_set_header("format", "other"), "metadata.format"),
        (_set_header("version", 2), "metadata.version"),
        (_set_header("episodes", {}), "metadata.episodes"),
        (_set_header("episodes", [{"variant": None, "colour": 1}] * 2), r"episodes\[0\]\.colour"),
        (_set_header("episodes", [{"policy": "3"}] * 2), r"episodes\[0\]\.policy"),
    ],
)
def test_decoding_refuses_malformed_batches(change, message: str) -> None:
    tensors, header = valid_parts()
    decode_batch(raw_file(tensors, header))  # the unchanged parts are valid
    change(tensors, header)
    with pytest.raises(CodecError, match=message):
        decode_batch(raw_file(tensors, header))


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (b"", "too short"),
        (b"\xff" * 16, "header size"),
        (struct.pack("<Q", 4) + b"nope", "header JSON"),
        (struct.pack("<Q", 2) + b"[]", "not a JSON object"),
    ],
)
def test_decoding_refuses_garbage(data: bytes, message: str) -> None:
    with pytest.raises(CodecError, match=message):
        decode_batch(data)


def test_decoding_refuses_missing_metadata_and_truncation() -> None:
    tensors, header = valid_parts()
    with pytest.raises(CodecError, match="lacks __metadata__.pandr"):
        decode_batch(raw_file(tensors, None))
    with pytest.raises(CodecError, match="is not valid JSON"):
        decode_batch(raw_file(tensors, "{not json"))
    whole = raw_file(tensors, header)
    with pytest.raises(CodecError, match="malformed safetensors"):
        decode_batch(whole[:-8])


def test_the_reference_safetensors_reader_agrees() -> None:
    rng = np.random.default_rng(6)
    episodes = [make_episode(rng, steps=s) for s in (2, 5)]
    data = encode_episodes(episodes)
    (header_size,) = struct.unpack("<Q", data[:8])
    assert header_size % 8 == 0  # the arrays start 8-byte aligned
    tensors = safetensors.numpy.load(data)
    assert tensors["lengths"].tolist() == [2, 5]
    assert same_bits(tensors["observations"], np.concatenate([e["observations"] for e in episodes]))
    assert same_bits(tensors["rewards"], np.concatenate([e["rewards"] for e in episodes]))
