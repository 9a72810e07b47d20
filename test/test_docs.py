"""docs/ is the contract in the repository: it exists, it names what the code has, and nothing points outside."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

from train_track_monitor.cli.main import build_parser
from train_track_monitor.io import messages as m
from train_track_monitor.sim.scenarios import SCENARIOS

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
FILES = ("interfaces.md", "vehicle.md", "evaluation.md", "architecture.md", "connecting_sensors.md", "demo.md")


def test_every_doc_exists_and_the_readme_points_at_each():
    readme = (ROOT / "README.md").read_text()
    for f in FILES:
        assert (DOCS / f).is_file(), f
        assert f in readme, f
    assert "shared/design" not in readme


def test_no_help_text_points_outside_the_repository():
    parser = build_parser()
    texts = [parser.format_help()]
    for action in parser._subparsers._group_actions:            # noqa: SLF001 - argparse has no public walk
        texts += [p.format_help() for p in action.choices.values()]
    assert all("shared/design" not in t and "../" not in t for t in texts)
    assert "docs/" in texts[0]


def test_interfaces_names_every_topic_and_frame():
    text = (DOCS / "interfaces.md").read_text()
    for name in ("ACCEL_TOPIC", "ODOM_TOPIC", "PROFILE_TOPIC", "DEFECTS_TOPIC", "DIAGNOSTICS_TOPIC",
                 "TRUTH_PROFILE_TOPIC", "TRUTH_DEFECTS_TOPIC", "DEFECT_STATUS_NAME"):
        assert getattr(m, name) in text, name
    assert "roughness/defect_markers" in text and "`axle_box/w{N}_{left,right}/imu`" in text
    assert ", ".join(m.CHANNELS) in text                               # the channel order
    for frame in ("`track`", "`base_link`", "`axle_box_{N}_{left,right}`"):
        assert frame in text


def test_interfaces_lists_every_diagnostics_key_of_the_estimator():
    pytest.importorskip("rclpy")
    from rosutil import ros_context

    from train_track_monitor.nodes.estimator import EstimatorNode
    with ros_context() as (ctx, ex, nodes):
        est = EstimatorNode(context=ctx)
        nodes.append(est)
        keys = est.status_values().keys()
    text = (DOCS / "interfaces.md").read_text()
    missing = [k for k in keys if f"`{k}`" not in text]
    assert not missing, f"docs/interfaces.md does not describe {missing}"


def test_evaluation_lists_every_scenario():
    text = (DOCS / "evaluation.md").read_text()
    rows = set(re.findall(r"^\| ([A-Z]\d) \|", text, re.M))
    assert set(SCENARIOS) <= rows
    assert {f"F{i}" for i in range(1, 7)} <= rows and {f"T{i}" for i in range(1, 5)} <= rows
