"""docker-compose.yml: the compose tool accepts it, and it declares the services we document."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]


def _compose_command() -> list[str] | None:
    docker = shutil.which("docker")
    if docker:
        probe = subprocess.run([docker, "compose", "version"], capture_output=True)
        if probe.returncode == 0:
            return [docker, "compose"]
    legacy = shutil.which("docker-compose")
    return [legacy] if legacy else None


def test_compose_config_accepts_the_file() -> None:
    command = _compose_command()
    if command is None:
        pytest.skip(
            "neither `docker compose` nor `docker-compose` is installed (.ci/run installs it)"
        )
    done = subprocess.run(
        [*command, "config"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env={"PATH": "/usr/bin:/bin", "PANDR_TOKEN": "t"},
    )
    assert done.returncode == 0, done.stderr
    config = yaml.safe_load(done.stdout)
    services = config["services"]
    assert {"server", "client", "ray-head"} <= set(services)
    assert services["ray-head"]["profiles"] == ["ray"]
    assert services["server"]["environment"]["PANDR_TOKEN"] == "t"
    assert services["client"]["environment"]["PANDR_SERVER"] == "http://server:8000"
    data_mounts = [v for v in services["server"]["volumes"] if "/data" in str(v)]
    assert data_mounts, "the server's data dir lives in a volume"


def test_compose_file_runs_the_documented_commands() -> None:
    config = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
    server = config["services"]["server"]
    assert server["command"][:2] == ["server", "serve"]
    assert server["environment"]["PANDR_DATA_DIR"] == "/data"
    assert config["services"]["client"]["entrypoint"] == ["client"]
