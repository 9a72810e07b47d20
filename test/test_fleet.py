"""Fleet layer, without a cluster: alignment, fusion, trends, the store's atomic commits, bad input.

Alignment and fusion are tested on synthetic rails (the line's random
profile plus independent noise), not on estimator output.
"""
from __future__ import annotations

import numpy as np
import pyarrow as pa
import pytest

from train_track_monitor.cli import main
from train_track_monitor.detection.filters import bandpass
from train_track_monitor.fleet import store as st
from train_track_monitor.fleet.align import AlignError, Reference, align_profile
from train_track_monitor.fleet.fuse import Fusion
from train_track_monitor.fleet.trend import TrendConfig, defect_trends, fit_depth_mm, segment_trends
from train_track_monitor.rail.roughness import Defect, Track

DX = 0.04


def rails(seed: int, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    tr = Track.random(seed, n=8192)
    return tr("left", x), tr("right", x)


@pytest.fixture(scope="module")
def reference():
    x = np.arange(0.0, 3000.0, DX)
    return Reference.from_profile("ref", x, *rails(3, x), DX)


@pytest.mark.parametrize("offset_m, scale_error", [(4.7, 0.0049), (-4.9, -0.0047), (0.3, 0.0)])
def test_alignment_recovers_offset_and_scale(reference, offset_m, scale_error):
    rng = np.random.default_rng(1)
    x_true = np.arange(200.0, 2800.0, DX * (1 + scale_error))       # the odometry's grid, in true chainage
    x_odom = 200.0 + offset_m + (1 + scale_error) * (x_true - 200.0)
    left, right = rails(3, x_true)
    sd = np.std(left)
    al = align_profile(x_odom, left + 0.2 * sd * rng.standard_normal(x_true.size),
                       right + 0.2 * sd * rng.standard_normal(x_true.size), reference)
    err = np.abs(al.offset_m + al.scale * x_odom - x_true)
    assert np.median(err) <= 0.05 and err.max() <= 0.2, (al, np.median(err), err.max())
    assert al.windows >= 40


def test_alignment_refuses_another_line(reference):
    x = np.arange(500.0, 1500.0, DX)
    with pytest.raises(AlignError, match="match the line's reference"):
        align_profile(x, *rails(99, x), reference)


def test_fusion_noise_falls_with_the_number_of_runs_and_weights_by_sigma():
    x = np.arange(0.0, 1000.0, DX)
    left, right = rails(5, x)
    rng = np.random.default_rng(2)
    sig = 0.3 * np.std(left)

    def fused(n, sigmas):
        f = Fusion(DX)
        for s in sigmas[:n]:
            shift = rng.uniform(-0.02, 0.02)                              # aligned runs sit on their own grids
            f.add(x + shift, np.interp(x + shift, x, left) + s * rng.standard_normal(x.size),
                  np.interp(x + shift, x, right) + s * rng.standard_normal(x.size),
                  np.full(x.size, s), np.full(x.size, s))
        t = f.result()
        xf, zf = t.column("chainage_m").to_numpy(), t.column("left_m").to_numpy()
        inner = (xf > 50) & (xf < 950)
        truth = np.interp(xf, x, left)
        e = bandpass(zf - truth, DX, (1.0, 3.0))[inner]
        return np.std(e) / np.std(bandpass(truth, DX, (1.0, 3.0))[inner]), t

    one, _ = fused(1, [sig])
    sixteen, t = fused(16, [sig] * 16)
    assert sixteen <= 0.3 * one                                           # 1/√16 = 0.25 for independent errors
    assert t.column("n_runs").to_numpy()[10:-10].min() == 16
    # one run 10× noisier among four: σ weighting keeps it out, equal weights would not
    mixed, t = fused(4, [sig, sig, sig, 10 * sig])
    assert mixed <= 1.25 * fused(3, [sig] * 3)[0]
    assert np.allclose(t.column("left_sigma_m").to_numpy()[100], 1 / np.sqrt(3 / sig ** 2 + 1 / (10 * sig) ** 2))


def test_segment_trend_flags_only_the_worsening_segment_and_forecasts_it():
    rng = np.random.default_rng(4)
    days = np.sort(rng.uniform(0, 180, 16))
    rows = []
    for k in range(10):
        for i, d in enumerate(days):
            base = 0.8 + 0.05 * k
            sd = base * (1 + 0.2 * d / 180 if k == 6 else 1.0) * (1 + 0.01 * rng.standard_normal())
            rows.append({"start_m": 200.0 * k, "end_m": 200.0 * (k + 1), "day": float(d), "run_id": f"r{i}",
                         "left_sd_mm": sd, "right_sd_mm": base * (1 + 0.01 * rng.standard_normal())})
    trends, series = segment_trends(rows, TrendConfig(alert_sd_mm=1.5))
    flagged = {(t["start_m"], t["rail"]) for t in trends if t["status"] != "stable"}
    assert flagged == {(1200.0, "left")}
    t6 = next(t for t in trends if t["start_m"] == 1200.0 and t["rail"] == "left")
    assert t6["rel_rate_per_year"] == pytest.approx(0.2 * 365.25 / 180, rel=0.2)
    # 1.1 mm growing 20 % in 180 days reaches 1.5 mm on day 180 (1.5 / 1.1 - 1) / 0.2 = 327
    assert t6["alert_day_earliest"] < t6["alert_day"] < t6["alert_day_latest"]
    assert t6["alert_day"] == pytest.approx(180 * (1.5 / 1.1 - 1) / 0.2, rel=0.1)
    s6 = [s for s in series if s["start_m"] == 1200.0 and s["rail"] == "left"]
    assert len(s6) == 16 and all(s["ci_lo_mm"] < s["fit_mm"] < s["ci_hi_mm"] for s in s6)


def _weld(x0, depth, length=0.8):
    return Defect("weld", "left", x0, depth, length)


def test_defect_trend_growing_gone_new_and_stable_with_the_depth_refit():
    x = np.arange(0.0, 600.0, DX)
    bg = rails(6, x)[0]
    days = np.linspace(0, 180, 10)
    runs = [{"run_id": f"r{i}", "day": float(d), "chainage_from_m": 0.0, "chainage_to_m": 600.0}
            for i, d in enumerate(days)]
    profiles, dets = {}, []
    for r in runs:
        d = r["day"]
        z = bg + _weld(100.0, 0.3 + 0.6 * d / 180)(x) + _weld(300.0, 0.4)(x)
        if d < 90:
            z = z + _weld(200.0, 0.6)(x)
        if d > 60:
            z = z + _weld(400.0, 0.5)(x)
        profiles[r["run_id"]] = z
        # the detector under-reads deep welds (by up to 20 %): the refit must not inherit it
        seen = [(100.0, 0.3 + 0.6 * d / 180), (300.0, 0.4)] + ([(200.0, 0.6)] if d < 90 else []) + \
            ([(400.0, 0.5)] if d > 60 else [])
        dets += [{"run_id": r["run_id"], "day": d, "rail": "left", "kind": "weld", "length_m": 0.8,
                  "chainage_m": c + 0.01, "amplitude_mm": a * (1 - 0.25 * max(0.0, a - 0.3))} for c, a in seen]

    def window(lo, hi, rail):
        w = (x >= lo) & (x <= hi)
        return {rid: (x[w], z[w]) for rid, z in profiles.items()}

    rows = {round(r["chainage_m"]): r for r in defect_trends(dets, runs, TrendConfig(), profile_window=window)}
    assert rows[100]["status"] == "growing" and rows[100]["depth_source"] == "profile refit"
    assert rows[100]["growth_mm_per_month"] == pytest.approx(0.6 / 180 * 365.25 / 12, rel=0.05)
    assert rows[200]["status"] == "gone" and 80 < rows[200]["gone_after_day"] <= 100
    assert rows[300]["status"] == "stable"
    assert rows[400]["status"] == "new"
    # the refit is linear in the depth: the rail's roughness offsets it, the same in every run
    d4, d7 = (fit_depth_mm(x, bg + _weld(300.0, a)(x), 300.0, 0.8, "weld") for a in (0.4, 0.7))
    assert d7 - d4 == pytest.approx(0.3, rel=1e-6)
    assert fit_depth_mm(x, _weld(300.0, 0.4)(x), 300.0, 0.8, "weld") == pytest.approx(0.4, rel=1e-6)


def test_commit_is_atomic_and_clean_removes_what_a_killed_task_left(tmp_path, monkeypatch):
    store = st.open_store(tmp_path / "s", create=True)
    t = pa.table({"chainage_m": [1.0, 2.0], "left_m": [0.0, 0.1]})
    row = {"run_id": "a", "line": "L", "status": "ok", "start_time_ns": 10 ** 18}
    st.commit_run(store, "L", "a", {"profile": t}, row)
    assert set(st.committed_runs(store)) == {"a"}
    real = st.os.rename
    calls = []

    def dying_rename(src, dst):                       # the task dies after its first partition was moved
        calls.append(dst)
        if len(calls) == 2:
            raise KeyboardInterrupt
        real(src, dst)
    monkeypatch.setattr(st.os, "rename", dying_rename)
    with pytest.raises(KeyboardInterrupt):
        st.commit_run(store, "L", "b", {"profile": t, "segments": t}, {**row, "run_id": "b"})
    monkeypatch.setattr(st.os, "rename", real)
    assert set(st.committed_runs(store)) == {"a"}          # b never counted: no meta
    removed = st.clean(store)
    assert st.partition(store, "profile", "L", "b") in removed and not (store / ".tmp").exists()
    assert st.partition(store, "profile", "L", "a").is_dir()
    st.write_runs(store)
    assert st.query(store, "SELECT run_id, status FROM runs").to_pylist() == [{"run_id": "a", "status": "ok"}]


def test_store_version_is_checked(tmp_path):
    p = tmp_path / "s"
    st.open_store(p, create=True)
    st.write_json_atomic(p / "_schema.json", {"name": st.SCHEMA_NAME, "version": st.SCHEMA_VERSION + 1})
    with pytest.raises(st.StoreError, match="reads v1"):
        st.open_store(p)


def test_commands_refuse_bad_input_in_one_line(tmp_path, capsys):
    assert main(["map", "--store", str(tmp_path), "--line", "L1"]) == 2
    assert main(["fleet", str(tmp_path / "nope"), "--store", str(tmp_path / "s")]) == 2
    assert main(["fleet", str(tmp_path), "--store", str(tmp_path / "s2"), "--line", "bad/line"]) == 2
    assert main(["simulate-fleet", "--out", str(tmp_path / "f"), "--length", "100"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 4 and all(e.startswith("train-track-monitor ") for e in err)
    assert "not a fleet store" in err[0] and "no such bag" in err[1] and "line id" in err[2]
