"""The FastAPI application factory."""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import APIRouter, Depends, FastAPI

from server.api import (
    adaptation,
    datasets,
    domains,
    episodes,
    health,
    jobs,
    metrics,
    models,
    policies,
)
from server.api.errors import install_error_handlers
from server.auth import authorize
from server.db import make_engine, make_sessionmaker
from server.metrics import Metrics, RequestMetrics
from server.middleware import BodySizeLimit
from server.openapi import install_openapi
from server.schema import script_directory
from server.services.adaptation import AdaptationService, ModelCache
from server.services.jobs import JobRunner, make_launcher, mark_unfinished_interrupted
from server.settings import Settings

# Each resource adds its router here, one line each. The adaptation service comes first:
# a request is matched against the routes in order, and its two POSTs are the hot path.
ROUTERS: list[APIRouter] = [
    adaptation.router,
    health.router,
    domains.router,
    datasets.router,
    episodes.router,
    policies.router,
    jobs.router,
    models.router,
    metrics.router,
]


def create_app(settings: Settings | None = None) -> FastAPI:
    """The app over `settings` (default: from the environment). It does not migrate:
    `server serve` / `server migrate` do, and `GET /ready` reports the schema state.
    Raises RayNotInstalled where `ray_address` is set and ray is missing."""
    settings = settings or Settings()
    settings.ensure_dirs()
    engine = make_engine(settings.resolved_database_url)

    sessions = make_sessionmaker(engine)
    runner = JobRunner(settings, sessions, make_launcher(settings), max_jobs=settings.max_jobs)

    @asynccontextmanager
    async def lifespan(_app: FastAPI) -> AsyncIterator[None]:
        if settings.run_jobs:
            mark_unfinished_interrupted(sessions)
            runner.start()
        yield
        runner.stop()
        engine.dispose()

    app = FastAPI(
        title="pandr",
        version="0.1.0",
        lifespan=lifespan,
        description="PAnDR as a service: offline experience store and training.",
        dependencies=[Depends(authorize)],
    )
    app.state.settings = settings
    app.state.engine = engine
    app.state.sessionmaker = sessions
    app.state.job_runner = runner
    cache = ModelCache(settings.checkpoints_dir, settings.model_cache_size)
    app.state.adaptation_service = AdaptationService(engine, cache)
    # a registry per app, never prometheus-client's global one: apps side by side count apart
    app.state.metrics = Metrics(sessions, cache)
    app.state.scripts = script_directory()
    for router in ROUTERS:
        app.include_router(router)
    install_error_handlers(app)
    install_openapi(app, settings)
    app.add_middleware(BodySizeLimit, max_body_bytes=settings.max_body_bytes)
    # the last added is the outermost: the latency covers the body limit's 413s too
    app.add_middleware(
        RequestMetrics,
        metrics=app.state.metrics,
        routes=[route for router in ROUTERS for route in router.routes],
    )
    return app
