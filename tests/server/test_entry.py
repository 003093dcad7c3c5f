"""The `server` console script without the [server] extra: one line naming it, exit 6."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from server.entry import EXIT_MISSING_EXTRA
from tests.forked import run_forked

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


# The cases that import the server's own modules, each as if in an interpreter of its own
# (tests/forked.py), after a prelude that imports the two every one of them imports
# (server.app and server.settings), checking that neither loads ray or torch.
PRELUDE = """
import sys
from server.app import create_app
from server.settings import Settings
loaded = {"ray", "torch"} & set(sys.modules)
assert not loaded, f"server.app or server.settings imported {loaded}"
"""


def cases(data_dir: Path) -> dict[str, tuple[str, dict[str, str]]]:
    """name -> (the code `python -c` would run, environment variables over the test's)."""
    ray_address = WITHOUT.format(package="ray").replace(
        "'serve']", "'serve', '--ray-address', 'auto']"
    )
    return {
        "help": (
            "import sys; sys.argv = ['server', '--help']; from server.entry import main; main()",
            {},
        ),
        "ray address": (ray_address, {"PANDR_DATA_DIR": str(data_dir / "ray-address")}),
        "no ray": (
            "import sys; from server.app import create_app; from server.settings import Settings; "
            f"create_app(Settings(data_dir={str(data_dir / 'no-ray')!r})); "
            "assert 'ray' not in sys.modules, 'ray was imported'",
            {},
        ),
        "no torch": (
            # torch loads with the first model, not at start-up
            "import sys; from fastapi.testclient import TestClient; "
            "from server.app import create_app; from server.schema import upgrade; "
            "from server.settings import Settings; "
            f"settings = Settings(data_dir={str(data_dir / 'no-torch')!r}, run_jobs=False); "
            "upgrade(settings.resolved_database_url); "
            "client = TestClient(create_app(settings)).__enter__(); "
            "codes = [client.get(p).status_code for p in ('/ready', '/domains', '/datasets')]; "
            "assert codes == [200, 200, 200], codes; "
            "assert 'torch' not in sys.modules, 'torch was imported'",
            {},
        ),
    }


@pytest.fixture(scope="module")
def probed(tmp_path_factory: pytest.TempPathFactory) -> dict[str, subprocess.CompletedProcess]:
    """Every case's exit code, stdout and stderr, from one interpreter (a child per case)."""
    root = tmp_path_factory.mktemp("entry")
    for name in ("ray-address", "no-ray", "no-torch"):  # the data dirs (tmp_path, as was)
        (root / name).mkdir()
    return run_forked(PRELUDE, cases(root))


def test_with_the_extra_the_cli_runs(probed) -> None:
    done = probed["help"]
    assert done.returncode == 0, done.stderr
    assert "serve" in done.stdout


def test_a_ray_address_without_ray_names_the_extra(probed) -> None:
    done = probed["ray address"]
    assert done.returncode == EXIT_MISSING_EXTRA, done.stderr
    assert done.stderr.strip() == (
        "server: PANDR_RAY_ADDRESS (--ray-address) needs the [ray] extra (ray is not "
        "installed): pip install 'pandr[ray]'"
    )


def test_without_a_ray_address_the_server_never_imports_ray(probed) -> None:
    done = probed["no ray"]
    assert done.returncode == 0, done.stderr


def test_the_server_starts_and_serves_without_importing_torch(probed) -> None:
    done = probed["no torch"]
    assert done.returncode == 0, done.stderr
