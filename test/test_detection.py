"""Defect detection and the track quality index (issue 6), on short runs through the streaming estimator."""
from __future__ import annotations

import json

import numpy as np
import pytest

from train_track_monitor.cli import main
from train_track_monitor.detection.defects import DefectDetector
from train_track_monitor.pipeline.estimate import feed_recording
from train_track_monitor.estimation.setup import build_estimator
from train_track_monitor.estimation.streaming import ProfileBlock
from train_track_monitor.detection.quality import QualityIndex, quality_of
from train_track_monitor.pipeline.recording import Recording, write_run_bag
from train_track_monitor.rail.roughness import Defect
from train_track_monitor.sim.scenarios import SCENARIOS
from train_track_monitor.evaluation.defect_scoring import match_defects
from train_track_monitor.sim.scenarios import simulate_scenario
from train_track_monitor.detection.limits import load_limits


def _estimate(run):
    rec = Recording.from_run(run)
    _, est, _ = build_estimator(None, 16, run.fs_Hz)
    return ProfileBlock.concat(feed_recording(rec, est))


@pytest.fixture(scope="module")
def s5():
    run = simulate_scenario(SCENARIOS["S5"], seed=3, duration_s=15.0)
    return run, _estimate(run)


def test_welds_found_where_they_are(s5):
    run, prof = s5
    lo, hi = prof.x_m[0] + 8.0, prof.x_m[-1] - 8.0
    truth = [d.record() for d in run.track.defects if lo <= d.chainage_m <= hi]
    assert len(truth) >= 8
    m = match_defects(prof.defects, truth)
    assert m["recall"] == 1.0 and m["precision"] == 1.0
    assert m["max_location_error_m"] <= 0.25
    assert max(m["amplitude_rel_errors"]) <= 0.3
    lim = load_limits()
    assert all(d["kind"] == "weld" and d["level"] == lim.level("weld", d["amplitude_mm"]) for d in prof.defects)
    assert {d["level"] for d in prof.defects} >= {"alert", "intervention"}


def test_no_false_alarms_on_plain_track():
    run = simulate_scenario(SCENARIOS["S2"], seed=8, duration_s=15.0)
    assert _estimate(run).defects == []


def test_detection_ignores_chunking_and_knows_the_shapes():
    """The same profile fed in any chunks gives the same defects; a V reads as a dipped joint."""
    dx = 0.04
    x = np.arange(0, 300, dx)
    rng = np.random.default_rng(1)
    z = np.convolve(rng.normal(0, 2e-5, x.size), np.ones(25) / 25, mode="same")      # mild background
    z += Defect("weld", "left", 100.0, 0.5, 0.8)(x) + Defect("dipped_joint", "left", 200.0, 0.6, 1.2)(x)
    outs = []
    for chunk in (37, 500, 4096):
        det = DefectDetector(dx)
        for i in range(0, x.size, chunk):
            det.add(x[i:i + chunk], z[i:i + chunk], np.zeros(x[i:i + chunk].size))
        det.finish()
        outs.append(det.defects)
    assert outs[0] == outs[1] == outs[2]
    kinds = {round(d["chainage_m"]): d["kind"] for d in outs[0]}
    assert kinds == {100: "weld", 200: "dipped_joint"}, outs[0]


def test_quality_index_matches_truth_and_streams(s5):
    run = simulate_scenario(SCENARIOS["S2"], seed=2, duration_s=25.0)
    prof = _estimate(run)
    x = prof.x_m
    truth = quality_of(x, run.track("left", x), run.track("right", x), 0.04)
    complete = [(q, t) for q, t in zip(prof.quality, truth) if q["complete"]]
    assert len(complete) >= 3
    for q, t in complete:
        assert q["start_m"] == t["start_m"] and q["end_m"] - q["start_m"] == 200.0
        for rail in ("left", "right"):
            assert abs(q[f"{rail}_sd_mm"] / t[f"{rail}_sd_mm"] - 1) <= 0.1
    # chunking does not matter
    qi = QualityIndex(0.04)
    out = []
    for i in range(0, x.size, 333):
        out += qi.add(x[i:i + 333], prof.left_m[i:i + 333], prof.right_m[i:i + 333])
    out += qi.finish()
    assert [q["left_sd_mm"] for q in out] == pytest.approx([q["left_sd_mm"] for q in prof.quality], rel=1e-9)


def test_estimate_writes_defects_quality_and_scores(s5, tmp_path, capsys):
    run, _ = s5
    bag = tmp_path / "s5"
    write_run_bag(run, bag)
    out = tmp_path / "out"
    assert main(["estimate", str(bag), "--out", str(out)]) == 0
    capsys.readouterr()
    lines = (out / "defects.csv").read_text().splitlines()
    assert lines[0].startswith("chainage_m,rail,kind,amplitude_mm,length_m,score,level,") and len(lines) >= 9
    s = json.loads((out / "summary.json").read_text())
    assert s["defect_scores"]["recall"] == 1.0 and s["defect_scores"]["false_alarms"] == 0
    assert s["track_quality"] and (out / "quality.csv").is_file()
    assert (out / "truth.csv").is_file() and (out / "truth_defects.csv").is_file()
    from train_track_monitor.io import messages as m
    from train_track_monitor.io.bags import read_bag
    flags = [d for r in read_bag(out / "estimate_bag").of(m.DEFECTS_TOPIC)
             for d in m.decode_defects(m.deserialize(r.data, m.DIAGNOSTIC_ARRAY))]
    assert len(flags) == len(lines) - 1


def test_fast_filtfilt_is_scipys():
    from scipy import signal
    for bank in DefectDetector(0.04).banks:
        for n in (20, 1500):
            z = np.random.default_rng(n).normal(size=n)
            assert np.array_equal(bank.filtfilt(z), signal.sosfiltfilt(bank.sos, z,
                                                                       padlen=min(n - 1, bank.filtfilt.padlen)))


def test_fast_welch_is_scipys():
    from scipy import signal
    from train_track_monitor.detection import iir
    for n, nseg in ((2000, 500), (1999, 499), (600, 600)):
        z = np.random.default_rng(n).normal(size=n)
        f, p = signal.welch(z, nperseg=nseg)
        f2, p2 = iir.welch(z, nperseg=nseg)           # the detector's whitener spectrum
        assert np.array_equal(f, f2) and np.allclose(p2, p, rtol=1e-12, atol=0)


def test_fast_median_and_mad_are_numpys_to_the_last_bit():
    from train_track_monitor.detection.defects import _mad_rows, _median_rows
    rng = np.random.default_rng(5)
    for shape in ((7,), (8,), (2, 18, 275), (2, 18, 276), (3, 1)):
        a = rng.normal(size=(2, 18, 1651))[..., ::6][..., :shape[-1]] if len(shape) == 3 else rng.normal(size=shape)
        if a.shape[-1] > 2:
            a[..., :2] = a[..., 2:3]                              # ties
        ref = np.median(a, axis=-1, keepdims=True)
        assert np.array_equal(_median_rows(a), ref)
        assert np.array_equal(_mad_rows(a), np.median(np.abs(a - ref), axis=-1, keepdims=True))


def test_the_stream_screens_kept_correlations_are_one_pass_of_its_filters():
    """Window by window, the screen keeps each sample's correlation once (appended, the oldest
    dropped): what it keeps equals one pass of its filters over the whole profile."""
    from train_track_monitor.detection.defects import _Kept, _ScreenFilters
    det = DefectDetector(0.04)
    f = _ScreenFilters(det.banks, det.cfg.screen_half_m, det.dx)
    Z = np.random.default_rng(2).normal(size=(2, 6000)) * 1e-4
    whole = f.correlate(Z, 0, Z.shape[1])
    q = f.q.astype(float)                                       # the filters, applied directly at a few samples
    for i in (f.half, 3000, 5999 - f.half):
        direct = Z[:, i - f.half:i + f.half + 1] @ q.T
        assert np.allclose(whole[:, :, i], direct, rtol=1e-4, atol=1e-6 * np.abs(direct).max())
    kept = _Kept(0, f.correlate(Z, 0, 700))
    for end in range(1200, 6001, 500):                          # windows: the new samples, the oldest dropped
        kept.drop_before(end - 2000)
        kept.append(f.correlate(Z, kept.g_end, end))
        assert kept.g_begin == max(0, end - 2000) and kept.g_end == end
        assert np.allclose(kept.C, whole[:, :, kept.g_begin:end], rtol=0, atol=1e-6 * np.abs(whole).max())


def _synthetic(dx, defects, seed=3, length_m=400.0):
    """A German-spectrum rail (the simulator's) with defects added, on the estimator's grid."""
    from train_track_monitor.rail.roughness import Track
    x = np.arange(0, length_m, dx)
    z = Track.random(seed).left(x)
    for d in defects:
        z = z + d(x)
    det = DefectDetector(dx)
    det.add(x, z, np.zeros(x.size))
    det.finish()
    return det.defects


def test_a_weld_inside_a_dipped_joint_is_separated_and_both_measured():
    truth = [Defect("dipped_joint", "left", 200.0, 1.2, 3.0), Defect("weld", "left", 200.6, 0.5, 0.6),
             Defect("dipped_joint", "left", 100.0, 0.8, 2.0)]
    found = _synthetic(0.04, truth)
    assert len(found) == 3, found
    for t in truth:
        d = min(found, key=lambda d: abs(d["chainage_m"] - t.chainage_m))
        assert d["kind"] == t.kind and abs(d["chainage_m"] - t.chainage_m) < 0.1, (t, d)
        assert abs(d["amplitude_mm"] / t.amplitude_mm - 1) < 0.2, (t, d)
        assert d["confidence"] > 0.5 and d["level"] == load_limits().level(t.kind, d["amplitude_mm"])


def test_long_welds_measured_through_the_background_they_sit_on():
    """1.2-1.35 m welds of 0.4 mm every 25 m on three random rails: the GLS refit's whitener
    follows the background's steep spectrum (an AR(p) whitener of that span, Yule-Walker,
    read them up to 21 % off, median 8 %)."""
    errors, missed = [], 0
    for seed in (1, 2, 3):
        truth = [Defect("weld", "left", float(c), 0.4, 1.2 + 0.15 * (k % 2))
                 for k, c in enumerate(np.arange(50.0, 360.0, 25.0))]
        found = _synthetic(0.04, truth, seed=seed)
        for t in truth:
            near = [d for d in found if d["kind"] == "weld" and abs(d["chainage_m"] - t.chainage_m) < 0.5]
            missed += not near
            errors += [abs(d["amplitude_mm"] / t.amplitude_mm - 1) for d in near[:1]]
    assert missed <= 3 and np.median(errors) < 0.06 and max(errors) < 0.15, (missed, np.median(errors), max(errors))


def test_squats_measured_through_the_wheel_at_10_kHz_and_flagged_unresolved_at_1_kHz():
    truth = [Defect("squat", "left", 100.0, 0.4, 0.05), Defect("squat", "left", 150.0, 0.25, 0.035)]
    fine = _synthetic(0.004, truth, length_m=200.0)
    assert [d["kind"] for d in fine] == ["squat", "squat"] and all(d["resolved"] for d in fine)
    for t, d in zip(truth, fine):
        assert abs(d["chainage_m"] - t.chainage_m) < 0.01
        assert abs(d["amplitude_mm"] / t.amplitude_mm - 1) < 0.2          # corrected for the wheel
        assert d["seen_mm"] < d["amplitude_mm"]                             # what the wheel's path shows
        assert abs(d["length_m"] / t.length_m - 1) < 0.25
    coarse = _synthetic(0.04, truth[:1], length_m=200.0)
    assert len(coarse) == 1 and coarse[0]["kind"] == "squat" and not coarse[0]["resolved"]
    assert abs(coarse[0]["chainage_m"] - 100.0) < 0.05 and coarse[0]["length_m"] <= 0.08


def test_saturated_input_at_a_weld_is_reported_as_such():
    """A short deep weld drives the 50 g accelerometers past their range: the profile that depends
    on the saturated samples is not valid, and one ``saturated`` report (the likely kind, a
    lower-bound depth, at least intervention) replaces the false shapes around it."""
    from train_track_monitor.estimation.config import EstimatorConfig
    weld = {"kind": "weld", "rail": "right", "chainage_m": 130.0, "amplitude_mm": 0.72, "length_m": 0.36}
    run = simulate_scenario(SCENARIOS["S2"], seed=1, duration_s=5.0, defects=[weld])
    assert np.abs(run.accel).max() >= EstimatorConfig().intake.saturation_mps2
    rec = Recording.from_run(run)

    def estimate(saturation_mps2):
        cfg = EstimatorConfig()
        cfg.intake.saturation_mps2 = saturation_mps2
        _, est, _ = build_estimator(None, 16, run.fs_Hz, cfg)
        return ProfileBlock.concat(feed_recording(rec, est))

    prof = estimate(EstimatorConfig().intake.saturation_mps2)
    near = [d for d in prof.defects if abs(d["chainage_m"] - 130.0) < 6.0]
    assert [d["kind"] for d in near] == ["saturated"]
    d = near[0]
    assert d["rail"] == "right" and d["from_m"] - 0.5 <= 130.0 <= d["to_m"] + 0.5
    assert d["level"] in ("intervention", "immediate") and d["depth_bound"] == "lower"
    assert match_defects(prof.defects, [weld])["saturated"]["n_found"] == 1
    inside = (prof.x_m >= d["from_m"]) & (prof.x_m <= d["to_m"])
    assert inside.any() and not prof.valid_mask[inside].any()
    assert prof.valid_mask[(prof.x_m > 60.0) & (prof.x_m < 120.0)].all()
    # a sensor with the range to measure it: no saturated report, the weld measured
    wide = estimate(1e4)
    assert not [d for d in wide.defects if d["kind"] == "saturated"]
    assert wide.valid_mask[(wide.x_m > 60.0) & (wide.x_m < 180.0)].all()


def test_the_intake_marks_saturated_values_and_fills_them_with_the_limit():
    from train_track_monitor.estimation.intake import InputConditioner
    cond = InputConditioner(1000.0, 2, saturation_mps2=490.0)
    t = np.arange(40, dtype=np.int64) * 1_000_000
    a = np.column_stack([np.full(40, 100.0), np.full(40, -300.0)])
    a[10:12, 0], a[20, 1] = 600.0, -700.0
    segs = cond.add(t, a) + cond.finish()
    st = np.concatenate([s[1] for s in segs])
    acc = np.vstack([s[2] for s in segs])
    sat = np.vstack([s.saturated for s in segs])
    assert st.size == 40 and cond.count.saturated == 3
    assert np.array_equal(np.argwhere(sat), [[10, 0], [11, 0], [20, 1]])
    assert acc[10, 0] == acc[11, 0] == 490.0 and acc[20, 1] == -490.0     # at least the limit, sign kept
    assert acc[12, 0] == 100.0 and acc[19, 1] == -300.0
    # a channel stuck beyond the range is dead (NaN, left out of the fusion), not a saturated defect
    cond = InputConditioner(1000.0, 2, saturation_mps2=490.0)
    a[:, 0] = 600.0
    segs = cond.add(t, a) + cond.finish()
    assert not np.vstack([s.saturated for s in segs])[:, 0].any()
    assert np.isnan(np.vstack([s[2] for s in segs])[:, 0]).all()
