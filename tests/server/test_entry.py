"""The `server` console script without the [server] extra: one line naming it, exit 6."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from server.entry import EXIT_MISSING_EXTRA

pytestmark = pytest.mark.slow

# A fresh interpreter where `import <package>` fails as if it were not installed.
WITHOUT = (
    "import sys; sys.modules[{package!r}] = None; sys.argv = ['server', 'serve']; "
    "from server.entry import main; main()"
)


@pytest.mark.parametrize("package", ["uvicorn", "fastapi", "torch"])
def test_a_missing_server_package_names_the_extra(package: str) -> None:
    done = subprocess.run(
        [sys.executable, "-c", WITHOUT.format(package=package)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == EXIT_MISSING_EXTRA
    assert done.stderr.strip() == (
        f"server: needs the [server] extra ({package} is not "
        "installed): pip install 'pandr[server]'"
    )
    assert "Traceback" not in done.stderr


def test_with_the_extra_the_cli_runs() -> None:
    code = "import sys; sys.argv = ['server', '--help']; from server.entry import main; main()"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "serve" in done.stdout


def test_a_ray_address_without_ray_names_the_extra(tmp_path) -> None:
    code = WITHOUT.format(package="ray").replace("'serve']", "'serve', '--ray-address', 'auto']")
    done = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "PANDR_DATA_DIR": str(tmp_path)},
    )
    assert done.returncode == EXIT_MISSING_EXTRA, done.stderr
    assert done.stderr.strip() == (
        "server: PANDR_RAY_ADDRESS (--ray-address) needs the [ray] extra (ray is not "
        "installed): pip install 'pandr[ray]'"
    )


def test_without_a_ray_address_the_server_never_imports_ray(tmp_path) -> None:
    code = (
        "import sys; from server.app import create_app; from server.settings import Settings; "
        f"create_app(Settings(data_dir={str(tmp_path)!r})); "
        "assert 'ray' not in sys.modules, 'ray was imported'"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr


def test_the_server_starts_and_serves_without_importing_torch(tmp_path) -> None:
    # torch loads with the first model, not at start-up
    code = (
        "import sys; from fastapi.testclient import TestClient; "
        "from server.app import create_app; from server.schema import upgrade; "
        "from server.settings import Settings; "
        f"settings = Settings(data_dir={str(tmp_path)!r}, run_jobs=False); "
        "upgrade(settings.resolved_database_url); "
        "client = TestClient(create_app(settings)).__enter__(); "
        "codes = [client.get(p).status_code for p in ('/ready', '/domains', '/datasets')]; "
        "assert codes == [200, 200, 200], codes; "
        "assert 'torch' not in sys.modules, 'torch was imported'"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
