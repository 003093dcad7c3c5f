"""Bad input against a real server: each gets its 4xx naming the field, and nothing changes.

Every bad episode sits in the middle of a batch of three, so a partial insert would show
up in the counts. (Bodies over the size limit: test_hostile.py, whose server has one.)
"""

from __future__ import annotations

import base64
import json
import struct
from collections.abc import Callable, Iterator

import httpx
import numpy as np
import pytest
import safetensors.numpy

from client.api import http_client
from shared.codec import CONTENT_TYPE, META_FIELDS, METADATA_KEY
from shared.domains import get_domain
from tests import oneshot

pytestmark = pytest.mark.slow

DOMAIN = "swimmer-fluid"
SPEC = get_domain(DOMAIN)
JSON = "application/json"


@pytest.fixture(scope="module")
def reader(store_server) -> Iterator[httpx.Client]:
    """A keep-alive client for `counts` (the requests under test each go out by oneshot)."""
    with http_client(base_url=store_server.url, timeout=30) as client:
        yield client


def counts(reader: httpx.Client, dataset: str | None = None) -> dict[str, int]:
    """Every count a bad request could change."""
    datasets = reader.get("/datasets").json()
    result = {
        "datasets": len(datasets),
        "episodes": sum(d["episodes"] for d in datasets),
        "transitions": sum(d["transitions"] for d in datasets),
        "policies": len(reader.get("/policies").json()),
    }
    if dataset is not None:
        summary = reader.get(f"/datasets/{dataset}/summary").json()
        result.update(
            dataset_episodes=summary["episodes"], dataset_transitions=summary["transitions"]
        )
    return result


def episode(rng: np.random.Generator, steps: int = 6) -> dict:
    return {
        "variant": 2,
        "params": dict(SPEC.variant(2).params),
        "policy": None,
        "seed": 1,
        "observations": rng.standard_normal((steps + 1, SPEC.observation_dim)),
        "actions": rng.standard_normal((steps, SPEC.action_dim)),
        "rewards": rng.standard_normal(steps),
        "terminated": False,
        "truncated": True,
    }


def json_body(episodes: list[dict]) -> bytes:
    """The JSON batch as an unchecked client might send it (NaN tokens included)."""

    def plain(e: dict) -> dict:
        return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in e.items()}

    return json.dumps({"episodes": [plain(e) for e in episodes]}, allow_nan=True).encode()


def binary_body(episodes: list[dict]) -> bytes:
    """The binary batch built without the codec's checks (lengths follow the actions)."""
    tensors = {
        "observations": np.concatenate([np.asarray(e["observations"]) for e in episodes]),
        "actions": np.concatenate([np.asarray(e["actions"]) for e in episodes]),
        "rewards": np.concatenate([np.asarray(e["rewards"]) for e in episodes]),
        "lengths": np.array([len(e["actions"]) for e in episodes], dtype=np.int64),
    }
    meta = [{k: e[k] for k in META_FIELDS} for e in episodes]
    header = {"format": "pandr.episodes", "version": 1, "episodes": meta}
    return safetensors.numpy.save(tensors, metadata={METADATA_KEY: json.dumps(header)})


def post(url: str, dataset: str, content_type: str | None, body: bytes) -> httpx.Response:
    headers = {"content-type": content_type} if content_type else {}
    return oneshot.post(
        f"{url}/datasets/{dataset}/episodes", content=body, headers=headers, timeout=30
    )


def weights_b64() -> str:
    return base64.b64encode(safetensors.numpy.save({"w": np.ones(2, np.float32)})).decode()


@pytest.fixture
def dataset(store_server, unique_name) -> str:
    name = unique_name("bad")
    oneshot.post(
        f"{store_server.url}/datasets", json={"name": name, "domain": DOMAIN}
    ).raise_for_status()
    return name


@pytest.fixture(scope="module")
def other_domain_policy(store_server) -> int:
    body = {"domain": "ant-wind", "variant": 0, "architecture": {}, "weights": weights_b64()}
    return oneshot.post(f"{store_server.url}/policies", json=body).json()["id"]


def set_array(key: str, value: Callable[[dict], np.ndarray]) -> Callable[[dict, int], None]:
    def change(e: dict, _policy: int) -> None:
        e[key] = value(e)

    return change


def set_cell(key: str, index: tuple, value: float) -> Callable[[dict, int], None]:
    def change(e: dict, _policy: int) -> None:
        e[key] = e[key].copy()
        e[key][index] = value

    return change


def set_meta(key: str, value) -> Callable[[dict, int], None]:
    def change(e: dict, policy: int) -> None:
        e[key] = policy if value == "other-domain-policy" else value

    return change


# name: (change to the episode, change all three?, JSON detail, binary detail)
EPISODE_CASES = {
    "observation-width": (
        set_array("observations", lambda e: e["observations"][:, :7]),
        True,
        "observations: width 7",
        "observations: width 7, expected 8",
    ),
    "action-width": (
        set_array("actions", lambda e: np.zeros((6, 3))),
        True,
        "actions: width 3",
        "actions: width 3, expected 2",
    ),
    "observations-not-one-longer": (
        set_array("observations", lambda e: e["observations"][:-1]),
        False,
        "episodes[1].observations: 6 observations for 6",
        "observations: 20 rows",
    ),
    "rewards-shorter": (
        set_array("rewards", lambda e: e["rewards"][:-1]),
        False,
        "episodes[1].rewards: 5 rewards for 6 actions",
        "rewards: 17 rows",
    ),
    "zero-steps": (
        set_array("actions", lambda e: np.zeros((0, 2))),
        False,
        "episodes[1].actions: an episode needs at least one step",
        "episodes[1].actions: an episode needs at least one step",
    ),
    "nan-observation": (
        set_cell("observations", (2, 3), np.nan),
        False,
        "episodes[1].observations: NaN or infinity is not allowed (row 2)",
        "episodes[1].observations: NaN or infinity is not allowed (row 2)",
    ),
    "infinite-reward": (
        set_cell("rewards", (4,), -np.inf),
        False,
        "episodes[1].rewards: NaN or infinity",
        "episodes[1].rewards: NaN",
    ),
    "unknown-variant": (
        set_meta("variant", 99),
        False,
        "episodes[1].variant: unknown variant 99",
        "episodes[1].variant: unknown variant 99",
    ),
    "unknown-param": (
        set_meta("params", {"gravity": 9.8}),
        False,
        "episodes[1].params.gravity: unknown parameter",
        "episodes[1].params.gravity: unknown parameter",
    ),
    "nan-param": (
        set_meta("params", {"fluid_angle_deg": float("nan")}),
        False,
        "episodes[1].params.fluid_angle_deg",
        "episodes[1].params.fluid_angle_deg",
    ),
    "unknown-policy": (
        set_meta("policy", 10**9),
        False,
        "episodes[1].policy: unknown policy",
        "episodes[1].policy: unknown policy",
    ),
    "policy-of-another-domain": (
        set_meta("policy", "other-domain-policy"),
        False,
        "belongs to domain ant-wind",
        "belongs to domain ant-wind",
    ),
    "seed-not-an-integer": (
        set_meta("seed", "seven"),
        False,
        "episodes[1].seed",
        "episodes[1].seed: expected an integer",
    ),
}


@pytest.mark.parametrize("wire", ["json", "binary"])
@pytest.mark.parametrize("case", sorted(EPISODE_CASES))
def test_bad_episode_is_refused_and_nothing_is_stored(
    store_server, reader, dataset, other_domain_policy, case: str, wire: str
) -> None:
    change, change_all, json_detail, binary_detail = EPISODE_CASES[case]
    rng = np.random.default_rng(0)
    episodes = [episode(rng) for _ in range(3)]
    for e in episodes if change_all else episodes[1:2]:
        change(e, other_domain_policy)
    body, content_type = (
        (json_body(episodes), JSON) if wire == "json" else (binary_body(episodes), CONTENT_TYPE)
    )
    before = counts(reader, dataset)
    response = post(store_server.url, dataset, content_type, body)
    assert response.status_code == 422, response.text
    assert (json_detail if wire == "json" else binary_detail) in response.json()["detail"]
    assert counts(reader, dataset) == before


def test_the_good_batch_of_the_cases_is_accepted(store_server, reader, dataset) -> None:
    """The baseline of the cases above: unchanged, the same batch is stored."""
    rng = np.random.default_rng(0)
    for body, content_type in (
        (json_body([episode(rng) for _ in range(3)]), JSON),
        (binary_body([episode(rng) for _ in range(3)]), CONTENT_TYPE),
    ):
        response = post(store_server.url, dataset, content_type, body)
        assert response.status_code == 201, response.text
        assert len(response.json()["ids"]) == 3
    assert counts(reader, dataset)["dataset_episodes"] == 6


def empty_binary() -> bytes:
    header = {"format": "pandr.episodes", "version": 1, "episodes": []}
    tensors = {
        "observations": np.zeros((0, 8)),
        "actions": np.zeros((0, 2)),
        "rewards": np.zeros(0),
        "lengths": np.zeros(0, np.int64),
    }
    return safetensors.numpy.save(tensors, metadata={METADATA_KEY: json.dumps(header)})


BODY_CASES = {
    "empty-json-batch": (JSON, b'{"episodes": []}', 422, "episodes: the batch is empty"),
    "empty-binary-batch": (CONTENT_TYPE, empty_binary(), 422, "episodes: the batch is empty"),
    "malformed-json": (JSON, b'{"episodes": [', 422, "body: "),
    "json-without-episodes": (JSON, b'{"batch": []}', 422, "episodes: Field required"),
    "json-unknown-field": (
        JSON,
        json_body([{**episode(np.random.default_rng(1)), "colour": 1}]),
        422,
        "episodes[0].colour: Extra inputs are not permitted",
    ),
    "json-wrong-type": (
        JSON,
        b'{"episodes": [{"observations": "x", "actions": [], "rewards": []}]}',
        422,
        "episodes[0].observations: Input should be",
    ),
    "binary-garbage": (CONTENT_TYPE, b"\x00" * 3 + b"not safetensors", 422, "body: "),
    "binary-truncated": (
        CONTENT_TYPE,
        binary_body([episode(np.random.default_rng(2))])[:-40],
        422,
        "body: malformed safetensors",
    ),
    "binary-huge-header": (CONTENT_TYPE, struct.pack("<Q", 10**12) + b"{}", 422, "header size"),
    "binary-without-metadata": (
        CONTENT_TYPE,
        safetensors.numpy.save({"x": np.zeros(2)}),
        422,
        "metadata: the safetensors header lacks __metadata__.pandr",
    ),
    "text-plain": ("text/plain", b"hello", 415, "content-type: expected"),
    "octet-stream": ("application/octet-stream", empty_binary(), 415, "content-type"),
    "no-content-type": (None, b"{}", 415, "got 'none'"),
}


@pytest.mark.parametrize("case", sorted(BODY_CASES))
def test_bad_body_is_refused_and_nothing_is_stored(
    store_server, reader, dataset, case: str
) -> None:
    content_type, body, status, detail = BODY_CASES[case]
    before = counts(reader, dataset)
    response = post(store_server.url, dataset, content_type, body)
    assert response.status_code == status, response.text
    assert detail in response.json()["detail"]
    assert counts(reader, dataset) == before


def test_unknown_dataset_episode_and_bad_paging(store_server, reader, dataset) -> None:
    url = store_server.url
    before = counts(reader)
    response = post(url, "no-such-dataset", JSON, json_body([episode(np.random.default_rng(3))]))
    assert response.status_code == 404
    assert "dataset: no dataset named 'no-such-dataset'" in response.json()["detail"]
    assert counts(reader) == before
    for path in (
        "/datasets/no-such-dataset",
        "/datasets/no-such-dataset/summary",
        "/datasets/no-such-dataset/episodes",
        "/episodes/999999999",
    ):
        response = oneshot.get(url + path)
        assert response.status_code == 404, path
        assert response.json()["detail"].split(":")[0] in {"dataset", "episode"}
    for query, field in (
        ("limit=-1", "limit"),
        ("limit=x", "limit"),
        ("offset=-3", "offset"),
        ("variant=abc", "variant"),
    ):
        response = oneshot.get(f"{url}/datasets/{dataset}/episodes?{query}")
        assert response.status_code == 422, query
        assert response.json()["detail"].startswith(f"{field}: "), response.text


DATASET_CASES = {
    "unknown-domain": (
        {"name": "d-unknown-domain", "domain": "mars"},
        JSON,
        422,
        "domain: unknown domain 'mars'",
    ),
    "bad-name": ({"name": "has spaces", "domain": DOMAIN}, JSON, 422, "name: String should"),
    "missing-name": ({"domain": DOMAIN}, JSON, 422, "name: Field required"),
    "extra-field": ({"name": "d-extra", "domain": DOMAIN, "size": 3}, JSON, 422, "size: Extra"),
    "wrong-content-type": ({"name": "d-ct", "domain": DOMAIN}, "text/plain", 415, "content-type"),
}


@pytest.mark.parametrize("case", sorted(DATASET_CASES))
def test_bad_dataset_is_refused(store_server, reader, case: str) -> None:
    body, content_type, status, detail = DATASET_CASES[case]
    before = counts(reader)
    response = oneshot.post(
        f"{store_server.url}/datasets",
        content=json.dumps(body),
        headers={"content-type": content_type},
    )
    assert response.status_code == status, response.text
    assert detail in response.json()["detail"]
    assert counts(reader) == before


def test_duplicate_dataset_is_a_conflict(store_server, reader, dataset) -> None:
    before = counts(reader)
    response = oneshot.post(
        f"{store_server.url}/datasets", json={"name": dataset, "domain": DOMAIN}
    )
    assert response.status_code == 409
    assert response.json()["detail"] == f"name: a dataset named {dataset!r} already exists"
    assert counts(reader) == before


POLICY_CASES = {
    "weights-not-base64": ({"weights": "***"}, 422, "weights: not valid base64"),
    "weights-not-safetensors": (
        {"weights": base64.b64encode(b"pickle?").decode()},
        422,
        "weights: not a valid safetensors file",
    ),
    "weights-without-tensors": (
        {"weights": base64.b64encode(safetensors.numpy.save({})).decode()},
        422,
        "weights: the safetensors file holds no",
    ),
    "unknown-domain": ({"domain": "mars"}, 422, "domain: unknown domain"),
    "unknown-variant": ({"variant": 20}, 422, "variant: unknown variant 20"),
    "architecture-missing": ({"architecture": None}, 422, "architecture: "),
}


@pytest.mark.parametrize("case", sorted(POLICY_CASES))
def test_bad_policy_is_refused(store_server, reader, case: str) -> None:
    changes, status, detail = POLICY_CASES[case]
    body = {
        "domain": DOMAIN,
        "variant": 1,
        "architecture": {"hidden": [8]},
        "stats": {},
        "weights": weights_b64(),
    }
    body.update(changes)
    body = {k: v for k, v in body.items() if v is not None}
    before = counts(reader)
    response = oneshot.post(f"{store_server.url}/policies", json=body)
    assert response.status_code == status, response.text
    assert detail in response.json()["detail"]
    assert counts(reader) == before
