"""The store over HTTP against a real `server serve`: exact round trips and the contract."""

from __future__ import annotations

import json

import numpy as np
import pytest
import safetensors.numpy
from typer.testing import CliRunner

from client.api import ApiError
from client.cli import app as cli_app
from shared.codec import CONTENT_TYPE
from shared.domains import catalogue_json, get_domain
from tests import oneshot

pytestmark = pytest.mark.slow

DOMAIN = "swimmer-fluid"
SPEC = get_domain(DOMAIN)


def awkward_floats(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    values = rng.standard_normal(shape) * 10.0 ** rng.uniform(-300, 300, shape)
    flat = values.reshape(-1)
    specials = [-0.0, 5e-324, 2.2250738585072014e-308, 1.7976931348623157e308, 0.1, 1 / 3]
    count = min(len(specials), flat.size)
    flat[:count] = specials[:count]
    return values


def make_episode(
    rng: np.random.Generator,
    steps: int,
    variant: int | None = 3,
    policy: int | None = None,
    seed: int | None = 11,
) -> dict:
    params = dict(SPEC.variant(variant).params) if variant is not None else {}
    return {
        "variant": variant,
        "params": params,
        "policy": policy,
        "seed": seed,
        "observations": awkward_floats(rng, (steps + 1, SPEC.observation_dim)),
        "actions": awkward_floats(rng, (steps, SPEC.action_dim)),
        "rewards": rng.standard_normal(steps) * 3.0,
        "terminated": False,
        "truncated": True,
    }


def assert_same_episode(got: dict, sent: dict) -> None:
    for key in ("observations", "actions", "rewards"):
        assert got[key].dtype == np.float64, key
        assert got[key].shape == np.shape(sent[key]), key
        assert np.array_equal(
            got[key].view(np.uint64), np.asarray(sent[key], np.float64).view(np.uint64)
        ), key
    for key in ("variant", "params", "policy", "seed", "terminated", "truncated"):
        assert got[key] == sent[key], key


def weights_file() -> bytes:
    return safetensors.numpy.save(
        {
            "layer.weight": np.arange(6, dtype=np.float32).reshape(2, 3),
            "layer.bias": np.zeros(2, np.float32),
        }
    )


@pytest.mark.parametrize("post_binary", [True, False], ids=["post-binary", "post-json"])
def test_episodes_round_trip_bit_exact(store_server, unique_name, post_binary: bool) -> None:
    rng = np.random.default_rng(42)
    name = unique_name()
    with store_server.client() as client:
        client.create_dataset(name, DOMAIN, "round trip")
        sent = [
            make_episode(rng, steps, variant=v, seed=s)
            for steps, v, s in ((1, 0, None), (7, 3, 2**62), (20, None, -5))
        ]
        ids = client.post_episodes(name, sent, binary=post_binary)
        assert len(ids) == 3 and ids == sorted(ids)
        for episode_id, episode in zip(ids, sent, strict=True):
            assert_same_episode(client.get_episode(episode_id, binary=True), episode)
            assert_same_episode(client.get_episode(episode_id, binary=False), episode)


def test_metadata_listing_and_summary(store_server, unique_name) -> None:
    rng = np.random.default_rng(7)
    name = unique_name()
    with store_server.client() as client:
        created = client.create_dataset(name, DOMAIN, "a description")
        assert created["name"] == name and created["domain"] == DOMAIN
        assert created["episodes"] == 0 and created["description"] == "a description"
        policy = client.create_policy(
            DOMAIN, 3, {"hidden": [64, 64]}, weights_file(), {"return_mean": 12.5}, name="ppo-v3"
        )
        sent = [make_episode(rng, 5, variant=3, policy=policy) for _ in range(3)] + [
            make_episode(rng, 4, variant=5, policy=None) for _ in range(2)
        ]
        ids = client.post_episodes(name, sent)

        dataset = client.get_dataset(name)
        assert (dataset["episodes"], dataset["transitions"]) == (5, 23)
        assert name in {d["name"] for d in client.list_datasets()}

        page = client.list_episodes(name, variant=3, policy=policy)
        assert page["total"] == 3 and [e["id"] for e in page["episodes"]] == ids[:3]
        first = page["episodes"][0]
        assert first["length"] == 5 and first["dataset"] == name
        assert first["return"] == pytest.approx(float(sent[0]["rewards"].sum()))
        assert client.list_episodes(name, variant=5)["total"] == 2
        paged = client.list_episodes(name, limit=2, offset=3)
        assert [e["id"] for e in paged["episodes"]] == ids[3:5] and paged["total"] == 5

        summary = client.dataset_summary(name)
        assert (summary["episodes"], summary["transitions"]) == (5, 23)
        pairs = {(p["variant"], p["policy"]): p for p in summary["pairs"]}
        assert set(pairs) == {(3, policy), (5, None)}
        returns = [float(e["rewards"].sum()) for e in sent[:3]]
        assert pairs[(3, policy)]["episodes"] == 3
        assert pairs[(3, policy)]["return_mean"] == pytest.approx(np.mean(returns))
        assert pairs[(3, policy)]["return_std"] == pytest.approx(np.std(returns))


def test_policies_round_trip(store_server) -> None:
    weights = weights_file()
    with store_server.client() as client:
        policy_id = client.create_policy(
            "ant-wind",
            4,
            {"kind": "mlp", "hidden": [64, 64]},
            weights,
            {"steps": 1000, "return": 3.5},
            name="p4",
        )
        policy = client.get_policy(policy_id)
        assert policy["domain"] == "ant-wind" and policy["variant"] == 4
        assert policy["architecture"] == {"kind": "mlp", "hidden": [64, 64]}
        assert policy["stats"] == {"steps": 1000, "return": 3.5} and policy["name"] == "p4"
        assert policy["weights_bytes"] == len(weights)
        assert client.get_policy_weights(policy_id) == weights
        listed = client.list_policies(domain="ant-wind")
        assert policy_id in {p["id"] for p in listed}
        assert all(p["domain"] == "ant-wind" for p in listed)
        assert policy_id not in {p["id"] for p in client.list_policies(domain="swimmer-fluid")}
        with pytest.raises(ApiError) as missing:
            client.get_policy(10**9)
        assert missing.value.status == 404 and "policy" in missing.value.detail


def test_health_ready_and_domains(store_server) -> None:
    with store_server.client() as client:
        assert client.health() == {"status": "ok"}
        ready = client.ready()
        assert ready["status"] == "ready" and ready["schema_revision"] == ready["head_revision"]
        served = client.domains()
    assert served == json.loads(json.dumps(catalogue_json()))
    # `client domains --json` (the command in this process: what it prints, not how the
    # interpreter starts, is the point here)
    printed = CliRunner().invoke(cli_app, ["domains", "--json"])
    assert printed.exit_code == 0, printed.output
    assert served == json.loads(printed.stdout)


def test_binary_episode_is_served_only_when_asked(store_server, unique_name) -> None:
    rng = np.random.default_rng(3)
    name = unique_name()
    with store_server.client() as client:
        client.create_dataset(name, DOMAIN)
        (episode_id,) = client.post_episodes(name, [make_episode(rng, 2)])
    plain = oneshot.get(f"{store_server.url}/episodes/{episode_id}")
    assert plain.headers["content-type"].startswith("application/json")
    assert plain.json()["length"] == 2
    binary = oneshot.get(
        f"{store_server.url}/episodes/{episode_id}", headers={"Accept": CONTENT_TYPE}
    )
    assert binary.headers["content-type"] == CONTENT_TYPE
    assert binary.content[8:].lstrip().startswith(b"{")


def test_data_survives_a_kill_and_restart(backend_factory, unique_name) -> None:
    server = backend_factory()
    rng = np.random.default_rng(9)
    name = unique_name()
    sent = [make_episode(rng, 30) for _ in range(4)]
    with server.client() as client:
        client.create_dataset(name, DOMAIN)
        ids = client.post_episodes(name, sent)
    server.restart(hard=True)  # SIGKILL: no clean shutdown, no final checkpoint
    with server.client() as client:
        assert client.get_dataset(name)["episodes"] == 4
        for episode_id, episode in zip(ids, sent, strict=True):
            assert_same_episode(client.get_episode(episode_id, binary=True), episode)
