"""A typed httpx wrapper over the pandr server's HTTP API (docs/api.md).

Methods return the JSON the server sends (dicts and lists, wire field names, e.g.
`"return"`), except where noted: ids as ints, episodes as dicts of float64 numpy
arrays, weights as bytes. Any 4xx/5xx answer raises ApiError(status, detail); no answer at
all (refused, timed out) raises ServerUnreachable(url, reason).

Retries (stamina, capped exponential backoff): a connection that never opened is retried
for every request (nothing was sent); a 503 (the server's "database busy", with
Retry-After) and a dropped connection or lost answer are retried only for requests that
change nothing or are safe to repeat: GET, HEAD, DELETE (cancelling twice cancels once),
POST /infer-context (computes, stores nothing), and the episode uploads and job
submissions, which send an `Idempotency-Key` (a fresh uuid4 per request, or for
`client import` one derived from the body, kept across its retries): the server answers a
resend with its first answer and stores nothing twice.
The other POSTs (/datasets, /policies, /adapt, outcomes) are not retried on 503 or a
dropped connection (docs/client.md).
"""

from __future__ import annotations

import base64
import functools
import hashlib
import os
import ssl
import uuid
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import httpx
import numpy as np
import stamina

from client.errors import ApiError, ServerUnreachable
from shared.codec import CONTENT_TYPE, decode_episodes, encode_episodes

DEFAULT_URL = "http://127.0.0.1:8000"
DEFAULT_TIMEOUT_S = 60.0
RETRY_ATTEMPTS = 4
RETRY_TIMEOUT_S = 30.0
RETRY_AFTER_MAX_S = 10.0
"""A server's Retry-After is honoured up to this many seconds."""
_SAFE_METHODS = {"GET", "HEAD", "OPTIONS", "DELETE"}
_SAFE_POSTS = {"/infer-context"}
IDEMPOTENCY_HEADER = "Idempotency-Key"
DEFAULT_REQUEST_BYTES = 16 * 1024 * 1024
"""post_episodes splits a list into requests of about this many bytes of arrays each."""

Json = dict[str, Any]

__all__ = ["ApiError", "PandrClient", "ServerUnreachable", "http_client", "parse_server_timing"]


@functools.cache
def tls_context() -> ssl.SSLContext:
    """One TLS context per process, built as httpx builds its own (certifi, or
    SSL_CERT_FILE / SSL_CERT_DIR as they were at the first call). httpx loads the CA bundle
    afresh for every Client, about 40-50 ms of CPU here, even for plain http:// URLs."""
    return httpx.create_ssl_context()


def http_client(**kwargs: Any) -> httpx.Client:
    """An httpx.Client on the process's TLS context (`httpx.Client`'s arguments)."""
    return httpx.Client(verify=tls_context(), **kwargs)


class PandrClient:
    def __init__(
        self,
        base_url: str = DEFAULT_URL,
        token: str | None = None,
        timeout: float = DEFAULT_TIMEOUT_S,
        transport: httpx.BaseTransport | None = None,
        retry_attempts: int = RETRY_ATTEMPTS,
    ) -> None:
        token = token if token is not None else os.environ.get("PANDR_TOKEN") or None
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self.base_url = base_url.rstrip("/")
        self.retry_attempts = retry_attempts
        self._http = http_client(
            base_url=self.base_url, headers=headers, timeout=timeout, transport=transport
        )

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> PandrClient:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    # Health and catalogue

    def health(self) -> Json:
        return self._json("GET", "/health")

    def ready(self) -> Json:
        return self._json("GET", "/ready")

    def domains(self) -> list[Json]:
        return self._json("GET", "/domains")

    # Datasets

    def create_dataset(self, name: str, domain: str, description: str | None = None) -> Json:
        body = {"name": name, "domain": domain, "description": description}
        return self._json("POST", "/datasets", json=body)

    def get_or_create_dataset(self, name: str, domain: str, description: str | None = None) -> Json:
        """The dataset `name`, created if missing; ValueError if it has another domain."""
        try:
            return self.create_dataset(name, domain, description)
        except ApiError as error:
            if error.status != 409:
                raise
        dataset = self.get_dataset(name)
        if dataset["domain"] != domain:
            raise ValueError(
                f"dataset {name!r} belongs to domain {dataset['domain']!r}, not {domain!r}"
            )
        return dataset

    def get_dataset(self, name: str) -> Json:
        return self._json("GET", f"/datasets/{name}")

    def list_datasets(self) -> list[Json]:
        return self._json("GET", "/datasets")

    def dataset_summary(self, name: str) -> Json:
        return self._json("GET", f"/datasets/{name}/summary")

    # Episodes

    def post_episodes(
        self,
        dataset: str,
        episodes: Sequence[Mapping[str, Any]],
        binary: bool = True,
        max_request_bytes: int = DEFAULT_REQUEST_BYTES,
        content_keys: bool = False,
    ) -> list[int]:
        """Store EPISODE dicts; returns their ids in order.

        Lists larger than `max_request_bytes` of arrays go as several requests, one after
        the other, each stored in its own transaction: if one is refused, the earlier ones
        stay stored. In binary, the next request is encoded while the current one is sent.
        Each request carries an Idempotency-Key of its own, kept across its retries: a
        request whose answer was lost is resent, and the server answers the resend with
        the ids it stored the first time instead of storing the batch again.
        With `content_keys` (binary only) a request's key is the sha256 of the dataset's
        name and the request's body instead of a random one, so that the same upload
        sent again later (`client import` run twice) is answered the same way.
        """
        if content_keys and not binary:
            raise ValueError("content_keys: only binary uploads derive their keys")
        chunks = list(_chunks(episodes, max_request_bytes))
        path = f"/datasets/{dataset}/episodes"
        if not binary:
            ids: list[int] = []
            for chunk in chunks:
                body = {"episodes": [_episode_json(e) for e in chunk]}
                ids.extend(self._keyed_json("POST", path, json=body)["ids"])
            return ids
        key_of = _content_key(dataset) if content_keys else _random_key
        return self._post_binary_chunks(path, chunks, key_of)

    def _post_binary_chunks(
        self, path: str, chunks: list[list[Mapping[str, Any]]], key_of: Callable[[bytes], str]
    ) -> list[int]:
        if len(chunks) == 1:
            return self._post_binary(path, encode_episodes(chunks[0]), key_of)
        ids: list[int] = []
        with ThreadPoolExecutor(1, thread_name_prefix="pandr-encode") as encoder:
            pending = encoder.submit(encode_episodes, chunks[0])
            for index in range(len(chunks)):
                content = pending.result()
                if index + 1 < len(chunks):
                    pending = encoder.submit(encode_episodes, chunks[index + 1])
                ids.extend(self._post_binary(path, content, key_of))
        return ids

    def _post_binary(self, path: str, content: bytes, key_of: Callable[[bytes], str]) -> list[int]:
        headers = {"Content-Type": CONTENT_TYPE}
        return self._keyed_json(
            "POST", path, content=content, headers=headers, key=key_of(content)
        )["ids"]

    def list_episodes(
        self,
        dataset: str,
        variant: int | None = None,
        policy: int | None = None,
        limit: int | None = None,
        offset: int | None = None,
    ) -> Json:
        """One page: `{"total", "limit", "offset", "episodes": [metadata, ...]}`."""
        params = {
            key: value
            for key, value in (
                ("variant", variant),
                ("policy", policy),
                ("limit", limit),
                ("offset", offset),
            )
            if value is not None
        }
        return self._json("GET", f"/datasets/{dataset}/episodes", params=params)

    def iter_episodes(
        self, dataset: str, variant: int | None = None, policy: int | None = None, page: int = 1000
    ) -> Iterator[Json]:
        """Every episode's metadata, page by page."""
        offset = 0
        while True:
            answer = self.list_episodes(dataset, variant, policy, limit=page, offset=offset)
            yield from answer["episodes"]
            offset += len(answer["episodes"])
            if not answer["episodes"] or offset >= answer["total"]:
                return

    def get_episode(self, episode_id: int, binary: bool = False) -> Json:
        """EPISODE with float64 arrays, plus its `id`."""
        if binary:
            response = self._request(
                "GET", f"/episodes/{episode_id}", headers={"Accept": CONTENT_TYPE}
            )
            (episode,) = decode_episodes(response.content)
            return {"id": episode_id, **episode}
        answer = self._json("GET", f"/episodes/{episode_id}")
        episode = {
            key: answer[key]
            for key in ("variant", "params", "policy", "seed", "terminated", "truncated")
        }
        for key in ("observations", "actions", "rewards"):
            episode[key] = np.asarray(answer[key], dtype=np.float64)
        return {"id": episode_id, **episode}

    # Collector policies

    def create_policy(
        self,
        domain: str,
        variant: int | None,
        architecture: Mapping[str, Any],
        weights: bytes,
        stats: Mapping[str, Any] | None = None,
        name: str | None = None,
    ) -> int:
        """Upload a collector policy; `weights` are safetensors bytes. Returns its id."""
        body = {
            "domain": domain,
            "variant": variant,
            "name": name,
            "architecture": dict(architecture),
            "stats": dict(stats or {}),
            "weights": base64.b64encode(weights).decode("ascii"),
        }
        return int(self._json("POST", "/policies", json=body)["id"])

    def list_policies(self, domain: str | None = None) -> list[Json]:
        params = {"domain": domain} if domain is not None else {}
        return self._json("GET", "/policies", params=params)

    def get_policy(self, policy_id: int) -> Json:
        return self._json("GET", f"/policies/{policy_id}")

    def get_policy_weights(self, policy_id: int) -> bytes:
        return self._request("GET", f"/policies/{policy_id}/weights").content

    # Training jobs and models

    def submit_job(
        self,
        dataset: str,
        algorithm: str,
        seed: int = 0,
        preset: str = "bench",
        config: Mapping[str, Any] | None = None,
    ) -> Json:
        """Queue a training job (202, the job as queued). The request carries an
        Idempotency-Key, kept across its retries, so a resend after a lost answer gets
        the same job back instead of queueing a second one."""
        body = {
            "dataset": dataset,
            "algorithm": algorithm,
            "seed": seed,
            "preset": preset,
            "config": dict(config or {}),
        }
        return self._keyed_json("POST", "/jobs", json=body)

    def get_job(self, job_id: int) -> Json:
        return self._json("GET", f"/jobs/{job_id}")

    def list_jobs(self, state: str | None = None) -> list[Json]:
        return self._json("GET", "/jobs", params={"state": state} if state else {})

    def cancel_job(self, job_id: int) -> Json:
        return self._json("DELETE", f"/jobs/{job_id}")

    def list_models(
        self, domain: str | None = None, dataset: str | None = None, algorithm: str | None = None
    ) -> list[Json]:
        params = {
            k: v
            for k, v in (("domain", domain), ("dataset", dataset), ("algorithm", algorithm))
            if v is not None
        }
        return self._json("GET", "/models", params=params)

    def get_model(self, model_id: int) -> Json:
        return self._json("GET", f"/models/{model_id}")

    def get_model_weights(self, model_id: int) -> bytes:
        return self._request("GET", f"/models/{model_id}/weights").content

    # Adaptation

    def get_decoder(self, model_id: int) -> bytes:
        """The model's policy decoder: safetensors with its JSON config in the metadata."""
        return self._request("GET", f"/models/{model_id}/decoder").content

    def get_value(self, model_id: int) -> bytes:
        """The model's value function (every head): safetensors with its JSON config in the
        metadata; a 409 ApiError for a model with a quadratic value (pdvf)."""
        return self._request("GET", f"/models/{model_id}/value").content

    def infer_context(
        self, model: int, context: Mapping[str, Any], domain: str | None = None
    ) -> Json:
        body = {"model": model, "domain": domain, "context": _context_json(context)}
        return self._json("POST", "/infer-context", json=body)

    def adapt(
        self,
        model: int,
        initial_states: Any,
        z_e: Sequence[float] | None = None,
        context: Mapping[str, Any] | None = None,
        domain: str | None = None,
        **options: Any,
    ) -> Json:
        """`POST /adapt`; options: steps, lr, starts, init, record_every, seed."""
        body: Json = {
            "model": model,
            "domain": domain,
            "initial_states": np.asarray(initial_states, np.float64).tolist(),
            **{k: v for k, v in options.items() if v is not None},
        }
        if z_e is not None:
            body["z_e"] = [float(v) for v in z_e]
        if context is not None:
            body["context"] = _context_json(context)
        return self._json("POST", "/adapt", json=body)

    def record_outcome(
        self, adaptation: int, returns: Sequence[float], selection: str = "predicted"
    ) -> Json:
        body = {"returns": [float(r) for r in returns], "selection": selection}
        return self._json("POST", f"/adaptations/{adaptation}/outcome", json=body)

    def list_adaptations(self, model: int | None = None) -> list[Json]:
        return self._json("GET", "/adaptations", params={"model": model} if model else {})

    # Plumbing

    def _json(self, method: str, path: str, **kwargs: Any) -> Any:
        return self._request(method, path, **kwargs).json()

    def _keyed_json(
        self,
        method: str,
        path: str,
        headers: Mapping[str, str] | None = None,
        key: str | None = None,
        **kwargs: Any,
    ) -> Any:
        """`_json` with an Idempotency-Key (`key`, or a fresh random one), the same for
        every retry of the request, which makes the request safe to retry."""
        keyed = {**(headers or {}), IDEMPOTENCY_HEADER: key or _random_key(b"")}
        return self._request(method, path, headers=keyed, keyed=True, **kwargs).json()

    def _request(
        self, method: str, path: str, keyed: bool = False, **kwargs: Any
    ) -> httpx.Response:
        retry = _retry_hook(
            keyed or method in _SAFE_METHODS or (method == "POST" and path in _SAFE_POSTS), keyed
        )
        try:
            for attempt in stamina.retry_context(
                on=retry,
                attempts=self.retry_attempts,
                timeout=RETRY_TIMEOUT_S,
                wait_initial=0.1,
                wait_max=5.0,
                wait_jitter=0.3,
                name="pandr-client",
            ):
                with attempt:
                    response = self._http.request(method, path, **kwargs)
                    if response.status_code >= 400:
                        raise _api_error(response, method, path)
        except httpx.TransportError as error:
            raise ServerUnreachable(self.base_url, _reason(error)) from error
        return response


def parse_server_timing(header: str) -> dict[str, float]:
    """A Server-Timing header as {metric: duration in ms}: `/infer-context` and `/adapt`
    send 'compute;dur=5.9, service;dur=6.6' (docs/api.md, "Adaptation")."""
    metrics = {}
    for metric in header.split(","):
        name, _, duration = metric.strip().partition(";dur=")
        metrics[name] = float(duration)
    return metrics


def _random_key(_content: bytes) -> str:
    return str(uuid.uuid4())


def _content_key(dataset: str) -> Callable[[bytes], str]:
    def key_of(content: bytes) -> str:
        return hashlib.sha256(dataset.encode() + b"\0" + content).hexdigest()

    return key_of


def _retry_hook(repeatable: bool, keyed: bool = False) -> Callable[[BaseException], bool | float]:
    """stamina's backoff hook: whether to retry, or after how many seconds (Retry-After).
    `keyed`: the request carries an Idempotency-Key, and a 409 about the key (a racing
    request with it was being answered) is retried too."""

    def hook(error: BaseException) -> bool | float:
        if isinstance(error, httpx.ConnectError | httpx.ConnectTimeout):
            return True  # the request never left: repeating it cannot do anything twice
        if not repeatable:
            return False
        if isinstance(error, ApiError):
            if error.status == 503:
                return error.retry_after
            return (
                keyed and error.status == 409 and error.detail.startswith(f"{IDEMPOTENCY_HEADER}:")
            )
        return isinstance(error, httpx.TransportError)

    return hook


def _retry_after(response: httpx.Response) -> float | bool:
    """Retry-After in seconds (capped), True without one (stamina's own backoff)."""
    try:
        return min(max(float(response.headers["Retry-After"]), 0.0), RETRY_AFTER_MAX_S)
    except (KeyError, ValueError):
        return True  # absent, or an HTTP date: fall back to the exponential backoff


def _reason(error: httpx.TransportError) -> str:
    text = str(error) or type(error).__name__
    return text.splitlines()[0]


def _api_error(response: httpx.Response, method: str, path: str) -> ApiError:
    return ApiError(
        response.status_code, _detail(response), method, path, retry_after=_retry_after(response)
    )


def _detail(response: httpx.Response) -> str:
    try:
        detail = response.json().get("detail")
    except (ValueError, AttributeError):
        detail = None
    return str(detail) if detail is not None else response.text[:500]


def _episode_json(episode: Mapping[str, Any]) -> Json:
    body: Json = {
        key: None if episode.get(key) is None else int(episode[key])
        for key in ("variant", "policy", "seed")
    }
    body["params"] = {name: float(value) for name, value in (episode.get("params") or {}).items()}
    body["terminated"] = bool(episode.get("terminated", False))
    body["truncated"] = bool(episode.get("truncated", False))
    for key in ("observations", "actions", "rewards"):
        body[key] = np.asarray(episode[key], dtype=np.float64).tolist()
    return body


def _chunks(
    episodes: Sequence[Mapping[str, Any]], max_bytes: int
) -> Iterator[list[Mapping[str, Any]]]:
    chunk: list[Mapping[str, Any]] = []
    size = 0
    for episode in episodes:
        episode_bytes = sum(
            np.asarray(episode[key]).size * 8 for key in ("observations", "actions", "rewards")
        )
        if chunk and size + episode_bytes > max_bytes:
            yield chunk
            chunk, size = [], 0
        chunk.append(episode)
        size += episode_bytes
    if chunk or not episodes:
        yield chunk  # an empty list: JSON sends it (the server refuses it), encoding refuses it


def _context_json(context: Mapping[str, Any]) -> Json:
    return {
        key: np.asarray(context[key], dtype=np.float64).tolist()
        for key in ("observations", "actions", "rewards", "next_observations")
    }
