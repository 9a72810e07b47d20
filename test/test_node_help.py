"""``NODE --help`` prints usage and every parameter (from the specs) and exits 0 without starting ROS."""
from __future__ import annotations

import shutil
import subprocess
import sys

import pytest

from train_track_monitor.nodes.params import SPECS
from train_track_monitor.nodes.usage import usage, wants_help

MODULES = {"estimator_node": "estimator", "estimator_lifecycle_node": "estimator_lifecycle",
           "simulator_node": "simulator", "recorder_node": "recorder"}
SPECS = {**SPECS, "estimator_lifecycle_node": SPECS["estimator_node"]}


@pytest.mark.parametrize("node", sorted(MODULES))
@pytest.mark.parametrize("flag", ["--help", "-h"])
def test_help_lists_every_parameter_and_exits_0(node, flag):
    exe = shutil.which(node)
    cmd = [exe] if exe else [sys.executable, "-m", f"train_track_monitor.nodes.{MODULES[node]}"]
    r = subprocess.run(cmd + [flag], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith(f"usage: {node} ") and "docs/interfaces.md" in r.stdout
    for s in SPECS[node]:
        assert f"\n  {s.name} " in r.stdout and s.description in r.stdout, s.name
    assert "Traceback" not in r.stderr


def test_help_shows_default_unit_range_and_live():
    text = usage("estimator_node", SPECS["estimator_node"], "x: does y.\n\nmore", "estimator.yaml", "estimator_node")
    line = next(ln for ln in text.splitlines() if ln.startswith("  saturation_mps2 "))
    assert "490 m/s^2 [1, 100000]" in line and line.endswith("(live)")
    assert "{block, imu}" in next(ln for ln in text.splitlines() if ln.startswith("  input "))
    assert "more" not in text                          # only the summary paragraph


def test_help_flag_only_before_ros_args():
    assert wants_help(["estimator_node", "--help"])
    assert not wants_help(["estimator_node", "--ros-args", "-p", "x:=1", "--help"])
    assert not wants_help(["estimator_node", "--ros-args", "-r", "__node:=help"])
