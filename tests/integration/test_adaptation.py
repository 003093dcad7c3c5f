"""The adaptation journey end to end: smoke collection, training, `client run --json`."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from safetensors.numpy import load as load_safetensors

from client.api import ApiError, http_client, parse_server_timing
from client.commands.run import REPORT_KEYS
from server.learning.checkpoint import model_from_safetensors
from shared.decoder import Decoder
from shared.domains import get_domain
from shared.value import ValueFunction
from tests.integration.conftest import DOMAIN, invoke_client

pytestmark = pytest.mark.slow

SPEC = get_domain(DOMAIN)


def _context(steps: int = 50, obs_dim: int = SPEC.observation_dim) -> dict:
    rng = np.random.default_rng(0)
    return {
        "observations": rng.uniform(0, 5, (steps, obs_dim)).tolist(),
        "actions": rng.uniform(-3, 3, (steps, SPEC.action_dim)).tolist(),
        "rewards": [0.0] * steps,
        "next_observations": rng.uniform(0, 5, (steps, obs_dim)).tolist(),
    }


@pytest.mark.parametrize("select", ["predicted", "online"])
def test_client_run_adapts_acts_and_records_the_outcome(live_server, smoke_models, select) -> None:
    model = smoke_models["pandr"]["model"]
    variant = SPEC.test_variants[0]
    done = invoke_client(
        "run",
        "--domain",
        DOMAIN,
        "--variant",
        str(variant),
        "--model",
        str(model),
        "--episodes",
        "3",
        "--select",
        select,
        "--server",
        live_server.url,
        "--json",
    )
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert list(report) == list(REPORT_KEYS)
    assert report["variant"] == variant and report["selection"] == select
    assert report["params"] == SPEC.variant(variant).params
    assert 0.0 <= report["adapted_return"] <= 1.0 and 0.0 <= report["probe_return"] <= 1.0
    assert (report["extra_episodes"] > 0) == (select == "online")
    recorded = {a["id"]: a for a in live_server.client().list_adaptations(model=model)}
    outcome = recorded[report["adaptation"]]
    assert outcome["selection"] == select
    assert len(outcome["returns"]) == 3
    assert math.isclose(outcome["return_mean"], report["adapted_return"], rel_tol=1e-9)


def test_client_run_accepts_an_off_grid_variant(live_server, smoke_models) -> None:
    done = invoke_client(
        "run",
        "--domain",
        DOMAIN,
        "--param",
        "charge_angle_low_deg=7",
        "--param",
        "charge_angle_high_deg=9",
        "--episodes",
        "2",
        "--server",
        live_server.url,
        "--json",
    )
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["variant"] is None
    assert report["params"] == {"charge_angle_low_deg": 7.0, "charge_angle_high_deg": 9.0}


def test_adapt_answers_for_both_value_kinds(live_server, smoke_models) -> None:
    client = live_server.client()
    for algorithm, method in (("pandr", "gradient_ascent"), ("pdvf", "closed_form")):
        model = smoke_models[algorithm]["model"]
        inferred = client.infer_context(model, _context())
        assert len(inferred["z_e"]) == 8 and inferred["nearest"]
        assert {n["variant"] for n in inferred["nearest"]} <= set(SPEC.train_variants)
        answer = client.adapt(
            model, [[2.5, 0.2]], z_e=inferred["z_e"], steps=20, starts=4, record_every=5
        )
        assert answer["method"] == method
        assert answer["predicted_value"] == max(c["predicted_value"] for c in answer["candidates"])
        if method == "gradient_ascent":
            assert [c["step"] for c in answer["candidates"]] == [0, 5, 10, 15, 20]
        decoder_bytes = client.get_decoder(model)
        assert load_safetensors(decoder_bytes)
        actions = (
            Decoder.from_bytes(decoder_bytes)
            .policy(answer["z_pi"])
            .act(np.array([[2.5, 0.2], [1.0, 1.0]]))
        )
        assert actions.shape == (2, SPEC.action_dim)
        assert np.all(np.abs(actions) <= 3.0 + 1e-9)


def test_the_value_file_scores_the_collectors_as_adapt_does(live_server, smoke_models) -> None:
    client = live_server.client()
    state = [[2.5, 0.2]]
    for algorithm in ("pandr", "pandr-c"):
        model = smoke_models[algorithm]["model"]
        response = client._http.get(f"/models/{model}/value")
        assert response.status_code == 200, response.text
        assert response.headers["content-type"] == "application/vnd.pandr.value+safetensors"
        value = ValueFunction.from_bytes(client.get_value(model))
        assert (value.config.heads > 1) == (algorithm == "pandr-c")
        trained = model_from_safetensors(
            client.get_model_weights(model), client.get_model(model)["config"]
        )
        answer = client.adapt(model, state, z_e=[0.0] * 8, steps=0)
        z_pi = [row["z_pi"] for row in answer["policies"]]
        assert z_pi == trained.policy_centroids.tolist()
        assert answer["ranked"] in answer["policies"]
        # The client's numpy heads give the server's scores of the collectors.
        heads = value.heads(np.array(state), np.zeros(8), np.array(z_pi))[:, 0, :]
        scale = value.config.return_high - value.config.return_low
        for k, row in enumerate(answer["policies"]):
            assert row["predicted_value"] == pytest.approx(
                value.config.return_low + scale * heads[:, k].mean(), rel=1e-4, abs=1e-4
            )
            assert row["predicted_std"] == pytest.approx(
                scale * heads[:, k].std(), rel=1e-4, abs=1e-4
            )


def test_the_value_file_is_refused_without_a_neural_value(live_server, smoke_models) -> None:
    client = live_server.client()
    _refused(lambda: client.get_value(10_000), 404, "model")
    pdvf = smoke_models["pdvf"]["model"]
    _refused(lambda: client.get_value(pdvf), 409, "quadratic")
    _refused(lambda: client.get_value(pdvf), 409, f"model {pdvf} (pdvf)")


def test_answers_say_where_their_time_went(live_server, smoke_models) -> None:
    model = smoke_models["pandr"]["model"]
    with http_client(base_url=live_server.url, timeout=60) as http:
        answers = [
            http.post("/infer-context", json={"model": model, "context": _context()}),
            http.post(
                "/adapt",
                json={
                    "model": model,
                    "z_e": [0.0] * 8,
                    "initial_states": [[2.5, 0.2]],
                    "steps": 200,
                },
            ),
        ]
    timings = []
    for answer in answers:
        assert answer.status_code == 200, answer.text
        timings.append(parse_server_timing(answer.headers["server-timing"]))
    for timing in timings:
        assert set(timing) == {"compute", "service"}
        assert 0.0 < timing["compute"] < timing["service"] < 60_000.0
    # 200 steps x 16 starts of gradient ascent against one encoder pass over 50 steps
    assert timings[1]["compute"] > timings[0]["compute"]


def _refused(call, status: int, field: str) -> None:
    with pytest.raises(ApiError) as error:
        call()
    assert error.value.status == status, error.value
    assert field in error.value.detail, error.value.detail


def test_bad_adaptation_requests_name_the_field(live_server, smoke_models) -> None:
    client = live_server.client()
    model = smoke_models["pandr"]["model"]
    before = len(client.list_adaptations(model=model))
    short = _context()
    short["rewards"] = short["rewards"][:10]
    nan = _context()
    nan["observations"][3][0] = float("nan")
    http = client._http  # raw requests for bodies the typed wrapper would not build

    def post(path: str, body: dict):
        def call():
            response = http.post(
                path, content=json.dumps(body), headers={"Content-Type": "application/json"}
            )
            if response.status_code >= 400:
                raise ApiError(response.status_code, response.text)
            return response

        return call

    _refused(lambda: client.infer_context(model, _context(obs_dim=3)), 422, "observations")
    _refused(lambda: client.infer_context(model, short), 422, "rewards")
    _refused(post("/infer-context", {"model": model, "context": nan}), 422, "observations")
    _refused(lambda: client.infer_context(10_000, _context()), 404, "model")
    _refused(lambda: client.infer_context(model, _context(), domain="ant-wind"), 422, "model")
    _refused(lambda: client.adapt(model, [[2.5, 0.2]], z_e=[0.0] * 8, steps=10_000), 422, "steps")
    _refused(
        lambda: client.adapt(model, [[2.5, 0.2]], z_e=[0.0] * 8, starts=100_000), 422, "starts"
    )
    _refused(lambda: client.adapt(model, [[2.5, 0.2]], z_e=[0.0] * 3), 422, "z_e")
    _refused(lambda: client.adapt(model, [[2.5, 0.2]]), 422, "z_e")
    _refused(lambda: client.adapt(model, [[2.5, 0.2, 1.0]], z_e=[0.0] * 8), 422, "initial_states")
    _refused(lambda: client.record_outcome(10_000, [1.0]), 404, "adaptation")
    assert len(client.list_adaptations(model=model)) == before
