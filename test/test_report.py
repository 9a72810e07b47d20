"""`report`: figures from an estimate folder (issue 6)."""
from __future__ import annotations

import struct

from train_track_monitor.cli import main
from train_track_monitor.pipeline.recording import write_run_bag
from train_track_monitor.sim.scenarios import SCENARIOS
from train_track_monitor.sim.scenarios import simulate_scenario


def png_size(path) -> tuple[int, int]:
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n", path
    return struct.unpack(">II", head[16:24])


def test_report_renders_every_figure(tmp_path, capsys):
    run = simulate_scenario(SCENARIOS["S5"], seed=6, duration_s=10.0)
    write_run_bag(run, tmp_path / "bag")
    est = tmp_path / "est"
    assert main(["estimate", str(tmp_path / "bag"), "--out", str(est)]) == 0
    assert main(["tune", str(tmp_path / "bag"), "--out", str(tmp_path / "tune"), "--seconds", "3",
                 "--per-decade", "1"]) == 0
    assert main(["report", str(est), "--tune", str(tmp_path / "tune")]) == 0
    assert "report:" in capsys.readouterr().out
    rep = est / "report"
    for name in ("profile_left", "profile_right", "psd", "defects", "quality", "scores", "l_curve"):
        f = rep / f"{name}.png"
        w, h = png_size(f)
        assert w >= 600 and h >= 250 and f.stat().st_size > 20_000, (name, w, h, f.stat().st_size)
    md = (rep / "report.md").read_text()
    assert "| chainage (m) | rail | kind |" in md and md.count("| weld |") >= 3


def test_report_of_a_folder_that_is_not_an_estimate(tmp_path, capsys):
    assert main(["report", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not an estimate output folder" in err


def test_report_of_a_field_recording_without_truth(tmp_path, capsys):
    from train_track_monitor.io import messages as m
    from train_track_monitor.io.bags import BagWriter, qos, read_bag
    run = simulate_scenario(SCENARIOS["S5"], seed=4, duration_s=8.0)
    write_run_bag(run, tmp_path / "bag")
    raw = read_bag(tmp_path / "bag")
    with BagWriter(tmp_path / "field") as bw:           # the data a train records: no ground truth
        for t in (m.ACCEL_TOPIC, m.ODOM_TOPIC):
            bw.add_topic(t, raw.topics[t], qos())
        for r in raw.messages:
            if r.topic in (m.ACCEL_TOPIC, m.ODOM_TOPIC):
                bw.write(r.topic, r.log_time_ns, r.data)
    est = tmp_path / "est"
    assert main(["estimate", str(tmp_path / "field"), "--out", str(est)]) == 0
    assert not (est / "truth.csv").exists()
    assert main(["report", str(est)]) == 0
    capsys.readouterr()
    rep = est / "report"
    assert not (rep / "scores.png").exists()
    for name in ("profile_left", "profile_right", "psd", "defects", "quality"):
        assert png_size(rep / f"{name}.png")[0] >= 600
