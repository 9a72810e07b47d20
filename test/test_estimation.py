"""The DKF, the streaming estimator with fusion, and `estimate` (issue 4, rows marked ✓)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from cliutil import one_line_err
from train_track_monitor.io import messages as m
from train_track_monitor.io.bags import BagWriter, qos
from train_track_monitor.cli import main
from train_track_monitor.pipeline.estimate import feed_recording
from train_track_monitor.estimation.dkf import DKFParams, DualKalmanFilter, SteadyStateDKF
from train_track_monitor.estimation.setup import build_estimator
from train_track_monitor.estimation.streaming import ProfileBlock
from train_track_monitor.pipeline.recording import write_run_bag
from train_track_monitor.sim.scenarios import SCENARIOS
from train_track_monitor.evaluation.scoring import score_profile
from train_track_monitor.sim.scenarios import simulate_scenario
from train_track_monitor.model.statespace import discretise

DURATION = 12.0


@pytest.fixture(scope="module")
def runs():
    return {s: simulate_scenario(SCENARIOS[s], seed=3, duration_s=DURATION) for s in ("S0", "S1", "S2")}


def _fused(run, modes):
    from train_track_monitor.pipeline.recording import Recording
    rec = Recording.from_run(run)
    _, est, _ = build_estimator(None, modes, run.fs_Hz)
    return ProfileBlock.concat(feed_recording(rec, est))


def _scores(run, prof):
    return {rail: score_profile(prof.x_m, getattr(prof, f"{rail}_m"), prof.x_m, run.track(rail, prof.x_m))
            for rail in ("left", "right")}


@pytest.mark.parametrize("scenario, modes, d1, short", [("S0", None, 0.999, 0.999), ("S1", 16, 0.995, 0.999),
                                                        ("S2", 16, 0.99, 0.998)])
def test_fused_accuracy(runs, scenario, modes, d1, short):
    sc = _scores(runs[scenario], _fused(runs[scenario], modes))
    for rail in ("left", "right"):
        assert sc[rail]["D1"]["corr"] >= d1, (rail, sc[rail]["D1"])
        assert sc[rail]["short"]["corr"] >= short, (rail, sc[rail]["short"])


def test_fused_beats_single_wheel_with_noise(runs, vehicle, reduced):
    run = runs["S2"]
    prof = _fused(run, 16)
    fused = _scores(run, prof)["left"]
    dkf = SteadyStateDKF(discretise(reduced[0], 1e-3, "lagrange"), DKFParams())   # the model _fused uses
    r = dkf.run(run.accel) / vehicle.kH_N_per_m
    x1 = run.chainage_m - vehicle.wheel_delay_m[0]
    single = score_profile(prof.x_m, np.interp(prof.x_m, x1, r[:, 0]), prof.x_m, run.track("left", prof.x_m))
    for band in ("D1", "short"):
        assert fused[band]["nrmse"] < single[band]["nrmse"]


def test_steady_state_matches_time_varying_after_2s(runs, reduced):
    run = runs["S2"]
    model = discretise(reduced[0], 1e-3, "foh")
    y = run.accel[:3000]
    tv, sig = DualKalmanFilter(model, DKFParams()).run(y)
    ss = SteadyStateDKF(model, DKFParams())
    p = ss.run(y)
    assert np.abs(tv[2000:] - p[2000:]).max() <= 1e-6 * np.abs(tv).max()
    np.testing.assert_allclose(sig[-1], ss.sigma_p, rtol=1e-6)


def test_nan_samples_skip_updates_not_crash(runs, reduced):
    model = discretise(reduced[0], 1e-3, "foh")
    y = runs["S2"].accel[:1000].copy()
    y[500:510, 3] = np.nan
    y[700, :] = np.inf
    p = SteadyStateDKF(model, DKFParams()).run(y)
    tv, _ = DualKalmanFilter(model, DKFParams()).run(y)
    assert np.isfinite(p).all()
    np.testing.assert_allclose(p[-200:], tv[-200:], rtol=1e-5, atol=1e-5 * np.abs(tv).max())


def test_streaming_is_independent_of_block_size_and_interleaving(runs):
    from train_track_monitor.pipeline.recording import Recording
    run = runs["S1"]
    rec = Recording.from_run(run)
    outs = []
    for block in (50, 37):
        _, est, _ = build_estimator(None, 16, 1000.0)
        outs.append(ProfileBlock.concat(feed_recording(rec, est, block=block)))
    # all odometry first, then the samples
    _, est, _ = build_estimator(None, 16, 1000.0)
    blocks = []
    for k in range(rec.odom_stamps_ns.size):
        blocks += est.add_odometry(int(rec.odom_stamps_ns[k]), rec.odom_chainage_m[k], rec.odom_speed_mps[k])
    st = rec.stamps_ns
    for b0 in range(0, st.size, 64):
        blocks += est.add_samples(st[b0:b0 + 64], run.accel[b0:b0 + 64])
    outs.append(ProfileBlock.concat(blocks + est.finish()))
    n = min(o.x_m.size for o in outs)
    for o in outs[1:]:
        np.testing.assert_array_equal(o.x_m[:n], outs[0].x_m[:n])
        # the DKF is bit-identical; the drift high-pass carries its state across
        # differently sized emissions, which costs round-off only (contract: 1e-9 m)
        assert np.abs(o.left_m[:n] - outs[0].left_m[:n]).max() <= 1e-10


def test_a_block_longer_than_the_odometry_wait_loses_no_sample(runs):
    """One call with more samples than ``max_unmapped_s`` spans: cut inside add_samples, it
    maps every sample, as blocks of 500 do (without the cut its first seconds were dropped as
    waiting too long for odometry)."""
    from train_track_monitor.pipeline.recording import Recording
    rec = Recording.from_run(runs["S1"])
    span_s = (rec.stamps_ns[-1] - rec.stamps_ns[0]) * 1e-9
    outs = []
    for block in (500, rec.stamps_ns.size):
        _, est, _ = build_estimator(None, 16, 1000.0)
        est.cfg.limits.max_unmapped_s = span_s / 3          # the whole run is three waits long
        outs.append(ProfileBlock.concat(feed_recording(rec, est, block=block)))
        assert est.unmapped["waited_too_long"] == 0
    assert outs[1].x_m.size == outs[0].x_m.size
    np.testing.assert_array_equal(outs[1].x_m, outs[0].x_m)
    assert np.abs(outs[1].left_m - outs[0].left_m).max() <= 1e-10


# ------------------------------------------------------------ the command
@pytest.fixture(scope="module")
def s2_bag(runs, tmp_path_factory):
    path = tmp_path_factory.mktemp("est") / "s2"
    write_run_bag(runs["S2"], path)
    return path


def test_estimate_command_outputs_and_scores(s2_bag, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["estimate", str(s2_bag), "--out", str(out)]) == 0
    assert "real-time factor" in capsys.readouterr().out           # data s / wall s (docs/interfaces.md)
    summary = json.loads((out / "summary.json").read_text())
    for rail in ("left", "right"):
        assert summary["scores"][rail]["D1"]["corr"] >= 0.99
        assert summary["scores"][rail]["short"]["corr"] >= 0.998
    head = (out / "profile.csv").read_text().splitlines()
    assert head[0] == "chainage_m,left_m,right_m,left_sigma_m,right_sigma_m,valid"
    x = np.loadtxt(out / "profile.csv", delimiter=",", skiprows=1)[:, 0]
    assert np.all(np.diff(x) > 0)
    assert (out / "defects.csv").read_text().startswith("chainage_m,rail,kind,amplitude_mm,length_m,score")
    prof = load_recording_profile(out / "estimate_bag")
    assert prof.size == 2 * x.size
    # the same bag twice gives identical files
    out2 = tmp_path / "out2"
    assert main(["estimate", str(s2_bag), "--out", str(out2)]) == 0
    for f in ("profile.csv", "defects.csv"):
        assert (out / f).read_bytes() == (out2 / f).read_bytes()
    s2 = json.loads((out2 / "summary.json").read_text())
    assert s2["scores"] == summary["scores"]


def load_recording_profile(path):
    from train_track_monitor.io.bags import read_bag
    raw = read_bag(path)
    return np.concatenate([m.decode_profile(m.deserialize(r.data, m.POINTCLOUD2))["z"]
                           for r in raw.of(m.PROFILE_TOPIC)])


def test_estimate_bad_inputs(tmp_path, capsys, runs):
    assert main(["estimate", str(tmp_path / "none"), "--out", str(tmp_path / "o1")]) == 2
    assert "not a bag" in one_line_err(capsys)
    (tmp_path / "empty").mkdir()
    assert main(["estimate", str(tmp_path / "empty"), "--out", str(tmp_path / "o1")]) == 2
    assert "not a bag" in one_line_err(capsys)
    # a bag without axle-box topics
    odom_only = tmp_path / "odom_only"
    with BagWriter(odom_only) as bw:
        bw.add_topic(m.ODOM_TOPIC, m.ODOMETRY, qos())
        bw.write(m.ODOM_TOPIC, 1, m.encode_odometry(1, 0.0, 40.0))
    assert main(["estimate", str(odom_only), "--out", str(tmp_path / "o2")]) == 2
    assert "no axle-box topics" in one_line_err(capsys)
    # fewer than 8 channels: refused; stamps going back: dropped and noted (as the node does)
    for name, cols, words in (("seven", m.CHANNELS[:7], "lacks field 'w4_right'"),
                              ("back", m.CHANNELS, "step back or repeat")):
        path = tmp_path / name
        with BagWriter(path) as bw:
            bw.add_topic(m.ACCEL_TOPIC, m.POINTCLOUD2, qos())
            bw.add_topic(m.ODOM_TOPIC, m.ODOMETRY, qos())
            for k, st in enumerate((1_000_000_000, 1_050_000_000, 1_020_000_000)):
                data = {"t": np.arange(50) * 1e-3, **{c: np.zeros(50) for c in cols}}
                bw.write(m.ACCEL_TOPIC, st, m.encode_cloud(st, "base_link", data))
                bw.write(m.ODOM_TOPIC, st, m.encode_odometry(st, 40.0 * k, 40.0))
        if name == "seven":
            assert main(["estimate", str(path), "--out", str(tmp_path / ("o_" + name))]) == 2
            assert words in one_line_err(capsys)
        else:
            assert main(["estimate", str(path), "--out", str(tmp_path / ("o_" + name))]) == 0
            assert words in capsys.readouterr().out


def test_estimate_nan_and_truncated(tmp_path, capsys, runs):
    run = runs["S2"]
    bad = run.accel.copy()
    bad[3000:3005, 2] = np.nan
    bad[4000, 0] = np.inf
    import dataclasses
    nan_run = dataclasses.replace(run, accel=bad)
    path = tmp_path / "nan"
    write_run_bag(nan_run, path)
    assert main(["estimate", str(path), "--out", str(tmp_path / "o")]) == 0
    out = capsys.readouterr().out
    assert "6 NaN/Inf samples: runs up to 10 ms are interpolated" in out
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    f = summary["input_faults"]
    assert f["rows_nonfinite"] == 6 and f["samples_interpolated"] == 6 and f["filter_restarts"] == 0
    for rail in ("left", "right"):
        assert summary["scores"][rail]["D1"]["corr"] > 0.999 and summary["scores"][rail]["short"]["corr"] > 0.999
    # truncated at half its size
    full = tmp_path / "full"
    write_run_bag(run, full)
    cut = tmp_path / "cut"
    cut.mkdir()
    (cut / "metadata.yaml").write_bytes((full / "metadata.yaml").read_bytes())
    data = (full / "full.mcap").read_bytes()
    (cut / "full.mcap").write_bytes(data[: len(data) // 2])
    assert main(["estimate", str(cut), "--out", str(tmp_path / "oc")]) == 0
    out = capsys.readouterr().out
    assert "truncated" in out and "s of the recording were lost to truncation" in out
    lost = json.loads((tmp_path / "oc" / "summary.json").read_text())["seconds_lost"]
    assert 0.3 * DURATION < lost < 0.7 * DURATION


@pytest.mark.parametrize("case", ["dead channel", "channel out for 2 s", "hole of 0.5 s", "hole of 5 ms"])
def test_faulty_input_keeps_the_profile_accurate(runs, case):
    """A dead channel is predicted and its wheel left out of the fusion; a short hole is
    interpolated; a long one (or a channel coming and going) restarts the filter. Bridging
    by prediction instead cost the short band 0.8 of correlation (intake.GapRepair)."""
    import dataclasses
    from train_track_monitor.pipeline.recording import Recording
    run = runs["S2"]
    bad = run.accel.copy()
    if case == "dead channel":
        bad[:, 3] = np.nan
    elif case == "channel out for 2 s":
        bad[4000:6000, 0] = np.nan
    elif case == "hole of 0.5 s":
        bad[4000:4500] = np.nan
    else:
        bad[4000:4005] = np.nan
    rec = Recording.from_run(run, bad)
    _, est, _ = build_estimator(None, 16, run.fs_Hz)
    prof = ProfileBlock.concat(feed_recording(rec, est))
    assert est.restarts == (2 if case == "channel out for 2 s" else 1 if case == "hole of 0.5 s" else 0)
    sc = _scores(dataclasses.replace(run, accel=bad), prof)
    for rail in ("left", "right"):
        assert sc[rail]["D1"]["corr"] >= 0.995 and sc[rail]["short"]["corr"] >= 0.995, (rail, sc[rail])
