import os

os.environ.setdefault("MPLBACKEND", "Agg")

import numpy as np
import pytest

import beliefloc_gym  # noqa: F401  (registers env ids)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@pytest.fixture(autouse=True)
def _restore_localizer_registry(monkeypatch):
    """Names a test registers (some deliberately broken) must not leak into later tests."""
    from localizers import registry

    monkeypatch.setattr(registry, "_BUILTIN", dict(registry._BUILTIN))
    monkeypatch.setattr(registry, "_REGISTERED", dict(registry._REGISTERED))
    monkeypatch.setattr(registry, "_LOADED", dict(registry._LOADED))
