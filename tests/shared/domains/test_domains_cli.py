"""`client domains --json` lists every domain, and make_env accepts every variant it lists."""

from __future__ import annotations

import json

import numpy as np
from typer.testing import CliRunner

from client.cli import app
from shared.domains import DOMAINS, make_env

REQUIRED = (
    "name",
    "observation_dim",
    "action_dim",
    "episode_length",
    "train_variants",
    "test_variants",
    "variants",
)


def test_domains_json_lists_every_domain_and_its_variants_build() -> None:
    result = CliRunner().invoke(app, ["domains", "--json"])
    assert result.exit_code == 0, result.output
    listed = json.loads(result.output)
    assert [d["name"] for d in listed] == list(DOMAINS)
    for entry in listed:
        assert all(key in entry for key in REQUIRED)
        ids = [v["id"] for v in entry["variants"]]
        assert sorted(entry["train_variants"] + entry["test_variants"]) == sorted(ids)
        for variant in entry["variants"]:
            assert variant["split"] in ("train", "test")
            env = make_env(entry["name"], **variant["params"])
            observation, info = env.reset(seed=0)
            assert observation.shape == (entry["observation_dim"],)
            assert env.action_space.shape == (entry["action_dim"],)
            assert info["params"] == variant["params"]
            assert np.isfinite(observation).all()
