"""`client export` and `client import` against a real `server serve`, on real
spaceship-charge rollouts: bit-exact round trips in both formats, a recording by Minari's
own DataCollector, reruns, and bad input that stores nothing (docs/exchange.md)."""

from __future__ import annotations

import json
import uuid
from pathlib import Path

import minari
import numpy as np
import pytest
import safetensors.numpy

from client.exchange.transfer import kept_policies
from shared.domains import get_domain, make_env
from tests.integration.conftest import invoke_client

DOMAIN = "spaceship-charge"
SPEC = get_domain(DOMAIN)
FORMATS = ("minari", "pandr")


def rollout(variant: int, seed: int, policy: int | None) -> dict:
    """One real episode, float64 actions off the float32 grid (a float32 copy would show)."""
    env = make_env(DOMAIN, variant)
    rng = np.random.default_rng(seed)
    observation, _ = env.reset(seed=seed)
    observations, actions, rewards = [observation], [], []
    terminated = truncated = False
    while not (terminated or truncated):
        action = rng.uniform(-3.0, 3.0, SPEC.action_dim)
        observation, reward, terminated, truncated, _ = env.step(action)
        observations.append(observation)
        actions.append(action)
        rewards.append(reward)
    env.close()
    return {
        "variant": variant,
        "params": dict(SPEC.variant(variant).params),
        "policy": policy,
        "seed": seed,
        "observations": np.array(observations, dtype=np.float64),
        "actions": np.array(actions),
        "rewards": np.array(rewards, dtype=np.float64),
        "terminated": bool(terminated),
        "truncated": bool(truncated),
    }


def odd_episode(seed: int, high_deg: float) -> dict:
    """No variant, partial params, -0.0, a subnormal, huge values, truncated."""
    rng = np.random.default_rng(seed)
    observations = rng.standard_normal((4, SPEC.observation_dim)) * 1e300
    observations[0] = [-0.0, 5e-324]
    return {
        "variant": None,
        "params": {"charge_angle_high_deg": high_deg},
        "policy": None,
        "seed": seed,
        "observations": observations,
        "actions": rng.standard_normal((3, SPEC.action_dim)) / 3.0,
        "rewards": np.array([0.1, 1 / 3, -2.5e-310]),
        "terminated": False,
        "truncated": True,
    }


def weights() -> bytes:
    return safetensors.numpy.save({"layer.weight": np.ones((2, 2), np.float32)})


@pytest.fixture(scope="module")
def stored(live_server) -> dict:
    """Two pairs with a collector policy, one without, and two odd episodes: no variant,
    no policy, two parameter sets (two Minari datasets)."""
    name = f"exchange-{uuid.uuid4().hex[:8]}"
    with live_server.client() as client:
        client.create_dataset(name, DOMAIN, "exchange source")
        policy = client.create_policy(
            DOMAIN, 2, {"hidden": [8]}, weights(), {}, name=f"{name}/collector-v2"
        )
        episodes = [rollout(2, seed, policy) for seed in (1, 2)]
        episodes += [rollout(7, seed, policy) for seed in (3, 4)]
        episodes += [rollout(7, 5, None), odd_episode(6, 33.3), odd_episode(7, 40.0)]
        client.post_episodes(name, episodes)
    return {"name": name, "policy": policy, "episodes": {e["seed"]: e for e in episodes}}


def cli(server, *args: str) -> tuple[int, dict | str]:
    done = invoke_client(*args, "--server", server.url, "--json")
    if done.returncode != 0:
        return done.returncode, done.stderr
    return 0, json.loads(done.stdout)


def stored_episodes(client, dataset: str) -> dict[int, dict]:
    return {
        meta["seed"]: client.get_episode(meta["id"], binary=True)
        for meta in client.iter_episodes(dataset)
    }


def assert_bit_exact(got: dict, sent: dict) -> None:
    for key in ("observations", "actions", "rewards"):
        expected = np.asarray(sent[key], np.float64)
        assert got[key].shape == expected.shape, key
        assert np.array_equal(got[key].view(np.uint64), expected.view(np.uint64)), key
    for key in ("variant", "params", "policy", "seed", "terminated", "truncated"):
        assert got[key] == sent[key], key


def export(server, dataset: str, fmt: str, out: Path) -> dict:
    code, report = cli(server, "export", "--dataset", dataset, "--format", fmt, "--out", str(out))
    assert code == 0, report
    return report


@pytest.mark.parametrize("fmt", FORMATS)
def test_round_trip_is_bit_exact_and_a_rerun_stores_nothing(
    live_server, stored, unique_name, tmp_path, fmt: str
) -> None:
    out = tmp_path / "export"
    report = export(live_server, stored["name"], fmt, out)
    assert (report["episodes"], report["format"]) == (7, fmt)
    target = unique_name("imported")
    args = ("import", str(out), "--format", fmt, "--dataset", target)
    code, first = cli(live_server, *args)
    assert code == 0, first
    assert first["created"] and first["dropped_policies"] == []
    assert first["episodes_without_policy"] == 3
    with live_server.client() as client:
        got = stored_episodes(client, target)
        assert sorted(got) == sorted(stored["episodes"])
        for seed, sent in stored["episodes"].items():
            assert_bit_exact(got[seed], sent)
        code, again = cli(live_server, *args)
        assert code == 0, again
        assert not again["created"] and again["ids"] == first["ids"]
        assert client.get_dataset(target)["episodes"] == 7


def test_minari_export_is_minaris_own(live_server, stored, tmp_path, monkeypatch) -> None:
    out = tmp_path / "minari"
    report = export(live_server, stored["name"], "minari", out)
    policy = stored["policy"]
    prefix = f"pandr/{stored['name']}"
    assert report["written"] == [
        f"{prefix}/variant-2-policy-{policy}-v0",
        f"{prefix}/variant-7-policy-{policy}-v0",
        f"{prefix}/variant-7-policy-none-v0",
        f"{prefix}/variant-none-policy-none-v0",
        f"{prefix}/variant-none-policy-none-params-2-v0",
    ]
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(out))
    assert sorted(minari.list_local_datasets()) == sorted(report["written"])
    pair = minari.load_dataset(report["written"][1])
    assert pair.spec.total_episodes == 2
    assert pair.storage.metadata["algorithm_name"] == f"{stored['name']}/collector-v2"
    env = pair.recover_environment()
    assert env.spec.kwargs == SPEC.variant(7).params
    env.close()
    split = [minari.load_dataset(i).env_spec.kwargs for i in report["written"][-2:]]
    assert [kwargs["charge_angle_high_deg"] for kwargs in split] == [33.3, 40.0]
    for episode in pair.iterate_episodes():
        sent = stored["episodes"][3 + episode.id]
        assert np.array_equal(episode.actions, sent["actions"])
        assert episode.terminations.tolist() == [False] * (len(sent["rewards"]) - 1) + [
            sent["terminated"]
        ]
        assert not episode.truncations.any()


def test_import_of_a_data_collector_recording(
    live_server, unique_name, tmp_path, monkeypatch
) -> None:
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    collector = minari.DataCollector(make_env(DOMAIN, 3))
    collector.action_space.seed(0)
    for seed in range(3):
        collector.reset(seed=seed)
        terminated = truncated = False
        while not (terminated or truncated):
            _, _, terminated, truncated, _ = collector.step(collector.action_space.sample())
    recording = collector.create_dataset(
        "recorded/spaceship-v0",
        algorithm_name="random",
        author="tests",
        author_email="tests@example.invalid",
        code_permalink="tests/integration/test_exchange.py",
        description="random actions",
    )
    collector.close()
    target = unique_name("recorded")
    code, report = cli(
        live_server, "import", str(tmp_path / "minari"), "--format", "minari", "--dataset", target
    )
    assert code == 0, report
    assert (report["created"], report["episodes"], report["episodes_without_policy"]) == (
        True,
        3,
        3,
    )
    with live_server.client() as client:
        assert client.get_dataset(target)["domain"] == DOMAIN
        got = stored_episodes(client, target)
    for episode in recording.iterate_episodes():
        sent = {
            "variant": 3,
            "params": dict(SPEC.variant(3).params),
            "policy": None,
            "seed": episode.id,
            "observations": episode.observations,
            "actions": episode.actions,
            "rewards": episode.rewards,
            "terminated": bool(episode.terminations[-1]),
            "truncated": bool(episode.truncations[-1]),
        }
        assert_bit_exact(got[episode.id], sent)


def test_kept_policies_need_the_same_id_domain_and_name(live_server, stored) -> None:
    policy, name = stored["policy"], f"{stored['name']}/collector-v2"
    with live_server.client() as client:
        kept = kept_policies(client, DOMAIN, {policy: name})
        renamed = kept_policies(client, DOMAIN, {policy: "another-collector"})
        elsewhere = kept_policies(client, "ant-wind", {policy: name})
    assert (kept, renamed, elsewhere) == ({policy: policy}, {policy: None}, {policy: None})


@pytest.fixture(scope="module")
def exports(live_server, stored, tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("exports")
    for fmt in FORMATS:
        export(live_server, stored["name"], fmt, root / fmt)
    return {fmt: root / fmt for fmt in FORMATS}


def assert_refused(done, code: int, needle: str) -> None:
    assert done.returncode == code, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], done.stderr
    assert "Traceback" not in done.stderr


def import_into(server, path: Path, fmt: str, dataset: str):
    return invoke_client(
        "import", str(path), "--format", fmt, "--dataset", dataset, "--server", server.url
    )


@pytest.mark.parametrize(
    ("source", "fmt", "needle"),
    [
        ("missing", "minari", "does not exist"),
        ("minari", "pandr", "holds no manifest.json"),
        ("pandr", "minari", "no Minari dataset"),
        ("other-domain", "pandr", "episodes[0].observations: width 2, expected 27"),
    ],
)
def test_bad_files_are_refused_in_one_line_and_nothing_is_stored(
    live_server, exports, unique_name, tmp_path, source: str, fmt: str, needle: str
) -> None:
    path = exports.get(source, tmp_path / source)
    if source == "other-domain":
        path.mkdir()
        for file in exports["pandr"].iterdir():
            (path / file.name).write_bytes(file.read_bytes())
        manifest = json.loads((path / "manifest.json").read_text())
        (path / "manifest.json").write_text(json.dumps({**manifest, "domain": "ant-wind"}))
    target = unique_name("refused")
    assert_refused(import_into(live_server, path, fmt, target), 2, needle)
    with live_server.client() as client:
        assert target not in {d["name"] for d in client.list_datasets()}


def test_import_into_a_dataset_of_another_domain_stores_nothing(
    live_server, exports, unique_name
) -> None:
    target = unique_name("ant")
    with live_server.client() as client:
        client.create_dataset(target, "ant-wind")
        done = import_into(live_server, exports["minari"], "minari", target)
        assert_refused(done, 4, "belongs to 'ant-wind', the files to 'spaceship-charge'")
        assert client.get_dataset(target)["episodes"] == 0


def test_export_of_an_unknown_dataset_writes_nothing(live_server, tmp_path) -> None:
    out = tmp_path / "out"
    done = invoke_client(
        "export",
        "--dataset",
        "no-such-dataset",
        "--format",
        "minari",
        "--out",
        str(out),
        "--server",
        live_server.url,
    )
    assert_refused(done, 4, "no dataset named 'no-such-dataset'")
    assert list(tmp_path.iterdir()) == []


def test_export_refuses_a_folder_that_holds_something(live_server, stored, tmp_path) -> None:
    (tmp_path / "kept.txt").write_text("mine")
    done = invoke_client(
        "export",
        "--dataset",
        stored["name"],
        "--format",
        "pandr",
        "--out",
        str(tmp_path),
        "--server",
        live_server.url,
    )
    assert_refused(done, 2, "exists and is not an empty folder")
    assert [p.name for p in tmp_path.iterdir()] == ["kept.txt"]
