"""Chainage from the data measured every N speed cells (ChainageConfig.measure_cells, issue 15):
the node's way of feeding equals estimate's, the points fall on every N-th cell end, and the
ruler still measures the odometry's scale and overrules its slides (T2)."""
from __future__ import annotations

import dataclasses
import importlib.util
from pathlib import Path

import numpy as np
import pytest

from train_track_monitor.estimation.settings import BY_NAME, config_from_values
from train_track_monitor.sim.scenarios import SCENARIOS

# the chainage bench's recording of what estimate's driver gives the fusion, and its replays
_spec = importlib.util.spec_from_file_location("chainage_speed", Path(__file__).parents[1] / "bench/chainage_speed.py")
bench = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench)


@pytest.fixture(scope="module")
def t2_calls():
    args, calls, _ = bench.record("T2", 2, 15.0)                # both slides (6 s, 13 s)
    return args, calls


def test_the_cadence_is_a_setting():
    assert BY_NAME["chainage_measure_cells"].default == 1        # the default: every cell (0.1 s)
    assert config_from_values({"chainage_measure_cells": 3}).chainage.measure_cells == 3


@pytest.mark.parametrize("n", [1, 2, 3])
def test_node_equals_offline_at_a_coarser_cadence(t2_calls, n):
    args, calls = t2_calls
    at = lambda k: (*args[:3], dataclasses.replace(args[3], measure_cells=k))     # noqa: E731
    every = bench.replay(at(1), calls, node=False)[1]
    off = bench.replay(at(n), calls, node=False)[1]
    node = bench.replay(at(n), calls, node=True)[1]
    ro, rn = np.array(off.released_log), np.array(node.released_log)
    assert np.array_equal(ro[:, 0], rn[:, 0]) and np.max(np.abs(ro[:, 1] - rn[:, 1])) <= 1e-9
    assert off.measurements == node.measurements
    # at most 1/n of the measurements (a track lost between two points waits for a clear peak), the
    # same scale and slides
    assert 0.6 < off.measurements * n / every.measurements <= 1.0 + 1e-9, (off.measurements, every.measurements)
    assert abs(off.scale_error() - SCENARIOS["T2"].odometry.scale_error) < 0.001
    assert [(round(s["from_s"]), s["kind"]) for s in off.slides()] == [(6, "slide"), (13, "slide")]
    # and the corrected chainage close to measuring every cell (issue 13's bar: 0.3 m from the truth)
    re = np.array(every.released_log)
    assert np.array_equal(re[:, 0], ro[:, 0])
    assert np.max(np.abs(re[:, 1] - ro[:, 1])) < 0.2
