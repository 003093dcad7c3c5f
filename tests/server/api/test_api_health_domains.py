"""`/health`, `/ready` and `/domains` in process: readiness follows the schema revision,
the catalogue is the shared one, an unknown domain is a 404 naming it."""

from __future__ import annotations

from pathlib import Path

from fastapi.testclient import TestClient

from server.app import create_app
from server.schema import upgrade
from server.settings import Settings
from shared.domains import DOMAINS, catalogue_json
from tests.server.api.conftest import AppFactory


def test_health_and_ready_on_a_migrated_store(app_factory: AppFactory) -> None:
    api = app_factory()
    assert api.get("/health").json() == {"status": "ok"}
    ready = api.get("/ready")
    assert ready.status_code == 200
    body = ready.json()
    assert body["status"] == "ready" and body["schema_revision"] == body["head_revision"]


def test_ready_is_503_naming_the_migration_while_the_schema_is_behind(tmp_path: Path) -> None:
    settings = Settings(data_dir=tmp_path / "old", run_jobs=False)
    settings.ensure_dirs()
    upgrade(settings.resolved_database_url, revision="0001")
    with TestClient(create_app(settings)) as api:
        assert api.get("/health").status_code == 200  # the process is up all the same
        ready = api.get("/ready")
    assert ready.status_code == 503
    assert "run `server migrate`" in ready.json()["detail"]
    assert "'0001'" in ready.json()["detail"]


def test_domains_are_the_shared_catalogue(api: TestClient) -> None:
    assert api.get("/domains").json() == catalogue_json()
    for name in DOMAINS:
        entry = api.get(f"/domains/{name}")
        assert entry.status_code == 200 and entry.json()["name"] == name
    missing = api.get("/domains/moon-gravity")
    assert missing.status_code == 404
    assert "moon-gravity" in missing.json()["detail"]
