"""Unit tests of the paper benchmark's arithmetic, evaluation pieces and paper tables."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from benchmarks.paper import report, scores
from benchmarks.paper.evaluation import DecodedSet, PolicyList, RandomPolicy, returns_by_row
from benchmarks.paper.harness import CellStore
from client import rollout
from shared.decoder import Decoder, DecoderConfig
from shared.domains import make_env

RESULTS = Path(__file__).resolve().parents[2] / "benchmarks" / "results"
PAPER_TEX = Path(__file__).resolve().parents[3] / "shared" / "reference" / "pandr-paper.tex"


def test_normalised_scores() -> None:
    assert scores.normalised(0.5, 0.0, 1.0) == 0.5
    assert scores.normalised(10.0, 10.0, 30.0) == 0.0  # adapted = random
    assert scores.normalised(30.0, 10.0, 30.0) == 1.0  # adapted = oracle
    assert scores.normalised(40.0, 10.0, 30.0) == 1.5  # beyond the oracle
    assert scores.normalised(-10.0, 10.0, 30.0) == -1.0
    assert scores.normalised(5.0, 3.0, 3.0) is None  # no headroom: undefined


def test_seed_scores_are_per_seed_then_mean_and_std() -> None:
    result = scores.seed_scores({"0": 20.0, "1": 25.0}, low=10.0, high=30.0)
    assert result["mean"] == pytest.approx(0.625)
    assert result["std"] == pytest.approx(np.std([0.5, 0.75], ddof=1))
    assert scores.seed_scores({"0": 1.0}, 2.0, 2.0) is None


def test_steps_for_every() -> None:
    assert scores.steps_for_every(1, 3) == [0, 1, 2, 3]
    assert scores.steps_for_every(5, 20) == [0, 5, 10, 15, 20]
    assert scores.steps_for_every(3, 10) == [0, 3, 6, 9, 10]  # the last is always in
    assert scores.steps_for_every("last", 200) == [200]
    with pytest.raises(ValueError):
        scores.steps_for_every(0, 10)


def test_selections_from_candidates() -> None:
    candidates = [
        {"step": s, "predicted_value": v} for s, v in enumerate([0.1, 0.5, 0.3, 0.5, 0.9])
    ]
    assert scores.best_predicted(candidates, 3) == 1  # earliest of the tied best
    assert scores.best_predicted(candidates, 4) == 4
    assert scores.best_predicted(candidates, 0) == 0
    measured = {0: 1.0, 2: 3.0, 4: 3.0}
    assert scores.best_measured(measured, [0, 2, 4]) == 2
    assert scores.best_measured(measured, [0, 4]) == 4
    with pytest.raises(ValueError):
        scores.best_measured(measured, [])


def test_aggregate_is_mean_over_seeds_of_mean_over_variants() -> None:
    result = scores.aggregate({0: {15: 1.0, 16: 3.0}, 1: {15: 2.0, 16: 6.0}}, [15, 16])
    assert result["mean"] == pytest.approx(3.0)  # seed means 2 and 4
    assert result["std"] == pytest.approx(math.sqrt(2.0))
    assert result["per_variant"]["16"]["mean"] == pytest.approx(4.5)
    assert result["per_seed"] == {"0": 2.0, "1": 4.0}


def test_train_collectors_mean_and_best() -> None:
    returns = {7: {15: [1.0, 1.0], 16: [4.0, 4.0]}, 8: {15: [3.0, 3.0], 16: [0.0, 2.0]}}
    result = scores.train_collectors(returns, [15, 16])
    assert result["mean"] == pytest.approx((2.0 + 2.5) / 2)
    assert result["best"] == pytest.approx((3.0 + 4.0) / 2)
    assert result["per_variant"]["16"]["best_policy"] == 7
    assert result["best_single"] == {"policy": 7, "mean": 2.5}


def test_headroom_is_paired_by_episode() -> None:
    oracle = {15: [1.0, 2.0]}
    train = {1: {15: [0.0, 1.0]}, 2: {15: [0.0, 0.0]}}
    result = scores.headroom(oracle, train, [15])
    assert result["gap"] == pytest.approx(1.25)  # per episode: 1 - 0 and 2 - 0.5
    assert result["gap_se"] == pytest.approx(np.std([1.0, 1.5], ddof=1) / math.sqrt(2))
    assert result["significant"]
    flat = scores.headroom({15: [1.0, 0.0]}, {1: {15: [0.0, 1.0]}}, [15])
    assert flat["gap"] == 0.0 and not flat["significant"]


def _decoder(seed: int = 0) -> Decoder:
    rng = np.random.default_rng(seed)
    config = DecoderConfig(
        obs_dim=2,
        act_dim=2,
        z_dim=8,
        hidden=(16, 16),
        action_low=(-3.0, -3.0),
        action_high=(3.0, 3.0),
    )
    shapes = {
        "obs_mean": (2,),
        "obs_std": (2,),
        "net.0.weight": (16, 10),
        "net.0.bias": (16,),
        "net.2.weight": (16, 16),
        "net.2.bias": (16,),
        "net.4.weight": (2, 16),
        "net.4.bias": (2,),
    }
    tensors = {k: rng.normal(size=s).astype(np.float32) for k, s in shapes.items()}
    tensors["obs_std"] = np.abs(tensors["obs_std"]) + 0.5
    return Decoder(config, tensors)


def test_decoded_set_acts_as_each_decoded_policy() -> None:
    decoder = _decoder()
    z = np.random.default_rng(1).normal(size=(5, 8))
    observations = np.random.default_rng(2).normal(size=(12, 2))
    rows = np.arange(12) % 5
    batched = DecodedSet(decoder, z).act(observations, rows)
    for i in range(12):
        alone = decoder.policy(z[rows[i]]).act(observations[i : i + 1])[0]
        np.testing.assert_allclose(batched[i], alone, rtol=1e-10, atol=1e-12)


class _Linear:
    """A deterministic policy whose rows do not depend on the batch (elementwise)."""

    def __init__(self, gain: float) -> None:
        self.gain = gain

    def act(self, observations: np.ndarray) -> np.ndarray:
        return np.clip(np.asarray(observations)[:, :2] * self.gain - 1.0, -3.0, 3.0)


def test_lockstep_returns_match_one_policy_at_a_time() -> None:
    def make():
        return make_env("spaceship-charge", 15)

    policies = [_Linear(0.5), _Linear(-1.0), _Linear(2.0)]
    seeds = [3, 4, 5]
    together = returns_by_row(make, PolicyList(policies), seeds, envs=4)
    for policy, returns in zip(policies, together, strict=True):
        assert returns == rollout.evaluate(make, policy, seeds)
    assert len({tuple(r) for r in together}) == 3  # the policies do differ


def test_random_policy_is_seeded_and_in_the_box() -> None:
    low, high = np.array([-1.0, -2.0]), np.array([1.0, 2.0])
    first = RandomPolicy(low, high, seed=3).act(np.zeros((50, 4)))
    assert first.shape == (50, 2)
    assert np.all(first >= low) and np.all(first <= high)
    np.testing.assert_array_equal(first, RandomPolicy(low, high, seed=3).act(np.zeros((50, 4))))


def test_cell_store_drops_a_torn_last_line(tmp_path: Path) -> None:
    path = tmp_path / "cells.jsonl"
    store = CellStore(path)
    store.put_many({"a": 1, "b": [1.5, 2.5]})
    with open(path, "a") as handle:
        handle.write('{"key": "c", "val')  # a kill in the middle of a write
    again = CellStore(path)
    assert again.cells == {"a": 1, "b": [1.5, 2.5]} and again.loaded == 2
    again.put("c", 3)
    assert CellStore(path).cells == {"a": 1, "b": [1.5, 2.5], "c": 3}
    assert again.computed == 1


def _paper_tables(kind: str) -> dict[str, list[list[float]]]:
    text = PAPER_TEX.read_text()
    names = {
        "Ant": "ant-wind",
        "Spaceship": "spaceship-charge",
        "Swimmer": "swimmer-fluid",
        "HalfCheetah": "halfcheetah-mass",
    }
    tables = {}
    for block in text.split("\\begin{table}")[1:]:
        caption = re.search(r"\\caption\{([^}]*)\}", block)
        if caption is None or kind not in caption.group(1):
            continue
        domain = names[caption.group(1).split(" on ")[-1].strip()]
        rows = re.findall(r"textbf\{(\d)\}(.*?)\\\\", block)
        tables[domain] = [
            [float(x) for x in re.findall(r"\$\s*(-?[\d.]+)\s*\\pm", row)] for _, row in rows
        ]
    return tables


@pytest.mark.skipif(not PAPER_TEX.is_file(), reason="the paper's source is not beside the repo")
def test_paper_tables_in_code_match_the_paper_source() -> None:
    assert _paper_tables("against GA steps") == report.PAPER_GA_TABLE
    assert _paper_tables("different GA frequency") == report.PAPER_EVERY_TABLE


def test_fmt_suits_the_scale() -> None:
    assert report.fmt(0.81234) == "0.812"
    assert report.fmt(123.456) == "123"
    assert report.fmt(12.345, scale=150.0) == "12"
    assert report.fmt(2.5e-6) == "2.5e-06"
    assert report.fmt(None) == "n/a" and report.fmt(math.nan) == "n/a"


def _interval(point: float, low: float, high: float) -> dict[str, Any]:
    return {"mean": {"point": point, "low": low, "high": high}}


def test_cis_apart_needs_the_whole_interval_above() -> None:
    assert report.apart(_interval(0.9, 0.85, 0.95), _interval(0.8, 0.75, 0.84)) == "yes"
    assert report.apart(_interval(0.9, 0.83, 0.95), _interval(0.8, 0.75, 0.84)) == "no"
    assert report.apart(None, _interval(0.8, 0.75, 0.84)) == "not in this run"


def test_the_conservative_table_reads_every_domain_from_its_json() -> None:
    results = json.loads((RESULTS / "spaceship-charge.json").read_text())
    lines = report.conservative_lines({"spaceship-charge": results})
    rows = {line.split(" | ")[0].strip("| "): line for line in lines if line.startswith("| ")}
    assert "not run" in rows["ant-wind"]
    entry = results["algorithms"]["pandr-c"]
    cells = rows["spaceship-charge"].strip("| ").split(" | ")
    assert cells[1] == str(len(entry["seeds"]))
    scale = results["baselines"]["oracle"]["mean"]
    assert cells[2] == report.pm(entry["zero_shot"], scale)
    own = results["statistics"]["algorithms"]["pandr-c"]
    assert cells[5] == report.apart(own["zero_shot"], own["v_ranked"])
