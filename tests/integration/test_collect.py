"""`client collect` against a real server: the smoke preset end to end.

Every (train variant, train collector) pair holds the preset's episodes, a rerun adds
nothing, Ctrl-C leaves no partial pair, and the Ray executor reproduces the local one.
"""

from __future__ import annotations

import signal
import subprocess
import time

import pytest

from benchmarks.live_server import collect_args, collect_command
from client.api import PandrClient
from client.collect.presets import get_preset
from shared.domains import get_domain
from tests.integration.conftest import invoke_client

pytestmark = pytest.mark.slow

DOMAIN = "spaceship-charge"
SPEC = get_domain(DOMAIN)
SMOKE = get_preset("smoke")


def run_collect(url: str, dataset: str, *extra: str, timeout: float = 600) -> str:
    command = collect_command(url, dataset, DOMAIN, "smoke", *extra)
    done = subprocess.run(command, capture_output=True, text=True, timeout=timeout)
    assert done.returncode == 0, done.stdout + done.stderr
    return done.stdout + done.stderr


def collect_here(url: str, dataset: str, preset: str = "smoke") -> subprocess.CompletedProcess:
    """`client collect` in this process: for runs that find their work done or refuse it
    (no interpreter to start; a run with work to do keeps its own process, `run_collect`)."""
    return invoke_client(*collect_args(url, dataset, DOMAIN, preset))


def collectors(client: PandrClient, dataset: str) -> dict[int, dict]:
    """Collector variant -> policy, for the dataset's collectors."""
    prefix = f"{dataset}/collector-v"
    return {
        int(p["name"][len(prefix) :]): p
        for p in client.list_policies(DOMAIN)
        if (p["name"] or "").startswith(prefix)
    }


def pair_returns(client: PandrClient, dataset: str) -> dict[tuple[int, int], tuple[int, float]]:
    """(variant, collector variant) -> (episodes, mean return)."""
    variant_of = {p["id"]: v for v, p in collectors(client, dataset).items()}
    return {
        (pair["variant"], variant_of[pair["policy"]]): (pair["episodes"], pair["return_mean"])
        for pair in client.dataset_summary(dataset)["pairs"]
    }


# The session's smoke dataset (tests/conftest.py) is this module's local collection: the
# same `client collect --preset smoke` of DOMAIN, collected once for every test that needs it.


def test_smoke_fills_every_pair_and_uploads_every_collector(live_server, smoke_dataset) -> None:
    client = live_server.client()
    dataset = smoke_dataset
    policies = collectors(client, dataset)
    assert sorted(policies) == SPEC.train_variants + SPEC.test_variants
    for variant, policy in policies.items():
        assert policy["variant"] == variant
        assert policy["architecture"]["obs_dim"] == 2 and policy["architecture"]["act_dim"] == 2
        assert policy["stats"]["preset"] == "smoke" and policy["stats"]["seed"] == 0
        assert policy["stats"]["training_steps"] >= SMOKE.steps_for(DOMAIN)
        assert len(client.get_policy_weights(policy["id"])) == policy["weights_bytes"]
    pairs = pair_returns(client, dataset)
    train = SPEC.train_variants
    assert sorted(pairs) == [(v, p) for v in train for p in train]
    assert {count for count, _ in pairs.values()} == {SMOKE.episodes_per_pair}
    # Test-variant collectors (the oracle) feed no offline data.
    test_ids = {policies[v]["id"] for v in SPEC.test_variants}
    assert not test_ids & {p["policy"] for p in client.dataset_summary(dataset)["pairs"]}


def test_a_second_run_adds_nothing(live_server, smoke_dataset) -> None:
    client = live_server.client()
    dataset = smoke_dataset
    before_ids = {v: p["id"] for v, p in collectors(client, dataset).items()}
    before = client.dataset_summary(dataset)
    done = collect_here(live_server.url, dataset)
    assert done.returncode == 0, done.stdout + done.stderr
    output = done.stdout + done.stderr
    after = client.dataset_summary(dataset)
    assert (after["episodes"], after["transitions"]) == (before["episodes"], before["transitions"])
    assert after["episodes"] == len(SPEC.train_variants) ** 2 * SMOKE.episodes_per_pair
    assert {v: p["id"] for v, p in collectors(client, dataset).items()} == before_ids
    assert "│ collectors │    0 │                       20 │" in output


def test_a_rerun_with_another_preset_is_refused(live_server, smoke_dataset) -> None:
    done = collect_here(live_server.url, smoke_dataset, "quick")
    assert done.returncode == 1
    message = " ".join((done.stdout + done.stderr).split())  # rich wraps long lines
    assert "trained with another preset ('smoke', not 'quick')" in message


def test_ray_executor_gives_the_same_returns(live_server, smoke_dataset) -> None:
    pytest.importorskip("ray")
    client = live_server.client()
    run_collect(live_server.url, "collect-ray-smoke", "--executor", "ray", "--workers", "2")
    local = pair_returns(client, smoke_dataset)
    ray = pair_returns(client, "collect-ray-smoke")
    assert ray.keys() == local.keys()
    for key, (count, mean) in local.items():
        assert ray[key][0] == count
        assert ray[key][1] == pytest.approx(mean, rel=1e-9, abs=1e-15), key
    local_stats = {
        v: p["stats"]["return_mean"] for v, p in collectors(client, smoke_dataset).items()
    }
    ray_stats = {
        v: p["stats"]["return_mean"] for v, p in collectors(client, "collect-ray-smoke").items()
    }
    assert ray_stats == local_stats


def copy_collectors(client: PandrClient, source: str, target: str) -> None:
    """`source`'s collectors as `target`'s (same weights and stats): what a run of `target`
    interrupted after its collector stage left, so the next one begins with the pairs."""
    for variant, policy in collectors(client, source).items():
        client.create_policy(
            DOMAIN,
            variant,
            policy["architecture"],
            client.get_policy_weights(policy["id"]),
            policy["stats"],
            name=f"{target}/collector-v{variant}",
        )


def test_ctrl_c_leaves_no_partial_pair_and_a_rerun_resumes(live_server, smoke_dataset) -> None:
    """Ctrl-C once the pair stage has begun, on a dataset whose collectors are stored (the
    smoke dataset's), so the run goes straight to its pairs. spaceship's 225 smoke pairs go
    up one request each, over seconds, and the loop below polls every 50 ms, so the
    interrupt lands well inside the stage. The child gets SIGINT's default disposition
    (_default_sigint): a shell's background job (`nohup ... &`) inherits it ignored, and
    Python then installs no Ctrl-C handler."""
    client = live_server.client()
    dataset = "collect-interrupted"
    copy_collectors(client, smoke_dataset, dataset)
    command = collect_command(live_server.url, dataset, DOMAIN, "smoke")
    # A shell starting a job in the background (`cmd &`) hands it SIGINT ignored, and Python
    # then installs no Ctrl-C handler: give the child the terminal's default, as a user has.
    process = subprocess.Popen(
        command,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        preexec_fn=_default_sigint,
    )
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and process.poll() is None:
        if _episodes(client, dataset) > 0:  # stage 2 has begun
            break
        time.sleep(0.05)
    process.send_signal(signal.SIGINT)
    output, _ = process.communicate(timeout=60)
    assert process.returncode == 130, output
    assert "interrupted" in output
    counts = {count for count, _ in pair_returns(client, dataset).values()}
    assert counts <= {SMOKE.episodes_per_pair}
    stored = _episodes(client, dataset)
    print(f"interrupted with {stored} of the pair stage's episodes stored")
    assert 0 < stored < len(SPEC.train_variants) ** 2 * SMOKE.episodes_per_pair
    run_collect(live_server.url, dataset)
    pairs = pair_returns(client, dataset)
    assert len(pairs) == len(SPEC.train_variants) ** 2
    assert {count for count, _ in pairs.values()} == {SMOKE.episodes_per_pair}
    # A pair holding another count (not something collect makes) is reported, left alone.
    first = client.list_episodes(dataset, limit=1)["episodes"][0]
    episode = client.get_episode(first["id"], binary=True)
    client.post_episodes(dataset, [{k: v for k, v in episode.items() if k != "id"}])
    done = collect_here(live_server.url, dataset)
    message = " ".join((done.stdout + done.stderr).split())
    assert done.returncode == 1, message
    assert f"holds {SMOKE.episodes_per_pair + 1} episodes, not {SMOKE.episodes_per_pair}" in message
    assert _episodes(client, dataset) == len(SPEC.train_variants) ** 2 * SMOKE.episodes_per_pair + 1


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _episodes(client: PandrClient, dataset: str) -> int:
    try:
        return client.dataset_summary(dataset)["episodes"]
    except Exception:  # the dataset does not exist yet
        return 0
