"""Node parameters as data: config/*.yaml hold exactly the declared defaults; checks give reasons."""
from __future__ import annotations

import pytest

from train_track_monitor.nodes.params import SPECS, ParamSpec, defaults
from train_track_monitor.io.paths import config_path
from train_track_monitor.io.yamlio import load_yaml

FILES = {"estimator_node": "estimator.yaml", "simulator_node": "simulator.yaml", "recorder_node": "recorder.yaml"}


@pytest.mark.parametrize("node", sorted(SPECS))
def test_config_file_holds_the_declared_defaults(node):
    data = load_yaml(config_path(FILES[node]).read_text())
    assert data[node]["ros__parameters"] == defaults(SPECS[node])


@pytest.mark.parametrize("node", sorted(SPECS))
def test_every_parameter_has_a_description_unit_and_valid_default(node):
    for s in SPECS[node]:
        assert s.description and s.check(s.default) is None, s.name
        if isinstance(s.default, (int, float)) and not isinstance(s.default, bool) and s.unit:
            assert s.low is not None and s.high is not None and s.unit in s.text, s.name


def test_checks_give_one_line_reasons():
    s = ParamSpec("rate", 1.0, "playback speed", "x", 0.01, 100.0)
    assert "below its minimum" in s.check(0.0)
    assert "must be a number" in s.check("fast")
    assert "finite" in s.check(float("nan"))
    assert s.check(2) is None                          # an integer is a number
    c = ParamSpec("input", "block", "form", choices=("block", "imu"))
    assert "one of block, imu" in c.check("serial")
    assert "list of strings" in ParamSpec("topics", ["a"], "t").check(["a", 3])
