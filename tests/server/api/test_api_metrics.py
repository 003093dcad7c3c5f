"""`GET /metrics`: the exposition parses, and its numbers move with the requests that
should move them (in process, on a real SQLite file; the token rules of reads)."""

from __future__ import annotations

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy.orm import Session

from server.store.tables import Dataset, Job, utc_now
from shared.codec import CONTENT_TYPE, encode_episodes
from shared.training_schemas import JobState
from tests.server.api.conftest import (
    DOMAIN,
    AppFactory,
    episode_json,
    make_dataset,
    make_episode,
    store_model,
)
from tests.server.api.metrics_helpers import scrape, value

TOKEN = "metrics-token"
EPISODES_ROUTE = "/datasets/{name}/episodes"


def requests_of(samples: dict, method: str, route: str, status: int) -> float:
    return value(
        samples,
        "pandr_http_request_duration_seconds_count",
        method=method,
        route=route,
        status=str(status),
    )


def test_an_ingest_moves_the_episode_and_byte_counters_and_its_route_histogram(
    api: TestClient,
) -> None:
    name = make_dataset(api)
    rng = np.random.default_rng(0)
    before = scrape(api)
    body = encode_episodes([make_episode(rng) for _ in range(3)])
    response = api.post(
        f"/datasets/{name}/episodes", content=body, headers={"Content-Type": CONTENT_TYPE}
    )
    assert response.status_code == 201, response.text
    json_body = {"episodes": [episode_json(make_episode(rng)) for _ in range(2)]}
    sent_json = api.post(f"/datasets/{name}/episodes", json=json_body)
    assert sent_json.status_code == 201, sent_json.text
    refused = api.post(
        f"/datasets/{name}/episodes", content=b"not a batch", headers={"Content-Type": CONTENT_TYPE}
    )
    assert refused.status_code == 422
    after = scrape(api)

    def moved(name: str, **labels: str) -> float:
        return value(after, name, **labels) - value(before, name, **labels)

    assert moved("pandr_episodes_ingested_total", format="binary") == 3
    assert moved("pandr_episodes_ingested_total", format="json") == 2
    assert moved("pandr_episode_bytes_ingested_total", format="binary") == len(body)
    assert moved("pandr_episode_bytes_ingested_total", format="json") == len(
        sent_json.request.content
    )
    assert requests_of(after, "POST", EPISODES_ROUTE, 201) == 2
    assert requests_of(after, "POST", EPISODES_ROUTE, 422) == 1
    assert requests_of(after, "POST", "/datasets", 201) == 1
    assert (
        value(
            after,
            "pandr_http_request_duration_seconds_bucket",
            method="POST",
            route=EPISODES_ROUTE,
            status="201",
            le="+Inf",
        )
        == 2
    )
    assert (
        value(
            after,
            "pandr_http_request_duration_seconds_sum",
            method="POST",
            route=EPISODES_ROUTE,
            status="201",
        )
        > 0
    )
    # the scrape before this one counts, under its own route
    assert requests_of(after, "GET", "/metrics", 200) == 1


def test_requests_are_labelled_by_route_template_never_by_raw_path(
    app_factory: AppFactory,
) -> None:
    api = app_factory(max_body_bytes=1000)
    make_dataset(api, "alpha")
    make_dataset(api, "beta")
    for name in ("alpha", "beta", "missing"):
        api.get(f"/datasets/{name}")
    api.get("/no/such/path")
    api.delete("/datasets/alpha")  # a route with no DELETE: 405, still its template
    api.request("BREW", "/datasets/alpha")  # an invented method: labelled "other"
    too_big = api.post(
        "/datasets/alpha/episodes", content=b"x" * 2000, headers={"Content-Type": CONTENT_TYPE}
    )
    assert too_big.status_code == 413  # answered by the body limit, before any routing
    samples = scrape(api)
    assert requests_of(samples, "GET", "/datasets/{name}", 200) == 2
    assert requests_of(samples, "GET", "/datasets/{name}", 404) == 1
    assert requests_of(samples, "GET", "unmatched", 404) == 1
    assert requests_of(samples, "DELETE", "/datasets/{name}", 405) == 1
    assert requests_of(samples, "POST", EPISODES_ROUTE, 413) == 1
    assert requests_of(samples, "other", "/datasets/{name}", 405) == 1
    routes = {dict(labels).get("route") for _, labels in samples} - {None}
    assert not any(name in route for route in routes for name in ("alpha", "beta", "missing"))


def test_jobs_by_state_are_read_from_the_store_when_scraped(api: TestClient) -> None:
    engine = api.app.state.engine
    with Session(engine) as session:
        dataset = Dataset(name="jobs", domain=DOMAIN)
        session.add(dataset)
        session.flush()
        for state in ("queued", "queued", "running", "failed"):
            session.add(
                Job(
                    dataset_id=dataset.id,
                    algorithm="pandr",
                    seed=0,
                    preset="smoke",
                    config={},
                    state=state,
                    progress={},
                    losses={},
                    created=utc_now(),
                )
            )
        session.commit()
    samples = scrape(api)
    expected = {"queued": 2, "running": 1, "failed": 1}
    for state in JobState.__args__:
        assert value(samples, "pandr_jobs", state=state) == expected.get(state, 0), state
    assert ("pandr_jobs", (("state", "succeeded"),)) in samples  # zeros are listed too
    with Session(engine) as session:
        job = session.query(Job).filter_by(state="running").one()
        job.state = "succeeded"
        session.commit()
    samples = scrape(api)
    assert value(samples, "pandr_jobs", state="running") == 0
    assert value(samples, "pandr_jobs", state="succeeded") == 1


def test_apps_in_one_process_count_apart(app_factory: AppFactory) -> None:
    first, second = app_factory(), app_factory()
    name = make_dataset(first)
    rng = np.random.default_rng(1)
    first.post(f"/datasets/{name}/episodes", json={"episodes": [episode_json(make_episode(rng))]})
    assert value(scrape(first), "pandr_episodes_ingested_total", format="json") == 1
    assert value(scrape(second), "pandr_episodes_ingested_total", format="json") == 0
    assert requests_of(scrape(second), "POST", "/datasets", 201) == 0


def test_metrics_need_the_token_only_when_reads_are_closed(app_factory: AppFactory) -> None:
    closed = app_factory(token=TOKEN, read_requires_token=True)
    refused = closed.get("/metrics")
    assert refused.status_code == 401
    assert refused.json()["detail"].startswith("authorization: ")
    assert closed.get("/metrics", headers={"Authorization": "Bearer wrong"}).status_code == 401
    scrape(closed, Authorization=f"Bearer {TOKEN}")
    schema = closed.get("/openapi.json").json()
    assert schema["paths"]["/metrics"]["get"]["security"] == [{"bearer": []}]
    open_reads = app_factory(token=TOKEN)
    scrape(open_reads)


def test_openmetrics_when_asked(api: TestClient) -> None:
    response = api.get("/metrics", headers={"Accept": "application/openmetrics-text"})
    assert response.headers["content-type"].startswith("application/openmetrics-text")
    assert response.text.rstrip().endswith("# EOF")


@pytest.mark.slow  # trains a model
def test_adapt_compute_time_and_the_model_cache(api: TestClient, trained_model) -> None:
    model_id = store_model(api, trained_model)
    spec = trained_model.spec
    body = {
        "model": model_id,
        "z_e": [0.0] * spec.env_dim,
        "initial_states": [[0.0] * spec.obs_dim],
        "steps": 5,
        "starts": 2,
    }
    before = scrape(api)
    assert value(before, "pandr_adapt_compute_seconds_count") == 0
    assert value(before, "pandr_model_cache_misses_total") == 0
    for _ in range(3):
        response = api.post("/adapt", json=body)
        assert response.status_code == 200, response.text
    assert api.post("/adapt", json={**body, "model": model_id + 1}).status_code == 404
    samples = scrape(api)
    assert value(samples, "pandr_adapt_compute_seconds_count") == 3  # answered ones only
    assert 0 < value(samples, "pandr_adapt_compute_seconds_sum") < 60
    assert value(samples, "pandr_model_cache_misses_total") == 1
    assert value(samples, "pandr_model_cache_hits_total") == 2
    assert value(samples, "pandr_model_cache_models") == 1
    assert requests_of(samples, "POST", "/adapt", 200) == 3
    assert requests_of(samples, "POST", "/adapt", 404) == 1
    api.get(f"/models/{model_id}/decoder")
    assert value(scrape(api), "pandr_model_cache_hits_total") == 3
