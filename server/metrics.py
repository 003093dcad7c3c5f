"""Prometheus metrics of one app (prometheus-client), exposed at `GET /metrics`.

Every app has a registry of its own (never prometheus-client's global default one), so
apps built side by side in one process (tests, tools) count apart. A server process is
one app, so each `server serve` process (each replica) exposes its own numbers: scrape
every one of them (docs/operations.md, "Metrics", lists the metrics).

- Request latency: a pure ASGI middleware around the whole app (outside the body-size
  limit, so its 413s count too) times every HTTP request to its last byte and labels it
  with the route's template (`/datasets/{name}/episodes`, never the raw path, so the
  label set stays small) or `unmatched`.
- `/adapt`'s computation time, episodes and bytes ingested, idempotent replays: observed
  by the routes (server/api/).
- Jobs by state and the model cache's hits and misses are read when scraped: the jobs
  from the store (one GROUP BY), the cache from its own counts.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING, get_args

from prometheus_client import CollectorRegistry, Counter, Histogram, ProcessCollector
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, Metric
from prometheus_client.exposition import choose_encoder
from sqlalchemy import func, select
from sqlalchemy.orm import Session, sessionmaker
from starlette.routing import BaseRoute, Match
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from server.store.tables import Job
from shared.training_schemas import JobState

if TYPE_CHECKING:
    from server.services.adaptation import ModelCache

log = logging.getLogger(__name__)
JOB_STATES = get_args(JobState)

UNMATCHED = "unmatched"
"""The route label of a request no route matches (a 404 for an unknown path)."""
METHODS = frozenset({"GET", "HEAD", "POST", "PUT", "PATCH", "DELETE", "OPTIONS"})
"""Method labels; any other method a client invents is labelled `other`, so that no
request can add label values beyond these, the route templates and the status codes."""


def _one_two_five(first: int, stop: int) -> tuple[float, ...]:
    """1, 2.5, 5 x 10^k for k in [first, stop): the usual spacing of latency buckets."""
    return tuple(round(m * 10.0**k, 6) for k in range(first, stop) for m in (1.0, 2.5, 5.0))


LATENCY_BUCKETS = (*_one_two_five(-3, 1), 10.0, 30.0, 60.0)  # 0.001 ... 60
"""Seconds. In process, `/adapt` with few steps answers in about a millisecond; a large
batch upload under load takes seconds."""
COMPUTE_BUCKETS = (*_one_two_five(-4, 1), 10.0)  # 0.0001 ... 10


class Metrics:
    """The registry of one app and the metrics its routes and middleware update."""

    def __init__(self, sessions: sessionmaker[Session], cache: ModelCache) -> None:
        self.registry = CollectorRegistry()
        self.request_seconds = Histogram(
            "pandr_http_request_duration_seconds",
            "Time from a request's arrival to its answer's last byte, by route template.",
            ["method", "route", "status"],
            buckets=LATENCY_BUCKETS,
            registry=self.registry,
        )
        self.adapt_compute_seconds = Histogram(
            "pandr_adapt_compute_seconds",
            "The computation of each answered /adapt (gradient ascent or closed form), "
            "without the model lookup, the adaptation row and the JSON.",
            buckets=COMPUTE_BUCKETS,
            registry=self.registry,
        )
        self.episodes_ingested = self._counter(
            "pandr_episodes_ingested",
            "Episodes stored by POST /datasets/{name}/episodes.",
            "format",
        )
        self.bytes_ingested = self._counter(
            "pandr_episode_bytes_ingested",
            "Request-body bytes of the stored episode batches, as sent (binary or JSON).",
            "format",
        )
        self.idempotent_replays = self._counter(
            "pandr_idempotent_replays",
            "Requests answered with the stored first answer of their Idempotency-Key.",
            "route",
        )
        self.registry.register(StoreCollector(sessions))
        self.registry.register(ModelCacheCollector(cache))
        ProcessCollector(registry=self.registry)

    def _counter(self, name: str, documentation: str, label: str) -> Counter:
        """A counter of this app's registry with one label."""
        return Counter(name, documentation, [label], registry=self.registry)

    def exposition(self, accept: str | None) -> tuple[bytes, str]:
        """The registry's samples in the format `accept` asks for (Prometheus text unless
        it asks for OpenMetrics), and that format's content type."""
        encoder, content_type = choose_encoder(accept or "")
        return encoder(self.registry), content_type


class StoreCollector:
    """`pandr_jobs{state}`: the store's jobs by state, counted when scraped. Every replica
    on one Postgres database reports the same store-wide numbers."""

    def __init__(self, sessions: sessionmaker[Session]) -> None:
        self.sessions = sessions

    def describe(self) -> Iterable[Metric]:
        return [self._family()]

    def collect(self) -> Iterable[Metric]:
        try:
            with self.sessions() as session:
                counts = dict(
                    session.execute(select(Job.state, func.count()).group_by(Job.state)).all()
                )
        except Exception as error:  # an unreachable store must not take the scrape down
            log.warning("metrics: cannot count jobs: %s", error)
            return []
        family = self._family()
        for state in sorted({*JOB_STATES, *counts}):
            family.add_metric([state], counts.get(state, 0))
        return [family]

    @staticmethod
    def _family() -> GaugeMetricFamily:
        return GaugeMetricFamily(
            "pandr_jobs",
            "Training jobs in the store, by state (counted when scraped).",
            labels=["state"],
        )


class ModelCacheCollector:
    """The model cache of /infer-context, /adapt and the decoder and value files."""

    def __init__(self, cache: ModelCache) -> None:
        self.cache = cache

    def describe(self) -> Iterable[Metric]:
        return self._families(0, 0, 0)

    def collect(self) -> Iterable[Metric]:
        stats = self.cache.stats()
        return self._families(stats.hits, stats.misses, stats.loaded)

    @staticmethod
    def _families(hits: int, misses: int, loaded: int) -> list[Metric]:
        return [
            CounterMetricFamily(
                "pandr_model_cache_hits", "Model lookups served from the cache.", value=hits
            ),
            CounterMetricFamily(
                "pandr_model_cache_misses",
                "Model lookups that loaded the checkpoint (sha256 checked).",
                value=misses,
            ),
            GaugeMetricFamily(
                "pandr_model_cache_models", "Models loaded in the cache now.", value=loaded
            ),
        ]


class RequestMetrics:
    """ASGI middleware: `pandr_http_request_duration_seconds` for every HTTP request."""

    def __init__(self, app: ASGIApp, metrics: Metrics, routes: Sequence[BaseRoute]) -> None:
        self.app = app
        self.histogram = metrics.request_seconds
        self.routes = routes
        self._children: dict[tuple[str, str, str], Histogram] = {}
        """The histogram's labelled children: a dict lookup instead of `labels()` (half the
        2.5-5 us an observation costs here)."""

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        start = time.perf_counter()
        status = 500  # an exception before the answer started: the server error middleware's

        async def send_status(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, send_status)
        finally:
            elapsed = time.perf_counter() - start
            method = scope["method"] if scope["method"] in METHODS else "other"
            labels = (method, self._template(scope), str(status))
            child = self._children.get(labels)
            if child is None:
                child = self._children.setdefault(labels, self.histogram.labels(*labels))
            child.observe(elapsed)

    def _template(self, scope: Scope) -> str:
        """The template of the route that served the request (the router puts it in the
        scope), or of the one that would have (a 413 answered before routing)."""
        route = scope.get("route")
        if route is None:
            for candidate in self.routes:
                match, _ = candidate.matches(scope)
                if match is not Match.NONE:
                    route = candidate
                    break
        return getattr(route, "path", None) or UNMATCHED
