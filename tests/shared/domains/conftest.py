"""Fixtures shared by the domain tests."""

from __future__ import annotations

from pathlib import Path

import pytest

from shared.domains import DOMAINS


@pytest.fixture(params=list(DOMAINS))
def domain(request: pytest.FixtureRequest) -> str:
    return request.param


@pytest.fixture
def in_tmp_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """Run the test in its own temporary working directory."""
    monkeypatch.chdir(tmp_path)
    return tmp_path
