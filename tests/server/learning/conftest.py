"""Shared fixtures for the learning tests: small synthetic datasets, one thread."""

from __future__ import annotations

import pytest
import torch

from server.learning.data import OfflineData
from server.learning.synthetic import synthetic_arrays

torch.set_num_threads(1)


@pytest.fixture(scope="session")
def tiny_arrays():
    # Episodes of 12..30 steps against K = 20: some windows are padded.
    return synthetic_arrays(
        num_variants=3, num_policies=3, episodes_per_pair=5, episode_length=30, min_length=12
    )


@pytest.fixture(scope="session")
def tiny_data(tiny_arrays) -> OfflineData:
    return OfflineData.from_arrays(tiny_arrays)
