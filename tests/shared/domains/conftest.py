"""Fixtures shared by the domain tests."""

from __future__ import annotations

import pytest

from shared.domains import DOMAINS


@pytest.fixture(params=list(DOMAINS))
def domain(request: pytest.FixtureRequest) -> str:
    return request.param
