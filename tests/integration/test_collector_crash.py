"""kill -9 of a collector worker process of `client collect` (on a real server started
with a token), once while it trains a collector and once while it rolls out a pair, then a
rerun: the dataset is complete, every pair once, no episode twice. The store sees only
whole pairs either way, so one backend (SQLite) is enough here; tests/integration/
test_crashes.py kills the server itself, on both.
"""

from __future__ import annotations

import os
import secrets
import subprocess
from collections.abc import Iterator

import pytest

from benchmarks.live_server import collect_command
from client.api import PandrClient
from client.collect.presets import get_preset
from shared.domains import get_domain
from tests.conftest import LiveServer, one_server
from tests.integration.conftest import DOMAIN
from tests.integration.processes import is_gone, kill_a_pool_worker, wait_until

pytestmark = pytest.mark.slow

TOKEN = f"crash-{secrets.token_hex(16)}"
SMOKE = get_preset("smoke")
SPEC = get_domain(DOMAIN)
COLLECTED = "crash-collect"


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    yield from one_server(tmp_path_factory.mktemp("collector-crash"), {"PANDR_TOKEN": TOKEN})


def client_of(server: LiveServer) -> PandrClient:
    return server.client(token=TOKEN)


def episode_count(client: PandrClient, dataset: str) -> int:
    try:
        return client.dataset_summary(dataset)["episodes"]
    except Exception:  # no dataset yet
        return 0


@pytest.fixture(scope="module")
def collected(server: LiveServer) -> dict:
    """`client collect` (token from PANDR_TOKEN) with one pool worker killed while it
    trains a collector and one while it rolls out a pair, then a rerun."""
    client = client_of(server)
    env = {**os.environ, "PANDR_TOKEN": TOKEN}
    command = collect_command(server.url, COLLECTED, DOMAIN, "smoke")
    first = subprocess.Popen(
        command,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    killed = [kill_a_pool_worker(first)]
    if wait_until(lambda: episode_count(client, COLLECTED) > 0 or first.poll() is not None, 180):
        if first.poll() is None:
            killed.append(kill_a_pool_worker(first))
    first_output, _ = first.communicate(timeout=300)
    assert all(wait_until(lambda pid=pid: is_gone(pid), 10) for pid in killed)
    rerun = subprocess.run(command, env=env, capture_output=True, text=True, timeout=300)
    return {
        "first": (first.returncode, first_output),
        "killed": killed,
        "rerun": (rerun.returncode, rerun.stdout + rerun.stderr),
    }


def test_a_killed_collector_worker_and_a_rerun_complete_the_dataset(server, collected) -> None:
    code, output = collected["first"]
    print(f"killed pool workers {collected['killed']}; first run exit {code}:\n{output}")
    assert code in (0, 1), output  # 0: the retries succeeded; 1: a unit failed twice
    assert "retried: collector" in output, output  # the first kill hit a training unit
    assert "Traceback" not in output, output
    assert collected["rerun"][0] == 0, collected["rerun"][1]
    client = client_of(server)
    pairs = {
        (p["variant"], p["policy"]): p["episodes"]
        for p in client.dataset_summary(COLLECTED)["pairs"]
    }
    train = SPEC.train_variants
    assert len(pairs) == len(train) ** 2
    assert set(pairs.values()) == {SMOKE.episodes_per_pair}
    episodes = list(client.iter_episodes(COLLECTED))
    assert len(episodes) == len(train) ** 2 * SMOKE.episodes_per_pair
    keys = [(e["variant"], e["policy"], e["seed"]) for e in episodes]
    assert len(set(keys)) == len(keys), "an episode was stored twice"
    prefix = f"{COLLECTED}/collector-v"
    names = [p["name"] for p in client.list_policies(DOMAIN) if p["name"].startswith(prefix)]
    assert sorted(names) == sorted(f"{prefix}{v}" for v in train + SPEC.test_variants)
