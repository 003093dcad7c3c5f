"""benchmarks/adapt_report.py on the smoke models: every row's figures come from the same
rollouts client run makes, and the summary is their mean."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks import adapt_report
from tests.integration.conftest import DOMAIN

pytestmark = pytest.mark.slow


def test_report_rows_and_summary(live_server, smoke_models) -> None:
    model = smoke_models["pandr-c"]["model"]
    rows = adapt_report.rows_for(live_server.client(), DOMAIN, model, probes=1, episodes=1)
    assert len(rows) == 2 * 5  # 0 steps and the model's, on each test variant
    for row in rows:
        assert row["blind"] <= row["perfect"]
        assert row["ranked"] <= row["perfect"] + 1e-12
        assert row["acted_with"] in {"decoded", "collector"}
        if row["ga_steps"] == 0:
            assert row["acted_with"] == "collector" and row["adapted"] == row["ranked"]
    table = adapt_report.summary(rows)
    zero = next(t for t in table if t["ga_steps"] == 0)
    assert np.isclose(zero["adapted"], np.mean([r["adapted"] for r in rows if r["ga_steps"] == 0]))
    assert zero["collector_share"] == 1.0
