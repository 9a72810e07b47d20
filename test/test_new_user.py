"""What a new user trips on (issue 10): each item of that list, as the user meets it."""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from train_track_monitor.cli import main
from train_track_monitor.pipeline.report import segment_note

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def small_bag(tmp_path_factory):
    out = tmp_path_factory.mktemp("bags") / "s1"
    assert main(["simulate", "--scenario", "S1", "--duration", "2", "--out", str(out)]) == 0
    return out


def test_noise_rel_and_noise_sigma_are_mutually_exclusive(tmp_path, capsys):
    assert main(["simulate", "--out", str(tmp_path / "b"), "--noise-rel", "0.01", "--noise-sigma", "0.1"]) == 2
    err = capsys.readouterr().err
    assert "not allowed with argument" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "b").exists()


def test_top_level_help_lists_recover_and_points_at_docs(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    assert "report, recover)" in out.replace("\n", " ").replace("  ", " ")
    assert "docs/" in out and "shared/design" not in out


def test_estimate_names_the_method_and_one_real_time_factor(small_bag, tmp_path, capsys):
    capsys.readouterr()
    assert main(["estimate", str(small_bag), "--out", str(tmp_path / "dint"), "--method", "dint"]) == 0
    out = capsys.readouterr().out
    assert "double integration" in out and "augmented" not in out
    s = json.loads((tmp_path / "dint" / "summary.json").read_text())
    t = s["timing"]
    assert t["real_time_factor"] == pytest.approx(s["duration_s"] / t["estimate_s"], rel=1e-6)   # > 1: faster
    assert f"real-time factor {t['real_time_factor']:.0f} (data s / wall s)" in out
    assert main(["estimate", str(small_bag), "--out", str(tmp_path / "akf"), "--method", "akf"]) == 0
    out = capsys.readouterr().out
    assert "augmented Kalman filter" in out and "note: the augmented Kalman filter is a rival" in out
    assert main(["estimate", str(small_bag), "--out", str(tmp_path / "dkf")]) == 0
    out = capsys.readouterr().out
    assert "dual Kalman filter" in out and "note: the augmented" not in out


def test_recover_of_a_cut_bag_says_why_in_words(small_bag, tmp_path, capsys):
    cut = tmp_path / "cut"
    shutil.copytree(small_bag, cut)
    mcap = next(cut.glob("*.mcap"))
    os.truncate(mcap, mcap.stat().st_size * 6 // 10)
    capsys.readouterr()
    assert main(["recover", str(cut), "--out", str(tmp_path / "rec")]) == 0
    out = capsys.readouterr().out
    assert "(the tail was cut: " in out and ": )" not in out and "EndOfFile: " not in out


def test_quality_marks_only_truly_partial_segments():
    assert segment_note(1.0, True) == ""
    assert segment_note(1.0, False) == "edge (< 100 m margin)"          # covered, but no 100 m margin
    assert segment_note(0.73, False) == "partial (73 %)"


def test_report_quality_table_names_edge_and_partial(small_bag, tmp_path):
    est = tmp_path / "est"
    assert main(["simulate", "--scenario", "S1", "--duration", "12", "--out", str(tmp_path / "b12")]) == 0
    assert main(["estimate", str(tmp_path / "b12"), "--out", str(est)]) == 0
    assert main(["report", str(est)]) == 0
    text = (est / "report" / "report.md").read_text()
    rows = [ln for ln in text.splitlines() if ln.startswith("| ") and "–" in ln and "mm" not in ln]
    quality = json.loads((est / "summary.json").read_text())["track_quality"]
    assert len(rows) == len(quality) >= 2
    for row, q in zip(rows, quality):
        cell = row.rstrip(" |").rsplit("| ", 1)[-1]
        if q["complete"]:
            assert cell == "yes"
        elif q["coverage"] >= 0.995:
            assert cell == "no: edge (< 100 m margin)"                  # never "partial" at full coverage
        else:
            assert cell.startswith("no: partial (")
    assert "100 m beyond each end" in text


def test_recorder_whose_partial_folder_was_removed_exits_with_one_line(tmp_path):
    pytest.importorskip("rclpy")
    from rosutil import next_domain
    exe = shutil.which("recorder_node")
    cmd = [exe] if exe else [sys.executable, "-m", "train_track_monitor.nodes.recorder"]
    env = dict(os.environ, ROS_DOMAIN_ID=str(next_domain()), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               ROS_LOG_DIR=str(tmp_path / "log"), PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(cmd + ["--ros-args", "-p", f"bag:={tmp_path / 'rec'}"], env=env, cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        end = time.monotonic() + 30
        while not list(tmp_path.glob(".rec.*.partial")) and time.monotonic() < end:
            time.sleep(0.1)
        partial = list(tmp_path.glob(".rec.*.partial"))
        assert partial, "the recorder did not start"
        time.sleep(1.0)
        shutil.rmtree(partial[0])
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert "Traceback" not in err, err
    lines = [ln for ln in err.splitlines() if "recorder_node" in ln and "error" in ln]
    assert len(lines) == 1 and "cannot finish" in lines[0] and "the recording is lost" in lines[0], err
    assert proc.returncode == 1 and not (tmp_path / "rec").exists()
