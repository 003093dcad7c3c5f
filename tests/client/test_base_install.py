"""The base install (no extras) runs `client domains` and `client run` against a server of
the full install, and holds none of torch, FastAPI, SQLAlchemy or stable-baselines3.

Building the virtual environment takes minutes (pip resolves and installs about 40
packages); PANDR_BASE_VENV=/path reuses one built before with
`python -m venv /path && /path/bin/pip install .` from this checkout.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.integration.conftest import DOMAIN

REPO_ROOT = Path(__file__).resolve().parents[2]
HEAVY = ("torch", "fastapi", "sqlalchemy", "stable_baselines3")

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def base_venv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    if os.environ.get("PANDR_BASE_VENV"):
        return Path(os.environ["PANDR_BASE_VENV"])
    root = tmp_path_factory.mktemp("base")
    venv = root / "venv"
    # The venv gets no pip of its own (ensurepip's copy): this interpreter's pip installs
    # into it (--python), a wheel of this checkout built once with this environment's
    # setuptools (no isolated build environment); the packages installed are the same.
    subprocess.run(
        [sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=300
    )
    # Run outside the checkout, without PYTHONPATH: pip would otherwise see the checkout's
    # pandr.egg-info (on sys.path as the working directory) as pandr already installed.
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    pip = [sys.executable, "-m", "pip", "--quiet"]
    wheels = root / "wheel"
    subprocess.run(
        [*pip, "wheel", "--no-deps", "--no-build-isolation", "-w", str(wheels), str(REPO_ROOT)],
        check=True,
        timeout=600,
        env=env,
        cwd=root,
    )
    (wheel,) = wheels.glob("pandr-*.whl")
    # --no-compile: no .pyc files for every installed module (two thirds of the install's
    # time); the few modules the tests import compile on first use. The same packages.
    subprocess.run(
        [*pip, "--python", str(venv / "bin" / "python"), "install", "--no-compile", str(wheel)],
        check=True,
        timeout=1800,
        env=env,
        cwd=root,
    )
    return venv


def base_client(venv: Path, *args: str) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PANDR_TOKEN")}
    return subprocess.run(
        [str(venv / "bin" / "client"), *args],
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
        cwd=venv,
    )


def test_the_base_install_has_no_heavy_package(base_venv: Path) -> None:
    code = (
        "import importlib.util, json; print(json.dumps("
        f"[m for m in {HEAVY!r} if importlib.util.find_spec(m) is not None]))"
    )
    done = subprocess.run(
        [str(base_venv / "bin" / "python"), "-c", code],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=base_venv,
    )
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout) == []


def test_domains_and_run_from_the_base_install(base_venv, live_server, smoke_models) -> None:
    domains = base_client(base_venv, "domains", "--json")
    assert domains.returncode == 0, domains.stderr
    assert DOMAIN in {d["name"] for d in json.loads(domains.stdout)}
    model = smoke_models["pandr"]["model"]
    done = base_client(
        base_venv,
        "run",
        "--domain",
        DOMAIN,
        "--variant",
        "16",
        "--model",
        str(model),
        "--episodes",
        "2",
        "--steps",
        "5",
        "--server",
        live_server.url,
        "--json",
    )
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["model"] == model and report["variant"] == 16


def test_collect_from_the_base_install_names_the_extra(base_venv, live_server) -> None:
    done = base_client(base_venv, "collect", "--domain", DOMAIN, "--server", live_server.url)
    assert done.returncode == 6, done.stderr
    assert done.stderr.strip() == (
        "client collect: client collect needs the [collect] extra "
        "(torch is not installed): pip install 'pandr[collect]'"
    )


def test_the_server_command_without_its_extra_names_it(base_venv: Path) -> None:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    done = subprocess.run(
        [str(base_venv / "bin" / "server"), "serve"],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
        cwd=base_venv,
    )
    assert done.returncode == 6, done.stderr
    assert done.stderr.strip().startswith("server: needs the [server] extra (")
    assert done.stderr.strip().endswith("is not installed): pip install 'pandr[server]'")
