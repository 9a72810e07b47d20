"""Shared fixtures: the reference vehicle and its models, built once per session."""
from __future__ import annotations

import os
import tempfile

import pytest

from train_track_monitor.model.modal import reduced_model
from train_track_monitor.model.statespace import continuous_model
from train_track_monitor.model.vehicle import load_vehicle

# the model cache (estimation/cache.py) of this test run, not the user's (subprocesses inherit it)
os.environ.setdefault("TTM_CACHE_DIR", tempfile.mkdtemp(prefix="ttm_test_cache_"))


@pytest.fixture(scope="session")
def vehicle():
    return load_vehicle()


@pytest.fixture(scope="session")
def full_ss(vehicle):
    return continuous_model(vehicle)


@pytest.fixture(scope="session")
def reduced(vehicle, full_ss):
    """(reduced StateSpace, ModalModel, kept groups) with 16 modes."""
    return reduced_model(vehicle, full_ss, 16)


@pytest.fixture(scope="session")
def sample_bag():
    """The shipped 12 s S5 bag (block input, ground truth)."""
    from pathlib import Path
    return Path(__file__).resolve().parent.parent / "bags" / "sample_150kmh"
