"""The CLI against a real server: refusals as one line with their exit codes, the resource
commands (tables and --json), and Ctrl-C during `client train`. The commands run in this
process (`invoke_client`) except where the process is what is tested: a stopped server
refusing three commands at once, and the signal."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor

import pytest

from tests.conftest import LiveServer, ServerFactory
from tests.integration.conftest import DOMAIN, invoke_client, run_client, wait_for_job

pytestmark = pytest.mark.slow

LONG_CONFIG = '{"representation_steps": 200000}'
TOKEN = "s3cret"


def one_line(done: subprocess.CompletedProcess[str], code: int, *needles: str) -> str:
    assert done.returncode == code, (done.stdout, done.stderr)
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


def test_an_unknown_dataset_is_exit_4_naming_it(live_server) -> None:
    done = invoke_client(
        "train", "--domain", DOMAIN, "--dataset", "no-such-dataset", "--server", live_server.url
    )
    one_line(done, 4, "404", "GET /datasets/no-such-dataset", "dataset")
    one_line(invoke_client("datasets", "no-such-dataset", "--server", live_server.url), 4, "404")
    one_line(invoke_client("models", "999999", "--server", live_server.url), 4, "404", "model")
    one_line(invoke_client("jobs", "999999", "--server", live_server.url), 4, "404", "job")


def test_a_field_the_server_refuses_is_exit_4_naming_it(live_server, smoke_dataset) -> None:
    before = len(live_server.client().list_jobs())
    done = invoke_client(
        "train",
        "--domain",
        DOMAIN,
        "--dataset",
        smoke_dataset,
        "--preset",
        "smoke",
        "--config",
        '{"learning_speed": 3}',
        "--server",
        live_server.url,
    )
    one_line(done, 4, "422", "POST /jobs", "learning_speed")
    done = invoke_client(
        "train", "--domain", "ant-wind", "--dataset", smoke_dataset, "--server", live_server.url
    )
    one_line(done, 4, "--domain", f"belongs to {DOMAIN!r}")
    assert len(live_server.client().list_jobs()) == before


@pytest.fixture(scope="module")
def token_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    """A server whose reads need a token, for the token test and then the stopped-server
    test, which stops it (so it comes last of the two): one server start for both."""
    factory = ServerFactory(tmp_path_factory.mktemp("cli-token"))
    try:
        yield factory(env={"PANDR_TOKEN": TOKEN, "PANDR_READ_REQUIRES_TOKEN": "1"})
    finally:
        factory.stop_all()


def test_the_token_comes_from_the_option_or_the_environment(token_server) -> None:
    server = token_server
    one_line(invoke_client("datasets", "--server", server.url), 4, "401")
    assert invoke_client("datasets", "--server", server.url, "--token", TOKEN).returncode == 0
    done = invoke_client(
        "datasets", "--json", env={"PANDR_SERVER": server.url, "PANDR_TOKEN": TOKEN}
    )
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout) == []


def test_a_stopped_server_is_exit_3_naming_its_url(token_server) -> None:
    server = token_server
    assert invoke_client("datasets", "--server", server.url, "--token", TOKEN).returncode == 0
    server.stop()
    commands = (
        ["datasets"],
        ["run", "--domain", DOMAIN, "--variant", "3"],
        ["train", "--domain", DOMAIN, "--dataset", "d"],
    )
    # At once: each spends its seconds in the client's retries of the refused connection.
    with ThreadPoolExecutor(len(commands)) as pool:
        done = list(
            pool.map(lambda command: run_client(*command, "--server", server.url), commands)
        )
    for answer in done:
        one_line(answer, 3, f"cannot reach the server at {server.url}")


def test_resource_commands_as_tables_and_json(live_server, smoke_dataset, smoke_models) -> None:
    url = ["--server", live_server.url]
    job = smoke_models["pandr"]
    as_json = {
        name: json.loads(invoke_client(*name.split(), *url, "--json").stdout)
        for name in (
            "datasets",
            f"datasets {smoke_dataset}",
            "models",
            f"models {job['model']}",
            "jobs",
            f"jobs {job['id']}",
            f"adaptations --model {job['model']}",
        )
    }
    assert smoke_dataset in {d["name"] for d in as_json["datasets"]}
    assert as_json[f"datasets {smoke_dataset}"]["summary"]["pairs"]
    assert job["model"] in {m["id"] for m in as_json["models"]}
    assert as_json[f"models {job['model']}"]["algorithm"] == "pandr"
    assert job["id"] in {j["id"] for j in as_json["jobs"]}
    assert as_json[f"jobs {job['id']}"]["state"] == "succeeded"
    assert all(a["model"] == job["model"] for a in as_json[f"adaptations --model {job['model']}"])
    for command in (
        "datasets",
        f"datasets {smoke_dataset}",
        "models",
        f"models {job['model']}",
        "jobs --state succeeded",
        f"jobs {job['id']}",
        "adaptations",
    ):
        done = invoke_client(*command.split(), *url)
        assert done.returncode == 0, done.stderr
        assert "┃" in done.stdout, done.stdout  # a rich table
    followed = invoke_client("jobs", str(job["id"]), "--follow", "--json", *url)
    assert followed.returncode == 0 and json.loads(followed.stdout)["state"] == "succeeded"


@pytest.mark.parametrize("cancel", [False, True])
def test_ctrl_c_during_train_leaves_the_job_or_cancels_it(
    live_server, smoke_dataset, cancel: bool
) -> None:
    client = live_server.client()
    before = {j["id"] for j in client.list_jobs()}
    command = [
        sys.executable,
        "-m",
        "client.cli",
        "train",
        "--domain",
        DOMAIN,
        "--dataset",
        smoke_dataset,
        "--preset",
        "smoke",
        "--config",
        LONG_CONFIG,
        "--server",
        live_server.url,
    ]
    if cancel:
        command.append("--cancel-on-interrupt")
    process = subprocess.Popen(
        command,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=_default_sigint,
    )
    job_id = _wait_new_job(client, before)
    time.sleep(1.0)  # following it
    process.send_signal(signal.SIGINT)
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == 130, stderr
    last = stderr.strip().splitlines()[-1]
    try:
        if cancel:
            assert last in (
                f"interrupted: job {job_id} cancelled",
                f"interrupted: job {job_id} asked to stop (its worker obeys)",
            )
            assert wait_for_job(client, job_id)["state"] == "cancelled"
        else:
            assert f"`client jobs {job_id} --follow --server {live_server.url}`" in last
            assert client.get_job(job_id)["state"] in ("queued", "running")
    finally:
        if client.get_job(job_id)["state"] in ("queued", "running"):
            client.cancel_job(job_id)
        wait_for_job(client, job_id)


def _wait_new_job(client, before: set[int], timeout_s: float = 60) -> int:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        new = {j["id"] for j in client.list_jobs()} - before
        if new:
            return new.pop()
        time.sleep(0.1)
    raise AssertionError("no job was submitted")


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)
