"""`Idempotency-Key` on `POST /datasets/{name}/episodes` and `POST /jobs`, in process on a
real SQLite file; and PandrClient's resend of an upload whose answer was lost, into the
same app. The races are tests/server/test_store_idempotency.py's, on both backends."""

from __future__ import annotations

import uuid

import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient

from client.api import PandrClient
from shared.codec import CONTENT_TYPE, encode_episodes
from tests.server.api.conftest import episode_json, make_dataset, make_episode
from tests.server.api.metrics_helpers import scrape, value

HEADER = "Idempotency-Key"


def binary_batch(seed: int, count: int = 3) -> bytes:
    rng = np.random.default_rng(seed)
    return encode_episodes([make_episode(rng) for _ in range(count)])


def post_batch(api: TestClient, body: bytes, key: str | None, dataset: str = "d") -> httpx.Response:
    headers = {"Content-Type": CONTENT_TYPE, **({HEADER: key} if key is not None else {})}
    return api.post(f"/datasets/{dataset}/episodes", content=body, headers=headers)


def stored(api: TestClient, dataset: str = "d") -> int:
    return api.get(f"/datasets/{dataset}").json()["episodes"]


def test_a_resend_after_a_lost_answer_gets_the_first_answer(api: TestClient) -> None:
    make_dataset(api)
    key, body = str(uuid.uuid4()), binary_batch(0)
    first = post_batch(api, body, key)
    assert first.status_code == 201, first.text
    assert "idempotent-replayed" not in first.headers
    again = post_batch(api, body, key)
    assert (again.status_code, again.content) == (201, first.content)
    assert again.headers["idempotent-replayed"] == "true"
    assert again.headers["content-type"] == "application/json"
    assert stored(api) == 3
    samples = scrape(api)
    assert value(samples, "pandr_episodes_ingested_total", format="binary") == 3
    assert (
        value(samples, "pandr_idempotent_replays_total", route="POST /datasets/{name}/episodes")
        == 1
    )


def test_json_uploads_take_the_key_too(api: TestClient) -> None:
    make_dataset(api)
    rng = np.random.default_rng(1)
    body = {"episodes": [episode_json(make_episode(rng)) for _ in range(2)]}
    answers = [
        api.post("/datasets/d/episodes", json=body, headers={HEADER: "json-key"}) for _ in range(2)
    ]
    assert [a.status_code for a in answers] == [201, 201]
    assert answers[0].json() == answers[1].json() and len(answers[0].json()["ids"]) == 2
    assert stored(api) == 2


def test_the_key_with_another_body_is_422_and_stores_nothing(api: TestClient) -> None:
    make_dataset(api)
    make_dataset(api, "e")
    key = str(uuid.uuid4())
    first = post_batch(api, binary_batch(2), key)
    assert first.status_code == 201
    for body, dataset in ((binary_batch(3), "d"), (binary_batch(2), "e")):
        refused = post_batch(api, body, key, dataset)
        assert refused.status_code == 422, refused.text
        assert refused.json()["detail"].startswith(f"{HEADER}: this key was first used")
    job = api.post(
        "/jobs",
        json={"dataset": "d", "algorithm": "pandr", "preset": "smoke"},
        headers={HEADER: key},
    )
    assert job.status_code == 422 and job.json()["detail"].startswith(f"{HEADER}: ")
    assert (stored(api), stored(api, "e")) == (3, 0)
    assert api.get("/jobs").json() == []
    assert post_batch(api, binary_batch(2), key).content == first.content  # still answered


def test_without_the_header_a_resend_stores_the_batch_again(api: TestClient) -> None:
    make_dataset(api)
    body = binary_batch(4)
    first, second = post_batch(api, body, None), post_batch(api, body, None)
    assert (first.status_code, second.status_code) == (201, 201)
    assert first.json() != second.json() and stored(api) == 6


@pytest.mark.parametrize("key", ["", "has space", "x" * 256, "tab\tinside", "ünïcode"])
def test_a_malformed_key_is_422_naming_the_header(api: TestClient, key: str) -> None:
    make_dataset(api)
    headers = {"Content-Type": CONTENT_TYPE, HEADER: key.encode("utf-8")}
    refused = api.post("/datasets/d/episodes", content=binary_batch(5), headers=headers)
    assert refused.status_code == 422, refused.text
    assert refused.json()["detail"].startswith(f"{HEADER}: ")
    assert stored(api) == 0


def test_a_refused_request_stores_no_key(api: TestClient) -> None:
    make_dataset(api)
    key = str(uuid.uuid4())
    bad = post_batch(api, b"not a batch", key)
    assert bad.status_code == 422 and bad.json()["detail"].startswith("body")
    assert post_batch(api, binary_batch(6), key).status_code == 201
    assert stored(api) == 3


def test_a_job_resend_gets_the_same_job(api: TestClient) -> None:
    make_dataset(api)
    post_batch(api, binary_batch(7), None)
    body = {"dataset": "d", "algorithm": "pandr", "preset": "smoke"}
    first = api.post("/jobs", json=body, headers={HEADER: "job-1"})
    assert first.status_code == 202, first.text
    again = api.post("/jobs", json=body, headers={HEADER: "job-1"})
    assert (again.status_code, again.content) == (202, first.content)
    assert again.headers["idempotent-replayed"] == "true"
    assert [job["id"] for job in api.get("/jobs").json()] == [first.json()["id"]]
    other = api.post("/jobs", json={**body, "seed": 1}, headers={HEADER: "job-1"})
    assert other.status_code == 422 and other.json()["detail"].startswith(f"{HEADER}: ")
    assert api.post("/jobs", json=body).status_code == 202  # no key: a second job
    assert len(api.get("/jobs").json()) == 2


def test_the_header_is_in_the_schema(api: TestClient) -> None:
    paths = api.get("/openapi.json").json()["paths"]
    for path in ("/datasets/{name}/episodes", "/jobs"):
        parameters = {p["name"]: p for p in paths[path]["post"]["parameters"]}
        assert parameters[HEADER]["in"] == "header" and not parameters[HEADER]["required"]


class LosesFirstAnswer(httpx.BaseTransport):
    """Hands each request to the in-process app, but drops the answer to the first POST of
    `path` on the floor, as a connection that broke after the server stored the batch."""

    def __init__(self, app_client: TestClient, path: str) -> None:
        self.app_client, self.path = app_client, path
        self.keys: list[str | None] = []

    def handle_request(self, request: httpx.Request) -> httpx.Response:
        request.read()
        answer = self.app_client.send(request)
        if request.method == "POST" and request.url.path == self.path:
            self.keys.append(request.headers.get(HEADER))
            if len(self.keys) == 1:
                raise httpx.ReadError("connection reset by peer", request=request)
        return httpx.Response(answer.status_code, headers=answer.headers, content=answer.content)


@pytest.mark.parametrize("binary", [True, False])
def test_the_client_resends_an_upload_whose_answer_was_lost(api: TestClient, binary: bool) -> None:
    make_dataset(api)
    transport = LosesFirstAnswer(api, "/datasets/d/episodes")
    rng = np.random.default_rng(8)
    with PandrClient(str(api.base_url), transport=transport) as client:
        ids = client.post_episodes("d", [make_episode(rng) for _ in range(4)], binary=binary)
        assert client.get_dataset("d")["episodes"] == 4
    assert len(transport.keys) == 2 and transport.keys[0] == transport.keys[1]
    assert uuid.UUID(transport.keys[0]).version == 4
    assert [e["id"] for e in api.get("/datasets/d/episodes").json()["episodes"]] == ids


def test_the_client_resends_a_job_whose_answer_was_lost(api: TestClient) -> None:
    make_dataset(api)
    post_batch(api, binary_batch(9), None)
    transport = LosesFirstAnswer(api, "/jobs")
    with PandrClient(str(api.base_url), transport=transport) as client:
        job = client.submit_job("d", "pandr", preset="smoke")
    assert [j["id"] for j in api.get("/jobs").json()] == [job["id"]]
    assert len(transport.keys) == 2 and transport.keys[0] == transport.keys[1]
