"""PandrClient's retries against a real loopback HTTP server that answers 503 first."""

from __future__ import annotations

import json
import threading
import time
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
        if len(self.server.requests(self.command, self.path)) <= self.server.busy:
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
    thread = threading.Thread(target=server.serve_forever, daemon=True)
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


def test_uploads_and_job_submissions_are_not_retried(flaky: Flaky) -> None:
    episode = {"observations": np.zeros((2, 1)), "actions": np.zeros((1, 1)),
               "rewards": np.zeros(1)}
    with PandrClient(flaky.url) as api:
        with pytest.raises(ApiError) as refused:
            api.post_episodes("d", [episode])
        assert refused.value.status == 503
        with pytest.raises(ApiError):
            api.submit_job("d", "pandr")
    assert len(flaky.requests("POST", "/datasets/d/episodes")) == 1
    assert len(flaky.requests("POST", "/jobs")) == 1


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
