"""Bearer-token authentication against real server processes started with PANDR_TOKEN.

The write operations are read off the server's own OpenAPI schema, so a route added
later without the check fails here.
"""

from __future__ import annotations

import re
import secrets
from collections.abc import Iterator

import numpy as np
import pytest
import safetensors.numpy

from client.api import ApiError, PandrClient, http_client
from server.auth import token_matches
from server.settings import Settings
from shared.codec import CONTENT_TYPE, encode_episodes
from shared.domains import get_domain
from tests import oneshot
from tests.conftest import LiveServer, ServerFactory

pytestmark = pytest.mark.slow

TOKEN = f"tok-{secrets.token_hex(16)}"
WRONG = f"not-{secrets.token_hex(16)}"
DOMAIN = "spaceship-charge"
SPEC = get_domain(DOMAIN)
READ_METHODS = {"get", "head", "options"}
BAD_AUTHORIZATIONS = {
    "missing": None,
    "wrong-token": f"Bearer {WRONG}",
    "token-prefix": f"Bearer {TOKEN[:-1]}",
    "token-longer": f"Bearer {TOKEN}x",
    "basic-scheme": f"Basic {TOKEN}",
    "no-scheme": TOKEN,
    "bare-scheme": "Bearer",
}


@pytest.fixture(scope="module")
def token_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    factory = ServerFactory(tmp_path_factory.mktemp("auth"))
    try:
        yield factory(env={"PANDR_TOKEN": TOKEN})
    finally:
        factory.stop_all()


def write_operations(url: str) -> list[tuple[str, str]]:
    schema = oneshot.get(f"{url}/openapi.json").json()
    return [
        (method.upper(), path)
        for path, operations in schema["paths"].items()
        for method in operations
        if method not in READ_METHODS
    ]


def concrete(path: str) -> str:
    return re.sub(r"\{[^}]+\}", "1", path)


def state(url: str) -> dict[str, int]:
    """Every count an unauthorised write could change."""
    headers = {"Authorization": f"Bearer {TOKEN}"}
    datasets = oneshot.get(f"{url}/datasets", headers=headers).json()
    return {
        "datasets": len(datasets),
        "episodes": sum(d["episodes"] for d in datasets),
        "policies": len(oneshot.get(f"{url}/policies", headers=headers).json()),
        "jobs": len(oneshot.get(f"{url}/jobs", headers=headers).json()),
        "adaptations": len(oneshot.get(f"{url}/adaptations", headers=headers).json()),
    }


def episode(rng: np.random.Generator, steps: int = 10) -> dict:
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


def test_every_write_operation_refuses_a_missing_or_wrong_token(token_server) -> None:
    url = token_server.url
    operations = write_operations(url)
    covered = {path for _, path in operations}
    assert {
        "/datasets",
        "/datasets/{name}/episodes",
        "/policies",
        "/jobs",
        "/jobs/{job_id}",
        "/adapt",
        "/infer-context",
        "/adaptations/{adaptation_id}/outcome",
    } <= covered
    schema = oneshot.get(f"{url}/openapi.json").json()
    before = state(url)
    http = http_client(base_url=url)
    for method, path in operations:
        assert schema["paths"][path][method.lower()]["security"] == [{"bearer": []}], path
        for case, authorization in BAD_AUTHORIZATIONS.items():
            headers = {"Authorization": authorization} if authorization is not None else {}
            response = http.request(method, concrete(path), json={}, headers=headers)
            assert response.status_code == 401, (method, path, case, response.text)
            assert response.headers["www-authenticate"] == "Bearer"
            assert response.json()["detail"].startswith("authorization: ")
    assert state(url) == before


def test_the_right_token_writes_and_reads_stay_open(token_server, unique_name) -> None:
    url = token_server.url
    name = unique_name("auth")
    rng = np.random.default_rng(0)
    with PandrClient(url, token=TOKEN) as client:
        client.create_dataset(name, DOMAIN)
        ids = client.post_episodes(name, [episode(rng) for _ in range(3)])
        weights = safetensors.numpy.save({"w": np.ones(2, np.float32)})
        client.create_policy(DOMAIN, 0, {"hidden": [4]}, weights, name=f"{name}/p")
    lowercase = oneshot.post(
        f"{url}/datasets",
        json={"name": f"{name}-b", "domain": DOMAIN},
        headers={"Authorization": f"bearer {TOKEN}"},
    )
    assert lowercase.status_code == 201, lowercase.text
    with PandrClient(url, token="") as anonymous:  # "" means no header at all
        assert anonymous.dataset_summary(name)["episodes"] == 3
        assert anonymous.get_episode(ids[0])["seed"] is not None
        assert anonymous.ready()["status"] == "ready"
        with pytest.raises(ApiError) as refused:
            anonymous.create_dataset(f"{name}-c", DOMAIN)
        assert refused.value.status == 401


def test_the_client_reads_the_token_from_the_environment(
    token_server, unique_name, monkeypatch
) -> None:
    monkeypatch.setenv("PANDR_TOKEN", TOKEN)
    with PandrClient(token_server.url) as client:
        assert client.create_dataset(unique_name("env"), DOMAIN)["episodes"] == 0


def test_a_large_unauthorised_upload_gets_its_401(token_server, unique_name) -> None:
    """The body is read and dropped before the 401, so the client sees the answer, not a
    reset in the middle of its upload."""
    url = token_server.url
    name = unique_name("big")
    with PandrClient(url, token=TOKEN) as client:
        client.create_dataset(name, DOMAIN)
    rng = np.random.default_rng(1)
    body = encode_episodes([episode(rng, steps=50) for _ in range(2000)])
    assert len(body) > 4_000_000
    before = state(url)
    response = oneshot.post(
        f"{url}/datasets/{name}/episodes",
        content=body,
        timeout=60,
        headers={"Content-Type": CONTENT_TYPE, "Authorization": f"Bearer {WRONG}"},
    )
    assert response.status_code == 401, response.text
    assert state(url) == before


def test_reads_can_require_the_token_too(server_factory: ServerFactory) -> None:
    server = server_factory(env={"PANDR_TOKEN": TOKEN, "PANDR_READ_REQUIRES_TOKEN": "true"})
    url = server.url
    for path in (
        "/datasets",
        "/policies",
        "/jobs",
        "/models",
        "/adaptations",
        "/domains",
        "/datasets/x/summary",
        "/episodes/1",
    ):
        response = oneshot.get(url + path)
        assert response.status_code == 401, path
        wrong = oneshot.get(url + path, headers={"Authorization": f"Bearer {WRONG}"})
        assert wrong.status_code == 401, path
    headers = {"Authorization": f"Bearer {TOKEN}"}
    assert oneshot.get(f"{url}/datasets", headers=headers).json() == []
    for path in ("/health", "/ready", "/openapi.json"):
        assert oneshot.get(url + path).status_code == 200, path
    schema = oneshot.get(f"{url}/openapi.json").json()
    assert schema["paths"]["/datasets"]["get"]["security"] == [{"bearer": []}]
    assert "security" not in schema["paths"]["/health"]["get"]


def test_without_a_token_nothing_is_checked(live_server, unique_name) -> None:
    response = oneshot.post(
        f"{live_server.url}/datasets", json={"name": unique_name("open"), "domain": DOMAIN}
    )
    assert response.status_code == 201, response.text
    schema = oneshot.get(f"{live_server.url}/openapi.json").json()
    assert "securitySchemes" not in schema.get("components", {})


def test_the_token_never_reaches_a_log_or_an_answer(token_server, unique_name) -> None:
    url = token_server.url
    answers = [
        oneshot.post(
            f"{url}/datasets",
            json={"name": unique_name("log"), "domain": DOMAIN},
            headers={"Authorization": f"Bearer {token}"},
        ).text
        for token in (TOKEN, WRONG)
    ]
    log = token_server.log()
    assert "POST /datasets" in log  # the access log is on, and it is this server's
    logs = [log, *(p.read_text(errors="replace") for p in token_server.data_dir.rglob("*.log"))]
    for text in logs + answers:
        assert TOKEN not in text and WRONG not in text
    assert TOKEN not in repr(Settings(token=TOKEN))


@pytest.mark.parametrize(
    ("authorization", "expected"),
    [
        (f"Bearer {TOKEN}", True),
        (f"BEARER  {TOKEN}", True),
        (f"Bearer {WRONG}", False),
        (None, False),
        ("", False),
        (f"Token {TOKEN}", False),
        (f"Bearer {TOKEN} extra", False),
    ],
    # ids without the token: it is random per process, and xdist's workers must agree
    ids=[
        "bearer",
        "upper-case-and-spaces",
        "wrong-token",
        "none",
        "empty",
        "other-scheme",
        "extra",
    ],
)
def test_token_matches(authorization: str | None, expected: bool) -> None:
    assert token_matches(TOKEN, authorization) is expected


def test_an_empty_token_setting_means_no_token() -> None:
    assert Settings(token="").token is None
    assert Settings(token="abc").token.get_secret_value() == "abc"
