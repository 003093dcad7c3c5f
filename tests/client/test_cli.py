"""The CLI without a server: choices, usage errors, exit codes, --debug, missing extras.

Commands that would talk get `--server http://127.0.0.1:9` (nothing listens there): exit 2
proves a check ran before any request, exit 3 that the request was tried (all of the
client's RETRY_ATTEMPTS attempts, without the backoff between them: `no_backoff`).
"""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator

import pytest
import stamina
from typer.testing import CliRunner

from client.api import RETRY_ATTEMPTS
from client.cli import app
from client.collect.executors import make_executor
from client.collect.presets import PRESETS as COLLECT_PRESETS
from client.commands.collect import EXECUTORS
from client.errors import EXIT_CODES
from shared.choices import ADAPT_INITS, ALGORITHMS, SELECTIONS, TRAIN_PRESETS
from shared.domains import DOMAINS

DOWN = ["--server", "http://127.0.0.1:9"]
runner = CliRunner()


@pytest.fixture(autouse=True)
def no_backoff() -> Iterator[None]:
    """stamina's test mode for the in-process commands: a refused connection is still tried
    RETRY_ATTEMPTS times (capped at the client's own count), but without the ~1 s of
    backoff sleeps between the attempts; the previous mode is restored afterwards."""
    with stamina.set_testing(True, attempts=RETRY_ATTEMPTS, cap=True):
        yield


def invoke(*args: str, env: dict[str, str] | None = None):
    return runner.invoke(app, list(args), env=env)


def assert_one_line(result, code: int, *needles: str) -> None:
    assert result.exit_code == code, (result.stdout, result.stderr)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert "Traceback" not in result.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]


def test_help_documents_every_exit_code() -> None:
    result = invoke("--help")
    assert result.exit_code == 0
    text = " ".join(result.stdout.split())
    for code, meaning in EXIT_CODES.items():
        assert f"{code} {' '.join(meaning.split())[:30]}" in text


def test_version() -> None:
    result = invoke("--version")
    assert result.exit_code == 0
    assert result.stdout.startswith("pandr ")


@pytest.mark.parametrize(
    ("command", "option", "values"),
    [
        ("train", "algo", ALGORITHMS),
        ("train", "preset", TRAIN_PRESETS),
        ("train", "domain", tuple(DOMAINS)),
        ("run", "select", SELECTIONS),
        ("run", "init", ADAPT_INITS),
        ("collect", "preset", tuple(COLLECT_PRESETS)),
        ("collect", "executor", EXECUTORS),
        ("models", "algo", ALGORITHMS),
    ],
)
def test_enums_are_choices_shown_in_help(command: str, option: str, values: tuple) -> None:
    text = invoke(command, "--help", env={"COLUMNS": "400"}).stdout  # unwrapped
    (line,) = [line for line in text.splitlines() if f"--{option} " in line]
    assert f"<{'|'.join(values)}>" in line
    for value in values:
        assert_one_line(invoke(command, f"--{option}", value + "x", *DOWN), 2, f"--{option}")


@pytest.mark.parametrize(
    ("args", "option"),
    [
        (["train", "--domain", "spaceship-charge", "--dataset", "d", "--algo", "bogus"], "--algo"),
        (
            ["train", "--domain", "spaceship-charge", "--dataset", "d", "--preset", "big"],
            "--preset",
        ),
        (["train", "--domain", "nope", "--dataset", "d"], "--domain"),
        (["run", "--domain", "nope"], "--domain"),
        (["run", "--domain", "ant-wind", "--select", "best"], "--select"),
        (["run", "--domain", "ant-wind", "--init", "zero"], "--init"),
        (["collect", "--domain", "nope"], "--domain"),
        (["collect", "--domain", "ant-wind", "--preset", "huge"], "--preset"),
        (["collect", "--domain", "ant-wind", "--executor", "dask"], "--executor"),
        (["models", "--algo", "bogus"], "--algo"),
        (["jobs", "--state", "sleeping"], "--state"),
        (["export", "--dataset", "d", "--format", "csv", "--out", "x"], "--format"),
        (["import", ".", "--format", "d4rl", "--dataset", "d"], "--format"),
    ],
)
def test_unknown_names_are_refused_before_any_request(args: list[str], option: str) -> None:
    assert_one_line(invoke(*args, *DOWN), 2, option, "is not one of")


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (
            ["train", "--domain", "ant-wind", "--dataset", "d", "--config", "notjson"],
            "--config: not valid JSON",
        ),
        (
            ["train", "--domain", "ant-wind", "--dataset", "d", "--config", "[1]"],
            "--config: expected a JSON object",
        ),
        (
            ["tune", "--domain", "ant-wind", "--dataset", "d", "--config", "[1]"],
            "--config: expected a JSON object",
        ),
        (
            ["tune", "--domain", "ant-wind", "--dataset", "d", "--config", '{"adapt_steps": 5}'],
            "--config: adapt_steps: set by tune itself",
        ),
        (
            ["run", "--domain", "ant-wind", "--param", "wind"],
            "--param: 'wind': expected NAME=VALUE",
        ),
        (["run", "--domain", "ant-wind", "--param", "wind_angle_deg=x"], "is not a number"),
        (["run", "--domain", "ant-wind", "--param", "bogus=1"], "bogus: unknown parameter"),
        (["run", "--domain", "ant-wind", "--variant", "99"], "variant"),
        (
            ["run", "--domain", "ant-wind", "--variant", "1", "--param", "wind_angle_deg=3"],
            "not both",
        ),
        (["jobs", "--follow"], "need a job id"),
        (["jobs", "7", "--follow", "--cancel"], "not both"),
    ],
)
def test_bad_input_is_one_line_and_nothing_is_sent(args: list[str], needle: str) -> None:
    assert_one_line(invoke(*args, *DOWN), 2, needle)


@pytest.mark.parametrize(
    "args",
    [
        ["train", "--domain", "ant-wind", "--dataset", "d"],
        ["run", "--domain", "ant-wind", "--variant", "1"],
        ["datasets"],
        ["datasets", "d"],
        ["models"],
        ["models", "3"],
        ["jobs"],
        ["jobs", "3"],
        ["jobs", "3", "--cancel"],
        ["adaptations", "--model", "3"],
    ],
)
def test_server_down_is_exit_3_naming_the_url(args: list[str]) -> None:
    assert_one_line(invoke(*args, *DOWN), 3, "cannot reach the server at http://127.0.0.1:9")


def test_pandr_server_and_token_come_from_the_environment() -> None:
    result = invoke("jobs", env={"PANDR_SERVER": "http://127.0.0.1:9", "PANDR_TOKEN": "t"})
    assert_one_line(result, 3, "http://127.0.0.1:9")


def test_debug_shows_the_traceback() -> None:
    for args, env in ((["--debug", "jobs", *DOWN], None), (["jobs", *DOWN], {"PANDR_DEBUG": "1"})):
        result = invoke(*args, env=env)
        assert result.exit_code == 3
        assert "Traceback" in result.stderr and "ConnectError" in result.stderr


@pytest.mark.slow  # a fresh interpreter
def test_a_missing_extra_names_it_in_one_line() -> None:
    # torch absent, as in the base install: importing it raises ModuleNotFoundError.
    code = (
        "import sys; sys.modules['torch'] = None; sys.argv = ['client', 'collect', "
        "'--domain', 'spaceship-charge', '--server', 'http://127.0.0.1:9']; "
        "from client.cli import app; app()"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 6, done.stderr
    assert done.stderr.strip().splitlines() == [
        "client collect: client collect needs the [collect] extra (torch is not installed): "
        "pip install 'pandr[collect]'"
    ]


@pytest.mark.parametrize("absent", ["minari", "h5py"])
def test_minari_format_without_its_extra_is_refused_before_anything(tmp_path, absent) -> None:
    out = tmp_path / "export"
    code = (
        f"import sys; sys.modules[{absent!r}] = None; sys.argv = ['client', 'export', "
        f"'--dataset', 'd', '--format', 'minari', '--out', {str(out)!r}, "
        "'--server', 'http://127.0.0.1:9']; from client.cli import app; app()"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 6, done.stderr
    assert done.stderr.strip().splitlines() == [
        f"client export: client export --format minari needs the [minari] extra ({absent} is "
        "not installed): pip install 'pandr[minari]'"
    ]
    assert not out.exists()


@pytest.mark.slow  # a fresh interpreter
def test_plot_without_matplotlib_names_the_extra_in_one_line(tmp_path) -> None:
    # matplotlib absent (the [plots] extra): refused before any request, nothing written.
    png = tmp_path / "curves.png"
    code = (
        "import sys; sys.modules['matplotlib'] = None; sys.argv = ['client', 'jobs', "
        f"'1', '--plot', {str(png)!r}, '--server', 'http://127.0.0.1:9']; "
        "from client.cli import app; app()"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 6, done.stderr
    assert done.stderr.strip().splitlines() == [
        "client jobs: client jobs --plot needs the [plots] extra (matplotlib is not "
        "installed): pip install 'pandr[plots]'"
    ]
    assert not png.exists()


def test_plot_needs_one_job_and_no_cancel(tmp_path) -> None:
    png = str(tmp_path / "curves.png")
    assert_one_line(invoke("jobs", "--plot", png, *DOWN), 2, "JOB_ID", "--plot")
    assert_one_line(invoke("jobs", "3", "--cancel", "--plot", png, *DOWN), 2, "--plot")
    assert_one_line(invoke("jobs", "3", "--plot", png, *DOWN), 3, "cannot reach the server")


def test_executor_choices_are_make_executors_kinds() -> None:
    with pytest.raises(ValueError, match=f"known: {', '.join(EXECUTORS)}\\)"):
        make_executor("bogus")
