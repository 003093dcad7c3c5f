"""PandrClient's retries against a real loopback HTTP server that answers 503 first (or
drops the connection without an answer)."""

from __future__ import annotations

import json
import threading
import time
import uuid
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import numpy as np
import pytest

from benchmarks.live_server import free_port
from client.api import ApiError, PandrClient, ServerUnreachable


class Flaky(ThreadingHTTPServer):
    """Answers the first `busy` requests of each path with 503 Retry-After, then 200."""

    def __init__(self, busy: int, retry_after: str | None = "0") -> None:
        super().__init__(("127.0.0.1", 0), Handler)
        self.busy, self.retry_after = busy, retry_after
        self.seen: list[tuple[str, str, float]] = []
        self.keys: list[tuple[str, str | None]] = []  # (path, Idempotency-Key) per request
        self.drop = False  # close busy requests' connections without an answer instead

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.server_address[1]}"

    def requests(self, method: str, path: str) -> list[float]:
        return [at for m, p, at in self.seen if (m, p) == (method, path)]


class Handler(BaseHTTPRequestHandler):
    server: Flaky

    def _answer(self) -> None:
        length = int(self.headers.get("Content-Length") or 0)
        self.rfile.read(length)
        self.server.seen.append((self.command, self.path, time.monotonic()))
        self.server.keys.append((self.path, self.headers.get("Idempotency-Key")))
        busy = len(self.server.requests(self.command, self.path)) <= self.server.busy
        if busy and self.server.drop:
            self.close_connection = True  # the request arrived; its answer is lost
            return
        if busy:
            self.send_response(503)
            if self.server.retry_after is not None:
                self.send_header("Retry-After", self.server.retry_after)
            body = b'{"detail": "database: database is locked"}'
        else:
            self.send_response(200)
            body = json.dumps({"id": 1, "state": "running", "ids": [1]}).encode()
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    do_GET = do_POST = do_DELETE = _answer

    def log_message(self, *_args: object) -> None:
        pass


@pytest.fixture
def flaky(request: pytest.FixtureRequest) -> Iterator[Flaky]:
    server = Flaky(*getattr(request, "param", (1,)))
    # polled every 10 ms, not serve_forever's 0.5 s: shutdown() waits for the next poll
    thread = threading.Thread(target=server.serve_forever, args=(0.01,), daemon=True)
    thread.start()
    try:
        yield server
    finally:
        server.shutdown()
        server.server_close()


def test_a_get_answered_503_then_200_is_retried(flaky: Flaky) -> None:
    with PandrClient(flaky.url) as api:
        assert api.get_job(1)["state"] == "running"
        assert api.cancel_job(1)["id"] == 1
    assert len(flaky.requests("GET", "/jobs/1")) == 2
    assert len(flaky.requests("DELETE", "/jobs/1")) == 2


@pytest.mark.parametrize("flaky", [(1, "1")], indirect=True)
def test_retry_after_is_waited_for(flaky: Flaky) -> None:
    with PandrClient(flaky.url) as api:
        api.get_job(1)
    first, second = flaky.requests("GET", "/jobs/1")
    assert second - first >= 0.95


EPISODE = {"observations": np.zeros((2, 1)), "actions": np.zeros((1, 1)), "rewards": np.zeros(1)}


def keys_of(flaky: Flaky, path: str) -> list[str | None]:
    return [key for seen, key in flaky.keys if seen == path]


@pytest.mark.parametrize("binary", [True, False])
def test_uploads_and_job_submissions_are_retried_with_one_key_each(
    flaky: Flaky, binary: bool
) -> None:
    """Each request gets a fresh uuid4 key, and its retry the same one."""
    with PandrClient(flaky.url) as api:
        assert api.post_episodes("d", [EPISODE], binary=binary) == [1]
        assert api.post_episodes("e", [EPISODE], binary=binary) == [1]
        assert api.submit_job("d", "pandr")["id"] == 1
    for path in ("/datasets/d/episodes", "/datasets/e/episodes", "/jobs"):
        first, retry = keys_of(flaky, path)
        assert first == retry and uuid.UUID(first).version == 4, path
    assert (
        len(
            {
                keys_of(flaky, path)[0]
                for path in ("/datasets/d/episodes", "/datasets/e/episodes", "/jobs")
            }
        )
        == 3
    )


@pytest.mark.parametrize("flaky", [(1,)], indirect=True)
def test_a_lost_answer_to_an_upload_is_resent_with_its_key(flaky: Flaky) -> None:
    flaky.drop = True
    with PandrClient(flaky.url) as api:
        assert api.post_episodes("d", [EPISODE]) == [1]
        assert api.submit_job("d", "pandr")["id"] == 1
    for path in ("/datasets/d/episodes", "/jobs"):
        first, retry = keys_of(flaky, path)
        assert first is not None and first == retry


def test_each_chunk_of_a_long_upload_has_its_own_key(flaky: Flaky) -> None:
    flaky.busy = 0
    with PandrClient(flaky.url) as api:
        api.post_episodes("d", [EPISODE] * 3, max_request_bytes=1)
    keys = keys_of(flaky, "/datasets/d/episodes")
    assert len(keys) == 3 and len(set(keys)) == 3 and None not in keys


def test_other_posts_are_not_retried(flaky: Flaky) -> None:
    with PandrClient(flaky.url) as api:
        with pytest.raises(ApiError) as refused:
            api.create_dataset("d", "spaceship-charge")
        assert refused.value.status == 503
        with pytest.raises(ApiError):
            api.adapt(1, [[0.0]], z_e=[0.0])
    assert len(flaky.requests("POST", "/datasets")) == 1
    assert len(flaky.requests("POST", "/adapt")) == 1
    assert keys_of(flaky, "/datasets") == [None]


@pytest.mark.parametrize("flaky", [(1,)], indirect=True)
def test_a_lost_answer_to_another_post_is_not_resent(flaky: Flaky) -> None:
    flaky.drop = True
    with PandrClient(flaky.url) as api, pytest.raises(ServerUnreachable):
        api.create_dataset("d", "spaceship-charge")
    assert len(flaky.requests("POST", "/datasets")) == 1


@pytest.mark.parametrize("flaky", [(100,)], indirect=True)
def test_retries_are_bounded(flaky: Flaky) -> None:
    with PandrClient(flaky.url, retry_attempts=3) as api, pytest.raises(ApiError) as busy:
        api.get_job(1)
    assert busy.value.status == 503
    assert len(flaky.requests("GET", "/jobs/1")) == 3


def test_a_refused_connection_is_retried_then_named() -> None:
    url = f"http://127.0.0.1:{free_port()}"
    started = time.monotonic()
    with PandrClient(url, retry_attempts=3) as api, pytest.raises(ServerUnreachable) as down:
        api.list_jobs()
    assert str(down.value).startswith(f"cannot reach the server at {url}: ")
    assert time.monotonic() - started >= 0.1 + 0.2  # two backoffs: it did retry
