"""benchmarks/serve.py against a live server, a few requests: the report's structure for
both HTTP clients, and the breakdown the answers' Server-Timing headers give.

Its `main` runs in this process (its command line in sys.argv): a process of its own would
add only an interpreter's start and the imports of torch and the rest, which this one has
(tests/benchmarks/test_ingest_smoke.py runs a benchmark as the script it is)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow


def test_serve_benchmark_reports_latency_ratio_and_breakdown(
    live_server, smoke_models, tmp_path: Path, monkeypatch, capsys
) -> None:
    output = tmp_path / "serve.json"
    command = [
        "benchmarks/serve.py",
        "--server",
        live_server.url,
        "--model",
        str(smoke_models["pandr"]["model"]),
        "--requests",
        "5",
        "--warmup",
        "1",
        "--states",
        "1",
        "2",
        "--output",
        str(output),
    ]
    from benchmarks import serve  # torch and the rest, imported where the test runs

    monkeypatch.setattr(sys, "argv", command)
    serve.main()
    assert "Where an HTTP request's time goes" in capsys.readouterr().out
    report = json.loads(output.read_text())
    assert output.with_suffix(".png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    endpoints = [row["endpoint"] for row in report["rows"]]
    assert endpoints == [
        "/infer-context (50 steps)",
        "/adapt (100 steps, 16 starts, 1 state)",
        "/adapt (100 steps, 16 starts, 2 states)",
    ]
    for row in report["rows"]:
        assert row["requests"] == 5 and row["in_process"]["p50_ms"] > 0
        assert len(row["in_process_samples_ms"]) == 10  # one before each client's request
        assert set(row["clients"]) == {"http.client", "httpx"}
        for measured in row["clients"].values():
            assert measured["http"]["p50_ms"] > 0 and len(measured["samples_ms"]) == 5
            assert measured["ratio_p50"] == measured["http"]["p50_ms"] / row["in_process"]["p50_ms"]
            parts = measured["server_breakdown_p50_ms"]
            assert parts["computation"] > 0 and parts["service_around_it"] > 0
            # the server's whole service call happens within the client's round trip
            assert parts["outside_the_service"] > 0
    verdict = report["verdict"]
    adapt = report["rows"][1]["clients"]
    assert verdict["client"] == "http.client"
    assert verdict["adapt_ratio_p50"] == adapt["http.client"]["ratio_p50"]
    assert verdict["httpx_adapt_ratio_p50"] == adapt["httpx"]["ratio_p50"]
    assert verdict["ratio_met"] == (verdict["adapt_ratio_p50"] <= verdict["ratio_target"])
    assert verdict["httpx_p50_met"] == (
        verdict["httpx_adapt_http_p50_ms"] < verdict["p50_target_ms"]
    )
