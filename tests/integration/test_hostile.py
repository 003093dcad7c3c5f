"""Hostile input against a real server, on every write operation: bodies over the limit,
deeply nested JSON, NaN and infinity, wrong shapes, wrong content types, truncated and
lying binary, names with path separators or SQL fragments. On SQLite and on Postgres.

Each case must get its 4xx naming the problem and change nothing; at the end the server
has logged no traceback and the database passes its integrity check. (The per-field
episode and policy checks are in test_store_bad_input.py; /adapt shapes that need a
trained model are in test_adaptation.py.)
"""

from __future__ import annotations

import base64
import json
import struct
from collections.abc import Iterator
from urllib.parse import quote

import httpx
import numpy as np
import pytest
import safetensors.numpy

from client.api import http_client
from shared.codec import CONTENT_TYPE, encode_episodes
from shared.domains import get_domain
from shared.schemas import MAX_JSON_DEPTH
from tests.conftest import Backend, LiveServer, ServerFactory

pytestmark = pytest.mark.slow

LIMIT = 1_000_000
DOMAIN = "spaceship-charge"
SPEC = get_domain(DOMAIN)
DATASET = "hostile"
JSON = "application/json"
WEIGHTS = safetensors.numpy.save({"w": np.ones(2, np.float32)})


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory, backend: Backend) -> Iterator[LiveServer]:
    factory = ServerFactory(tmp_path_factory.mktemp("hostile"), backend)
    try:
        live = factory(env={"PANDR_MAX_BODY_BYTES": str(LIMIT)})
        with live.client() as client:
            client.create_dataset(DATASET, DOMAIN)
            client.post_episodes(DATASET, [episode(np.random.default_rng(0))])
            client.create_policy(DOMAIN, 0, {"hidden": [4]}, WEIGHTS, name="hostile/p")
        yield live
    finally:
        factory.stop_all()


@pytest.fixture
def http(server: LiveServer) -> Iterator[httpx.Client]:
    with http_client(base_url=server.url, timeout=60) as client:
        yield client


def episode(rng: np.random.Generator, steps: int = 5) -> dict:
    return {
        "variant": 0,
        "params": {},
        "policy": None,
        "seed": int(rng.integers(1 << 30)),
        "observations": rng.standard_normal((steps + 1, SPEC.observation_dim)),
        "actions": rng.standard_normal((steps, SPEC.action_dim)),
        "rewards": rng.standard_normal(steps),
        "terminated": True,
        "truncated": False,
    }


def episode_json(steps: int = 2) -> dict:
    return {
        "observations": [[0.0] * SPEC.observation_dim] * (steps + 1),
        "actions": [[0.0] * SPEC.action_dim] * steps,
        "rewards": [0.0] * steps,
    }


def snapshot(http: httpx.Client) -> dict:
    """Every count a refused write could change."""
    datasets = http.get("/datasets").json()
    return {
        "datasets": sorted((d["name"], d["episodes"], d["transitions"]) for d in datasets),
        "policies": len(http.get("/policies").json()),
        "jobs": len(http.get("/jobs").json()),
        "adaptations": len(http.get("/adaptations").json()),
    }


@pytest.fixture(scope="module")
def carried(server: LiveServer) -> dict[str, dict]:
    """The closing snapshot of the test before on this server (under "counts"), where that
    test checked that it had changed nothing (`Unchanged.check`)."""
    return {}


@pytest.fixture(autouse=True)
def counts_before(carried: dict[str, dict]) -> dict | None:
    """The counts as this test starts where the test before ended by checking them (nothing
    else writes to this module's server), else None. Every test takes them out, so they
    reach the next test only through a test that checked them last."""
    return carried.pop("counts", None)


class Unchanged:
    """`snapshot` before the test's requests and `check()` after: equal. The snapshot before
    is the previous test's closing one where it carried it (`counts_before`): the same
    counts, four requests fewer."""

    def __init__(self, http: httpx.Client, carried: dict, before: dict | None) -> None:
        self.http, self.carried = http, carried
        self.before = before if before is not None else snapshot(http)

    def check(self, carry: bool = True) -> None:
        """The counts are as before; `carry`: nothing changes them before the test ends,
        so the next test starts from them instead of its own snapshot."""
        after = snapshot(self.http)
        assert after == self.before
        if carry:
            self.carried["counts"] = after


@pytest.fixture
def unchanged(http: httpx.Client, carried: dict, counts_before: dict | None) -> Unchanged:
    return Unchanged(http, carried, counts_before)


# A valid-looking body for each write operation (all fail later for want of a model or
# training data, which is not what these tests are about).
WRITES = {
    "/datasets": {"name": "hostile-new", "domain": DOMAIN},
    f"/datasets/{DATASET}/episodes": {"episodes": [episode_json()]},
    "/policies": {"domain": DOMAIN, "architecture": {}, "weights": "AAAA"},
    "/jobs": {"dataset": DATASET, "algorithm": "pandr", "preset": "smoke"},
    "/adapt": {"model": 1, "z_e": [0.0], "initial_states": [[0.0, 0.0]]},
    "/infer-context": {
        "model": 1,
        "context": {
            "observations": [[0.0, 0.0]],
            "actions": [[0.0, 0.0]],
            "rewards": [0.0],
            "next_observations": [[0.0, 0.0]],
        },
    },
    "/adaptations/1/outcome": {"returns": [1.0]},
}


@pytest.mark.parametrize("path", sorted(WRITES))
def test_a_body_over_the_limit_gets_413(
    http: httpx.Client, unchanged: Unchanged, path: str
) -> None:
    padding = "x" * (LIMIT + 1)
    body = json.dumps({**WRITES[path], "padding": padding}).encode()
    declared = http.post(path, content=body, headers={"content-type": JSON})
    chunks = (body[i : i + 65_536] for i in range(0, len(body), 65_536))
    streamed = http.post(path, content=chunks, headers={"content-type": JSON})
    for response in (declared, streamed):
        assert response.status_code == 413, (path, response.text)
        assert response.json()["detail"].startswith(
            f"body: the request body exceeds the limit of {LIMIT} bytes"
        )
    unchanged.check()


def test_oversized_episode_batches_and_policies_get_413_and_store_nothing(
    http: httpx.Client,
) -> None:
    """Binary and JSON episode batches and a policy over the limit, declared or streamed
    in chunks without a length: 413, nothing stored; a batch under the limit is stored."""
    name = "oversized"
    assert http.post("/datasets", json={"name": name, "domain": DOMAIN}).status_code == 201
    path, summary = f"/datasets/{name}/episodes", f"/datasets/{name}/summary"
    rng = np.random.default_rng(4)
    small = encode_episodes([episode(rng, steps=50)])
    large = encode_episodes([episode(rng, steps=10_000) for _ in range(3)])
    large_json = json.dumps({"episodes": [episode_json(steps=50_000)]}).encode()
    policy = json.dumps({"domain": DOMAIN, "architecture": {}, "weights": "A" * LIMIT}).encode()
    assert len(small) < LIMIT < min(len(large), len(large_json), len(policy))
    before = (snapshot(http), http.get(summary).json())

    declared = http.post(path, content=large, headers={"content-type": CONTENT_TYPE})
    chunks = (large[i : i + 16_384] for i in range(0, len(large), 16_384))
    streamed = http.post(path, content=chunks, headers={"content-type": CONTENT_TYPE})
    as_json = http.post(path, content=large_json, headers={"content-type": JSON})
    policy_chunks = (policy[i : i + 8192] for i in range(0, len(policy), 8192))
    policy_streamed = http.post("/policies", content=policy_chunks, headers={"content-type": JSON})
    for response in (declared, streamed, as_json, policy_streamed):
        assert response.status_code == 413, response.text
        assert response.json()["detail"].startswith(
            f"body: the request body exceeds the limit of {LIMIT} bytes"
        )
    assert (snapshot(http), http.get(summary).json()) == before
    assert http.post(path, content=small, headers={"content-type": CONTENT_TYPE}).status_code == 201


@pytest.mark.parametrize("path", sorted(WRITES))
@pytest.mark.parametrize("shape", ["list", "object"])
def test_deeply_nested_json_gets_422(
    http: httpx.Client, unchanged: Unchanged, path: str, shape: str
) -> None:
    depth = 100_000
    nested = "[" * depth + "]" * depth if shape == "list" else '{"a":' * depth + "1" + "}" * depth
    response = http.post(path, content=nested, headers={"content-type": JSON})
    assert response.status_code == 422, response.text
    assert response.json()["detail"].startswith("body: "), response.text
    unchanged.check()


def nested(depth: int) -> dict:
    value: dict = {"leaf": 1}
    for _ in range(depth - 1):
        value = {"a": value}
    return value


@pytest.mark.parametrize(
    ("path", "field"), [("/policies", "architecture"), ("/policies", "stats"), ("/jobs", "config")]
)
def test_free_form_json_fields_cap_their_nesting(
    http: httpx.Client, unchanged: Unchanged, path: str, field: str
) -> None:
    """A deep object that parses could be stored, and then break every list that shows it."""
    body = {**WRITES[path], field: nested(MAX_JSON_DEPTH + 1)}
    response = http.post(path, json=body)
    assert response.status_code == 422, response.text
    assert response.json()["detail"].startswith(f"{field}: "), response.text
    assert f"nested deeper than {MAX_JSON_DEPTH} levels" in response.json()["detail"]
    unchanged.check()


def test_nesting_within_the_cap_is_stored_and_served(http: httpx.Client) -> None:
    body = {
        "domain": DOMAIN,
        "architecture": nested(MAX_JSON_DEPTH),
        "name": "deep-ok",
        "weights": base64.b64encode(WEIGHTS).decode(),
    }
    created = http.post("/policies", json=body)
    assert created.status_code == 201, created.text
    assert http.get(f"/policies/{created.json()['id']}").json()["architecture"] == nested(
        MAX_JSON_DEPTH
    )
    assert http.get("/policies").status_code == 200


NON_FINITE = ["NaN", "Infinity", "-Infinity", "1e999"]
# (path, JSON body with one number replaced by @, the field the answer names)
NON_FINITE_CASES = {
    "policy-stats": (
        "/policies",
        '{"domain": "spaceship-charge", "architecture": {}, "stats": {"r": @}, "weights": "AAAA"}',
        "stats",
    ),
    "policy-architecture": (
        "/policies",
        '{"domain": "spaceship-charge", "architecture": {"w": [1, @]}, "weights": "AAAA"}',
        "architecture",
    ),
    "job-config": (
        "/jobs",
        '{"dataset": "hostile", "algorithm": "pandr", "preset": "smoke", '
        '"config": {"adapt_lr": @}}',
        "config",
    ),
    "adapt-z_e": ("/adapt", '{"model": 1, "z_e": [0, @], "initial_states": [[0, 0]]}', "z_e"),
    "adapt-initial-states": (
        "/adapt",
        '{"model": 1, "z_e": [0], "initial_states": [[0, @]]}',
        "initial_states[0][1]",
    ),
    "adapt-lr": ("/adapt", '{"model": 1, "z_e": [0], "initial_states": [[0, 0]], "lr": @}', "lr"),
    "infer-context-rewards": (
        "/infer-context",
        '{"model": 1, "context": {"observations": '
        '[[0, 0]], "actions": [[0, 0]], "rewards": [@], '
        '"next_observations": [[0, 0]]}}',
        "context.rewards[0]",
    ),
    "outcome-returns": ("/adaptations/1/outcome", '{"returns": [1, @]}', "returns[1]"),
    "episode-rewards": (
        f"/datasets/{DATASET}/episodes",
        '{"episodes": [{"observations": [[0, 0], [0, 0]], "actions": [[0, 0]], "rewards": [@]}]}',
        "episodes[0].rewards",
    ),
}


@pytest.mark.parametrize("token", NON_FINITE)
@pytest.mark.parametrize("case", sorted(NON_FINITE_CASES))
def test_nan_and_infinity_get_422(
    http: httpx.Client, unchanged: Unchanged, case: str, token: str
) -> None:
    path, template, field = NON_FINITE_CASES[case]
    response = http.post(path, content=template.replace("@", token), headers={"content-type": JSON})
    assert response.status_code == 422, response.text
    assert response.json()["detail"].startswith(f"{field}"), response.text
    unchanged.check()


@pytest.mark.parametrize("path", sorted(WRITES))
@pytest.mark.parametrize(
    "body", [b"", b'{"model": 1,', b"{'model': 1}", b'{"model": 1}}', b"\xff\xfe{}"]
)
def test_malformed_or_empty_json_gets_422_naming_the_body(
    http: httpx.Client, unchanged: Unchanged, path: str, body: bytes
) -> None:
    response = http.post(path, content=body, headers={"content-type": JSON})
    assert response.status_code == 422, response.text
    assert response.json()["detail"].startswith("body: "), response.text
    unchanged.check()


@pytest.mark.parametrize("path", sorted(WRITES))
@pytest.mark.parametrize("body", ["[1, 2]", '"text"', "null", "17", "{}", '{"episodes": {}}'])
def test_wrong_shapes_get_422(
    http: httpx.Client, unchanged: Unchanged, path: str, body: str
) -> None:
    response = http.post(path, content=body, headers={"content-type": JSON})
    assert response.status_code == 422, response.text
    assert ": " in response.json()["detail"]
    unchanged.check()


def test_wrong_shapes_inside_a_body_get_422(http: httpx.Client, unchanged: Unchanged) -> None:
    cases = [
        ("/adapt", {**WRITES["/adapt"], "initial_states": [0.0, 0.0]}, "initial_states[0]"),
        ("/adapt", {**WRITES["/adapt"], "initial_states": []}, "initial_states"),
        ("/adapt", {**WRITES["/adapt"], "z_e": {"x": 1}}, "z_e"),
        ("/infer-context", {"model": 1, "context": [[0.0]]}, "context"),
        ("/adaptations/1/outcome", {"returns": [[1.0]]}, "returns[0]"),
        ("/adaptations/1/outcome", {"returns": []}, "returns"),
        ("/jobs", {**WRITES["/jobs"], "config": [1, 2]}, "config"),
        ("/policies", {**WRITES["/policies"], "architecture": [1]}, "architecture"),
        (
            f"/datasets/{DATASET}/episodes",
            {"episodes": [{**episode_json(), "rewards": [[0.0]]}]},
            "episodes[0].rewards[0]",
        ),
    ]
    for path, body, field in cases:
        response = http.post(path, json=body)
        assert response.status_code == 422, (path, body, response.text)
        assert response.json()["detail"].startswith(field), (path, response.text)
    unchanged.check()


# The JSON-only store routes and the two adaptation POSTs (JSONBodyRoute) check the declared
# type (415); the job and outcome routes let FastAPI parse JSON bodies only, so anything
# else is not an object to them (422).
CONTENT_TYPE_STATUS = {
    "/datasets": 415,
    f"/datasets/{DATASET}/episodes": 415,
    "/policies": 415,
    "/jobs": 422,
    "/adapt": 415,
    "/infer-context": 415,
    "/adaptations/1/outcome": 422,
}


@pytest.mark.parametrize("path", sorted(WRITES))
@pytest.mark.parametrize(
    "content_type",
    [
        "text/plain",
        "application/x-www-form-urlencoded",
        "multipart/form-data; boundary=x",
        "application/xml",
        None,
    ],
)
def test_wrong_content_types_are_refused(
    http: httpx.Client, unchanged: Unchanged, path: str, content_type: str | None
) -> None:
    headers = {"content-type": content_type} if content_type else {}
    response = http.post(path, content=json.dumps(WRITES[path]), headers=headers)
    assert response.status_code == CONTENT_TYPE_STATUS[path], response.text
    unchanged.check()


def test_binary_and_json_swapped_are_refused(http: httpx.Client, unchanged: Unchanged) -> None:
    path = f"/datasets/{DATASET}/episodes"
    binary = encode_episodes([episode(np.random.default_rng(1))])
    as_json = http.post(path, content=binary, headers={"content-type": JSON})
    as_binary = http.post(
        path, content=json.dumps(WRITES[path]), headers={"content-type": CONTENT_TYPE}
    )
    for response in (as_json, as_binary):
        assert response.status_code == 422, response.text
        assert response.json()["detail"].startswith("body: "), response.text
    unchanged.check()


def raw_safetensors(header: dict, data: bytes) -> bytes:
    encoded = json.dumps(header).encode()
    return struct.pack("<Q", len(encoded)) + encoded + data


def valid_parts(batch: bytes) -> tuple[dict, bytes]:
    (size,) = struct.unpack("<Q", batch[:8])
    return json.loads(batch[8 : 8 + size]), batch[8 + size :]


def lying_binaries(batch: bytes) -> dict[str, bytes]:
    header, data = valid_parts(batch)

    def changed(name: str, **info) -> bytes:
        return raw_safetensors({**header, name: {**header[name], **info}}, data)

    start, end = header["lengths"]["data_offsets"]
    return {
        "header-size-beyond-body": struct.pack("<Q", len(batch)) + batch[8:],
        "offsets-beyond-buffer": changed("rewards", data_offsets=[0, len(data) + 800]),
        "shape-disagrees-with-offsets": changed("observations", shape=[3, SPEC.observation_dim]),
        "wrong-dtype": changed("rewards", dtype="F32"),
        "negative-lengths": raw_safetensors(
            header,
            data[:start]
            + struct.pack(f"<{(end - start) // 8}q", *([-5] * ((end - start) // 8)))
            + data[end:],
        ),
        "header-not-an-object": raw_safetensors([], b""),  # type: ignore[arg-type]
        "metadata-not-a-string": raw_safetensors({**header, "__metadata__": {"pandr": 3}}, data),
    }


def test_truncated_binary_is_refused_at_every_cut(http: httpx.Client, unchanged: Unchanged) -> None:
    path = f"/datasets/{DATASET}/episodes"
    rng = np.random.default_rng(2)
    batch = encode_episodes([episode(rng) for _ in range(3)])
    (header_size,) = struct.unpack("<Q", batch[:8])
    cuts = sorted(
        {
            0,
            1,
            7,
            8,
            9,
            8 + header_size // 2,
            8 + header_size - 1,
            8 + header_size,
            8 + header_size + 1,
            (8 + header_size + len(batch)) // 2,
            len(batch) - 8,
            len(batch) - 1,
        }
    )
    for cut in cuts:
        response = http.post(path, content=batch[:cut], headers={"content-type": CONTENT_TYPE})
        assert response.status_code == 422, (cut, response.text)
        assert response.json()["detail"].startswith(("body: ", "metadata")), (cut, response.text)
    for case, body in lying_binaries(batch).items():
        response = http.post(path, content=body, headers={"content-type": CONTENT_TYPE})
        assert response.status_code == 422, (case, response.text)
    unchanged.check(carry=False)  # the whole batch is stored next
    whole = http.post(path, content=batch, headers={"content-type": CONTENT_TYPE})
    assert whole.status_code == 201, whole.text


HOSTILE_NAMES = [
    "a/b",
    "../../etc/passwd",
    "..",
    "a\\b",
    "x'; DROP TABLE datasets; --",
    'x" OR "1"="1',
    "a\x00b",
    "%2e%2e%2f",
    "name with spaces",
    "-leading-dash",
    "é",
    "a" * 129,
]


def test_dataset_names_with_separators_or_sql_are_refused(
    http: httpx.Client, unchanged: Unchanged
) -> None:
    for name in HOSTILE_NAMES:
        response = http.post("/datasets", json={"name": name, "domain": DOMAIN})
        assert response.status_code == 422, (name, response.text)
        assert response.json()["detail"].startswith("name: "), name
        job = http.post("/jobs", json={**WRITES["/jobs"], "dataset": name})
        assert job.status_code == 422, (name, job.text)
    unchanged.check()


def test_hostile_names_in_paths_and_queries_find_nothing(http: httpx.Client) -> None:
    for name in HOSTILE_NAMES:
        for suffix in ("", "/summary", "/episodes"):
            response = http.get(f"/datasets/{quote(name, safe='')}{suffix}")
            assert response.status_code in (404, 422), (name, suffix, response.text)
        for query in ({"dataset": name}, {"domain": name}, {"algorithm": name}):
            assert http.get("/models", params=query).json() == [], (name, query)
        assert http.get("/policies", params={"domain": name}).status_code == 422
    for query in (
        "variant=1%20OR%201%3D1",
        "policy=1;DROP%20TABLE%20episodes",
        "limit=1e3",
        "offset=-1",
    ):
        response = http.get(f"/datasets/{DATASET}/episodes?{query}")
        assert response.status_code == 422, (query, response.text)
    assert http.get(f"/datasets/{DATASET}/summary").json()["episodes"] >= 1


def test_sql_fragments_in_free_text_are_stored_as_text(http: httpx.Client) -> None:
    name = "p'); DROP TABLE policies; --"
    architecture = {"k'; DELETE FROM datasets; --": 'v" OR 1=1', "../../x": ["/etc/passwd"]}
    created = http.post(
        "/policies",
        json={
            "domain": DOMAIN,
            "name": name,
            "architecture": architecture,
            "weights": base64.b64encode(WEIGHTS).decode(),
        },
    )
    assert created.status_code == 201, created.text
    stored = http.get(f"/policies/{created.json()['id']}").json()
    assert (stored["name"], stored["architecture"]) == (name, architecture)
    description = "'; DROP TABLE episodes; --"
    dataset = http.post(
        "/datasets", json={"name": "sql-text", "domain": DOMAIN, "description": description}
    )
    assert dataset.json()["description"] == description
    assert http.get(f"/datasets/{DATASET}/summary").json()["episodes"] >= 1


def test_nul_in_free_text_is_refused_on_every_backend(
    http: httpx.Client, unchanged: Unchanged
) -> None:
    """Postgres text cannot hold U+0000 (SQLite's can): refused alike, naming the field."""
    dataset = http.post(
        "/datasets", json={"name": "nul-text", "domain": DOMAIN, "description": "a\x00b"}
    )
    assert dataset.status_code == 422 and dataset.json()["detail"].startswith("description: ")
    policy = http.post(
        "/policies",
        json={
            "domain": DOMAIN,
            "name": "p\x00",
            "architecture": {},
            "weights": base64.b64encode(WEIGHTS).decode(),
        },
    )
    assert policy.status_code == 422 and policy.json()["detail"].startswith("name: ")
    assert http.get("/models", params={"dataset": "a\x00b"}).json() == []
    unchanged.check()


def test_the_server_took_it_all_without_a_traceback(
    server: LiveServer, backend: Backend, http: httpx.Client
) -> None:
    """Run last in this module: after every case above, nothing crashed or broke."""
    assert http.get("/health").json() == {"status": "ok"}
    assert "Traceback" not in server.log()
    backend.check_integrity(server)
