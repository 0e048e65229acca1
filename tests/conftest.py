import os

os.environ.setdefault("MPLBACKEND", "Agg")

import numpy as np
import pytest

import beliefloc_gym  # noqa: F401  (registers env ids)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
