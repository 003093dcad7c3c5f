"""docker-compose.yml and the Dockerfile: the compose tool accepts the file, it declares the
services we document (the Ray and Postgres profiles wired to their own services), and the
image installs its dependencies before the source and runs as a non-root user."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
IMAGE = "pandr:latest"
IMAGE_EXTRAS = ("server", "collect", "ray", "minari")


def compose_file() -> dict:
    return yaml.safe_load((ROOT / "docker-compose.yml").read_text())


def dockerfile_steps() -> list[str]:
    """The Dockerfile's instructions, continuation lines joined, comments dropped."""
    text = re.sub(r"\\\n\s*", " ", (ROOT / "Dockerfile").read_text())
    return [line.strip() for line in text.splitlines() if line.strip() and line[0] != "#"]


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
    assert {"server", "client", "ray-head", "ray-client", "server-a", "server-b"} <= set(services)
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


def test_every_service_on_the_image_builds_it() -> None:
    services = compose_file()["services"]
    on_image = {name for name, service in services.items() if service.get("image") == IMAGE}
    assert {"server", "client", "ray-head", "ray-client", "server-a", "server-b"} <= on_image
    assert {name for name in on_image if services[name].get("build") != "."} == set()


def test_ray_profile_points_its_client_at_its_head() -> None:
    services = compose_file()["services"]
    head, client = services["ray-head"], services["ray-client"]
    assert head["profiles"] == client["profiles"] == ["ray"]
    assert "--ray-client-server-port=10001" in head["command"]
    entrypoint = client["entrypoint"]
    assert entrypoint[:4] == ["client", "collect", "--executor", "ray"]
    address = entrypoint[entrypoint.index("--ray-address") + 1]
    assert address == "${PANDR_RAY_ADDRESS:-ray://ray-head:10001}"
    assert head["environment"]["RAY_AUTH_TOKEN"] == client["environment"]["RAY_AUTH_TOKEN"]
    assert client["environment"]["PANDR_SERVER"] == "http://server:8000"


def test_the_server_trains_on_the_head_by_the_same_address() -> None:
    services = compose_file()["services"]
    server, head = services["server"], services["ray-head"]
    assert server["environment"]["PANDR_RAY_ADDRESS"] == "${PANDR_RAY_ADDRESS:-}"
    assert server["environment"]["RAY_AUTH_TOKEN"] == head["environment"]["RAY_AUTH_TOKEN"]
    # the head's workers write the server's SQLite file and checkpoints: one volume, one path
    assert "pandr-data:/data" in head["volumes"] and "pandr-data:/data" in server["volumes"]


def test_postgres_profile_runs_two_replicas_on_one_database_and_data_volume() -> None:
    services = compose_file()["services"]
    replicas = [services["server-a"], services["server-b"]]
    assert services["postgres"]["profiles"] == ["postgres"]
    for replica in replicas:
        assert replica["profiles"] == ["postgres"]
        assert replica["environment"]["PANDR_DATABASE_URL"].endswith("@postgres:5432/pandr")
        assert replica["depends_on"]["postgres"]["condition"] == "service_healthy"
    assert replicas[0]["environment"] == replicas[1]["environment"]
    assert replicas[0]["volumes"] == replicas[1]["volumes"] == ["pandr-replicas-data:/data"]
    assert replicas[0]["ports"] != replicas[1]["ports"]


def test_image_installs_dependencies_before_the_source_and_runs_as_a_user() -> None:
    steps = dockerfile_steps()
    install_deps = next(i for i, s in enumerate(steps) if "pip install -r" in s)
    first_source = next(i for i, s in enumerate(steps) if s.startswith("COPY shared"))
    assert install_deps < first_source
    assert any(s.startswith("RUN pip install --no-deps /src") for s in steps[first_source:])
    assert (
        steps[install_deps - 1]
        == "COPY --from=requirements /requirements.txt /tmp/requirements.txt"
    )
    users = [s.split()[1] for s in steps if s.startswith("USER ")]
    assert users and users[-1] not in ("root", "0")
    assert f"requirements.py --pyproject /src/pyproject.toml {' '.join(IMAGE_EXTRAS)}" in " ".join(
        steps
    )


def test_requirements_script_lists_the_image_extras_from_pyproject() -> None:
    done = subprocess.run(
        [sys.executable, "scripts/requirements.py", *IMAGE_EXTRAS],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    groups = project["optional-dependencies"]
    expected = project["dependencies"] + [line for extra in IMAGE_EXTRAS for line in groups[extra]]
    assert done.stdout.splitlines() == list(dict.fromkeys(expected))
    everything = subprocess.run(
        [sys.executable, "scripts/requirements.py", "all"], cwd=ROOT, capture_output=True, text=True
    ).stdout.splitlines()
    assert not [line for line in everything if line.startswith("pandr[")]
    assert set(groups["dev"]) <= set(everything)


def _docker_engine() -> str | None:
    """The docker CLI, where it reaches a running engine (there is none on the development
    machine nor in CI: this test skips there; docs/operations.md says what ran)."""
    docker = shutil.which("docker")
    if docker is None or _compose_command() is None:
        return None
    probe = subprocess.run([docker, "info"], capture_output=True, timeout=60)
    return docker if probe.returncode == 0 else None


@pytest.mark.slow
def test_the_image_builds_and_the_server_answers_in_its_container() -> None:
    if _docker_engine() is None:
        pytest.skip("no reachable Docker engine (`docker info` fails): the image is not built")
    command = [*(_compose_command() or []), "-p", "pandr-test"]
    env = {"PATH": "/usr/bin:/bin:/usr/local/bin", "PANDR_TOKEN": "t"}

    def compose(*args: str, timeout: int = 1800) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [*command, *args], cwd=ROOT, capture_output=True, text=True, env=env, timeout=timeout
        )

    try:
        built = compose("build", "server")
        assert built.returncode == 0, built.stderr[-2000:]
        started = compose("up", "-d", "--wait", "server", timeout=600)
        assert started.returncode == 0, started.stderr[-2000:]
        user = compose("exec", "-T", "server", "id", "-u", timeout=60)
        assert user.stdout.strip() not in ("", "0"), user.stdout  # not root
        ready = compose("exec", "-T", "server", "client", "domains", "--json", timeout=120)
        assert ready.returncode == 0 and "spaceship-charge" in ready.stdout, ready.stderr
    finally:
        compose("down", "-v", timeout=300)
