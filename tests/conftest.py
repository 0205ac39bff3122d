"""Test configuration shared by the whole suite."""

from __future__ import annotations

import os

import numpy as np
import pytest
from hypothesis import HealthCheck, settings

# CI machines are shared and slow; keep hypothesis deterministic and patient.
settings.register_profile(
    "ci",
    derandomize=True,
    deadline=None,
    max_examples=60,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


@pytest.fixture(scope="module")
def search_data():
    """(X, y, groups) for the search tests: 4 groups of 40 rows, 5 features, a
    linear and a non-linear output."""
    rng = np.random.default_rng(0)
    X = rng.normal(size=(160, 5))
    y = np.c_[10 * X[:, 0], 5 * np.tanh(X[:, 1] + X[:, 2])]
    groups = np.repeat(np.arange(4), 40)
    return X, y, groups
