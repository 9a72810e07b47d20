"""Issue 13: chainage from the data, σ that covers the real error, sensor health (T1–T4).

Accuracy is judged against the simulator's truth on seeds the parameters were not fitted on
(the thresholds were set on seed 1; the σ model has no fitted term, uncertainty.py)."""
from __future__ import annotations

import numpy as np
import pytest

from train_track_monitor.estimation.setup import build_estimator
from train_track_monitor.estimation.streaming import ProfileBlock
from train_track_monitor.evaluation.defect_scoring import match_defects
from train_track_monitor.evaluation.scoring import bandpass, score_profile
from train_track_monitor.model.modal import default_modes
from train_track_monitor.pipeline.estimate import feed_recording
from train_track_monitor.pipeline.recording import Recording, truth_grid, write_run_bag
from train_track_monitor.sim.faults import OdometryFaults, OdometryStream, Slide
from train_track_monitor.sim.scenarios import SCENARIOS, simulate_scenario


def _run(name: str, seed: int, duration_s: float | None = None):
    res = simulate_scenario(SCENARIOS[name], seed=seed, duration_s=duration_s)
    track = SCENARIOS[name].estimator_track or None         # the track a field scenario gives the estimator
    _, est, _ = build_estimator(None, default_modes(track), res.fs_Hz, track=track)
    est.chain.released_log = released = []
    prof = ProfileBlock.concat(feed_recording(Recording.from_run(res), est))
    return res, est, prof, np.array(released)


def _scores(res, prof):
    x, left, right = truth_grid(res)
    return {rail: score_profile(prof.x_m, getattr(prof, f"{rail}_m"), x, tv)
            for rail, tv in (("left", left), ("right", right))}


def test_odometry_faults_in_chunks_equal_the_whole_run():
    f = OdometryFaults(0.01, (Slide(1.0, 0.5, 0.2),), fix_every_m=40.0)
    t = np.arange(5000) / 1000.0
    v = 44.0 - 1.0 * t
    s = 20.0 + 44.0 * t - 0.5 * t * t
    whole = f.readings(t, s, v, seed=3, message_every=10)
    st = OdometryStream(f, 3, 10)
    parts = [st.chunk(t[i:i + 700], s[i:i + 700], v[i:i + 700]) for i in range(0, 5000, 700)]
    for k in range(3):
        assert np.array_equal(whole[k], np.concatenate([p[k] for p in parts]))
    fixes = np.flatnonzero(whole[2] < 0.01)
    assert fixes[0] == 0 and np.all(fixes % 10 == 0)                         # the start, then fixes that are sent
    assert fixes.size == 1 + int((s[-1] - s[0]) // 40.0)                     # one per 40 m
    assert abs(whole[1][100] / v[100] - 1.01) < 1e-12                          # 1 % fast
    assert whole[1][1250] / v[1250] < 1.01 * 0.81                              # the slide's trough


@pytest.mark.parametrize("name, duration", [("T1", 12.0), ("T2", 20.0)])   # T2 past the fix at 500 m
def test_chainage_from_the_wheelbase(name, duration):
    res, est, prof, rel = _run(name, seed=2, duration_s=duration)
    tt = (rel[:, 0] - rel[0, 0]) * 1e-9
    err = rel[:, 1] - np.interp(tt, res.t_s, res.chainage_m)
    raw = np.abs(res.odom_chainage_m - res.chainage_m).max()
    assert raw > 2.0                                                           # the odometry alone is metres off
    at_defects = [np.interp(res.t_s[np.searchsorted(res.chainage_m, d.chainage_m)], tt, err)
                  for d in res.track.defects]
    assert np.max(np.abs(at_defects)) <= 0.3 and np.max(np.abs(err)) < 0.2
    assert abs(est.chain.scale_error() - SCENARIOS[name].odometry.scale_error) < 0.001
    md = match_defects(prof.defects, [d.record() for d in res.track.defects])
    assert md["recall"] >= 0.95 and md["precision"] >= 0.95 and md["max_location_error_m"] <= 0.5
    for t, d in md["pairs"]:                   # each defect's ± covers its errors, and is not vacuous
        assert abs(d["amplitude_mm"] - t["amplitude_mm"]) <= d["depth_pm_mm"] < 0.5 * abs(d["amplitude_mm"]), d
        assert abs(d["chainage_m"] - t["chainage_m"]) <= d["location_pm_m"] < 0.5, d
    for rail, sc in _scores(res, prof).items():
        assert sc["D1"]["corr"] >= 0.99 and sc["short"]["corr"] >= 0.98, (rail, sc["D1"], sc["short"])
    slides = est.chain.slides()
    if name == "T2":                                                           # both slides found, where they are
        assert est.relocalisations == 0 and est.odometry_rejoins == 1          # the fix's 7 m jump: not a move
        assert len(slides) == 2 and all(s["kind"] == "slide" for s in slides)
        assert [round(s["from_s"]) for s in slides] == [6, 13]
    else:
        assert est.chain.summary()["warn"] and not slides


def test_exact_odometry_passes_through_unchanged():
    res, est, prof, rel = _run("S2", seed=2, duration_s=4.0)
    st = np.round(res.t_s * 1e9).astype(np.int64)[::10]
    assert np.array_equal(rel[:, 0], st) and np.array_equal(rel[:, 1], res.chainage_m[::10])
    assert abs(est.chain.scale_error()) < 2e-4 and not est.chain.summary()["warn"]


def _band_sigma_of(blocks: list[int], r, w, p):
    from train_track_monitor.estimation.uncertainty import BandSigma
    bs = BandSigma(0.04, {"left": [0, 1, 2, 3]})
    edges = np.cumsum([0] + blocks)
    return np.concatenate([bs.sigma("left", r[a:b], w[a:b], p[a:b]) for a, b in zip(edges[:-1], edges[1:])])


def test_band_sigma_is_the_same_however_the_points_come():
    """σ's filters and means carry their state: node-sized blocks (short: the response products), the
    whole stretch (long: scipy's kernel) and a mix give the same σ, to round-off."""
    rng = np.random.default_rng(4)
    n = 3000
    x = 0.04 * np.arange(n)
    truth = 1e-3 * np.sin(2 * np.pi * x / 55.0) + 3e-4 * np.sin(2 * np.pi * x / 9.0)
    r = truth[:, None] + 2e-5 * rng.normal(size=(n, 4)) + 1e-2 * (x / x[-1])[:, None]   # noise, drift
    w = np.ones((n, 4))
    w[1200:1800, 2] = 0.0                                                              # a wheel leaves
    p = truth - 1e-4 * np.cos(2 * np.pi * x / 55.0)                                     # a phase error
    whole = _band_sigma_of([n], r, w, p)
    small = _band_sigma_of([10] * (n // 10), r, w, p)
    mixed = _band_sigma_of([7, 500, 64, 65, 1, 2000, 363], r, w, p)
    assert np.all(np.isfinite(whole)) and np.all(whole > 0)
    assert np.allclose(small, whole, rtol=1e-9, atol=0) and np.allclose(mixed, whole, rtol=1e-9, atol=0)


def test_band_sigma_reads_a_waves_amplitude_at_every_point():
    """The high-pass term is the envelope's power, ½(g² + (g′/k)²): for one wave of amplitude A left
    in the band by the high-pass (four wheels agreeing), σ stays at the band-passed wave's RMS, A/√2
    times the band-pass's gain at 50 m (0.96: 70 m is near), through its zero crossings."""
    n, lam, amp = 6000, 50.0, 1e-4
    x = 0.04 * np.arange(n)
    u = amp * np.sin(2 * np.pi * x / lam)
    r = np.repeat(u[:, None], 4, axis=1)
    sig = _band_sigma_of([n], r, np.ones((n, 4)), np.zeros(n))[3000:]
    assert sig.max() / sig.min() < 1.05 and 0.93 < np.mean(sig) / (amp / np.sqrt(2)) < 1.0, (sig.min(), sig.max())


@pytest.mark.parametrize("name", ["S5", "F3", "T2"])
def test_sigma_covers_the_band_error_per_rail(name):
    """σ covers |BP(estimate − truth)| at 90–99 % of the valid points of each rail (evaluation/coverage.py),
    on one scenario of each kind, 20 s: a shorter run holds too few waves of the band's long end (70 m) for
    the figure to settle (bench/coverage.py: 0.92–0.98 over S0–S6, F1–F6, T1–T4 and seeds 1–3)."""
    from train_track_monitor.evaluation.coverage import TARGET, sigma_coverage
    res, _, prof, _ = _run(name, seed=3, duration_s=20.0)
    cv = sigma_coverage(prof, *truth_grid(res))
    for rail in ("left", "right"):
        c = cv[rail]
        assert c["points"] > 8000 and TARGET[0] <= c["coverage"] <= TARGET[1], (rail, c)
        assert 0.5 < c["rms_error_m"] / c["median_sigma_m"] < 1.5, (rail, c)       # neither blind nor vacuous


@pytest.mark.parametrize("name, channel", [("T3", "w2_left"), ("T4", "w3_right")])
def test_a_bad_channel_is_named_and_left_out(name, channel):
    res, est, prof, _ = _run(name, seed=2)
    rep = est.health.report()
    assert rep["suspect"] == [channel]
    c = rep["channels"][channel]
    assert not c["in_fusion"] and "sensitivity" in c["reason"]
    flagged_s = np.interp(c["first_flagged_at_m"] + 20.0, res.chainage_m, res.t_s)
    assert flagged_s <= 10.0
    x, left, right = truth_grid(res)
    for rail, tv in (("left", left), ("right", right)):
        sc = score_profile(prof.x_m, getattr(prof, f"{rail}_m"), x, tv)
        assert sc["D1"]["corr"] >= 0.99 and sc["short"]["corr"] >= 0.98
        keep = (prof.x_m >= prof.x_m[0] + 50) & (prof.x_m <= prof.x_m[-1] - 50)
        e, t = getattr(prof, f"{rail}_m")[keep], np.interp(prof.x_m[keep], x, tv)
        gain = np.std(bandpass(e - e.mean(), 0.04, (3.0, 25.0))) / np.std(bandpass(t - t.mean(), 0.04, (3.0, 25.0)))
        assert abs(gain - 1) <= 0.05
    if name == "T3":
        assert abs(rep["fitted_gains"][2] - 0.92) < 0.01
        assert all(abs(g - 1) < 0.01 for j, g in enumerate(rep["fitted_gains"]) if j != 2)


def test_tune_calibrate_writes_channel_gains_and_estimate_applies_them(tmp_path):
    from train_track_monitor.pipeline.estimate import run_estimate
    from train_track_monitor.pipeline.tune import run_tune
    res = simulate_scenario(SCENARIOS["T3"], seed=4, duration_s=9.0)
    bag = write_run_bag(res, tmp_path / "t3")
    run_tune(str(bag), str(tmp_path / "tune"), seconds=3.0, calibrate=True, per_decade=1)
    from train_track_monitor.estimation.settings import load_params
    gains = load_params(tmp_path / "tune" / "params.yaml").calibration.channel_gains
    assert abs(gains[2] - 0.92) < 0.01 and all(abs(g - 1) < 0.01 for j, g in enumerate(gains) if j != 2)
    p = tmp_path / "gains.yaml"
    p.write_text(f"estimator:\n  channel_gains: {gains}\n")
    s = run_estimate(str(bag), str(tmp_path / "est"), params=str(p))
    assert s["sensor_health"]["suspect"] == [] and s["chainage"]["odometry_scale_error"] is not None
    d = (tmp_path / "est" / "defects.csv").read_text().splitlines()[0]
    q = (tmp_path / "est" / "quality.csv").read_text().splitlines()[0]
    assert d.endswith(",depth_pm_mm,location_pm_m") and q.endswith(",left_sd_pm_mm,right_sd_pm_mm")


# ------------------------------------------------------------------ live (ROS 2)
@pytest.mark.parametrize("scenario", ["T1", "T3"])
def test_live_node_names_the_fault_and_equals_estimate(tmp_path, scenario):
    pytest.importorskip("rclpy")
    from rclpy.serialization import deserialize_message
    from diagnostic_msgs.msg import DiagnosticArray
    from rosutil import add_nodes, params, ros_context, spin_until
    from test_nodes import Probe, assert_same_profile, offline_profile, profile_of
    from train_track_monitor.io import messages as m
    from train_track_monitor.nodes.estimator import EstimatorNode
    from train_track_monitor.nodes.simulator import SimulatorNode
    with ros_context() as (ctx, ex, nodes):
        est = EstimatorNode(context=ctx, parameter_overrides=params(
            accel_qos_depth=10000, odom_qos_depth=10000, diagnostics_period_s=0.5))
        probe = Probe(ctx, {m.PROFILE_TOPIC: m.POINTCLOUD2, m.ODOM_TOPIC: m.ODOMETRY, m.ACCEL_TOPIC: m.POINTCLOUD2,
                            "/diagnostics": m.DIAGNOSTIC_ARRAY}, depth=20000)
        sim = SimulatorNode(context=ctx, parameter_overrides=params(
            scenario=scenario, duration_s=10.0, rate=1.0, start_delay_s=0.0, wait_for_subscribers=2))
        add_nodes(ex, nodes, est, sim, probe.node)
        assert spin_until(ex, lambda: sim.finished, 40.0)
        spin_until(ex, lambda: est.intake.count.accepted == 10000, 30.0)
        spin_until(ex, lambda: False, 1.2)
        arrays = [deserialize_message(d, DiagnosticArray) for d in probe.got["/diagnostics"]]
        captured = [(m.ODOM_TOPIC, m.ODOMETRY, d) for d in probe.got[m.ODOM_TOPIC]]
        captured += [(m.ACCEL_TOPIC, m.POINTCLOUD2, d) for d in probe.got[m.ACCEL_TOPIC]]
        node_prof = profile_of(probe.got[m.PROFILE_TOPIC])
        assert est.odom_received == len(probe.got[m.ODOM_TOPIC]), (est.odom_received, len(probe.got[m.ODOM_TOPIC]))
        assert est.intake.count.accepted == 10000
    first = None                         # data seconds at the first report naming the fault
    for a in arrays:
        st = {s.name: s for s in a.status}
        if "train_track_monitor/estimator" not in st:
            continue
        data_s = int({kv.key: kv.value for kv in st["train_track_monitor/estimator"].values}["samples_accepted"]) / 1000
        want = "train_track_monitor/sensors" if scenario == "T3" else "train_track_monitor/chainage"
        s = st.get(want)
        level = s.level[0] if s is not None and isinstance(s.level, bytes) else getattr(s, "level", None)
        if s is not None and level == 1 and (scenario != "T3" or "w2_left" in s.message):
            first = data_s
            break
    assert first is not None and first <= 10.0, first
    vals = {kv.key: kv.value for kv in s.values}
    if scenario == "T1":
        assert abs(float(vals["odometry_scale_error"]) - 0.01) < 0.001
    else:                                # per channel: sensitivity, noise floor, bias, clipping, state
        assert float(vals["w2_left_sensitivity"]) < 0.95 and vals["w2_left_state"].startswith("out of fusion")
        assert abs(float(vals["w2_left_bias_mps2"])) < 0.1 and vals["w2_left_clipped"] == "0"
        assert 0 < float(vals["w1_left_noise_ratio"]) < 0.5
    offline = offline_profile(tmp_path, captured)
    assert_same_profile(node_prof, offline, min_points=3000)
    i = np.searchsorted(offline[:, 0], node_prof["x"] - 1e-9)               # and the same σ (profile.csv: 4 digits)
    ok = i < offline.shape[0]
    for col, rail in ((3, "left_sigma"), (4, "right_sigma")):
        assert np.allclose(node_prof[rail][ok], offline[i[ok], col], rtol=1e-3, atol=0)


def test_live_node_publishes_the_defect_and_quality_bounds_of_estimate(tmp_path):
    """roughness/defects carries each defect's depth ± and location ±, /diagnostics' track_quality the
    segment's ±, equal to what estimate writes to defects.csv and quality.csv (the sample bag, replayed)."""
    pytest.importorskip("rclpy")
    from pathlib import Path
    from rclpy.serialization import deserialize_message
    from diagnostic_msgs.msg import DiagnosticArray
    from rosutil import add_nodes, params, ros_context, spin_until
    from test_nodes import Probe
    from train_track_monitor.io import messages as m
    from train_track_monitor.nodes.estimator import QUALITY_NAME, EstimatorNode
    from train_track_monitor.nodes.simulator import SimulatorNode
    from train_track_monitor.pipeline.estimate import run_estimate
    bag = Path(__file__).resolve().parent.parent / "bags" / "sample_150kmh"
    with ros_context() as (ctx, ex, nodes):
        est = EstimatorNode(context=ctx, parameter_overrides=params(diagnostics_period_s=0.2))
        probe = Probe(ctx, {m.DEFECTS_TOPIC: m.DIAGNOSTIC_ARRAY, "/diagnostics": m.DIAGNOSTIC_ARRAY})
        sim = SimulatorNode(context=ctx, parameter_overrides=params(
            mode="replay", bag=str(bag), rate=3.0, start_delay_s=0.0, wait_for_subscribers=1))
        add_nodes(ex, nodes, est, sim, probe.node)
        assert spin_until(ex, lambda: sim.finished, 30.0)
        spin_until(ex, lambda: est.intake.count.accepted >= 12000, 30.0)        # the bag's 12 s, all fed
        spin_until(ex, lambda: False, 0.6)
        live = [d for data in probe.got[m.DEFECTS_TOPIC]
                for d in m.decode_defects(deserialize_message(data, DiagnosticArray))]
        segments = {}
        for data in probe.got["/diagnostics"]:
            for st in deserialize_message(data, DiagnosticArray).status:
                if st.name == QUALITY_NAME:
                    v = {kv.key: kv.value for kv in st.values}
                    segments[float(v["start_m"])] = v
    run_estimate(str(bag), str(tmp_path / "offline"))
    off = np.genfromtxt(tmp_path / "offline" / "defects.csv", delimiter=",", names=True, dtype=None, encoding="utf-8")
    off = list(np.atleast_1d(off))
    assert len(live) >= 8
    for d in live:
        # the same defect: defects.csv carries 3 decimals, the message 6 significant digits (72.2905 m reads
        # 72.29 in one and 72.291 in the other)
        o = min(off, key=lambda r: abs(float(r["chainage_m"]) - d["chainage_m"]) + (str(r["rail"]) != d["rail"]))
        assert str(o["rail"]) == d["rail"] and abs(float(o["chainage_m"]) - d["chainage_m"]) < 6e-4, (d, o)
        assert 0.01 < d["depth_pm_mm"] < 1.0 and 0.0 < d["location_pm_m"] < 0.5, d      # 2σ: sensible sizes
        assert abs(d["depth_pm_mm"] - o["depth_pm_mm"]) < 1e-4 and abs(d["location_pm_m"] - o["location_pm_m"]) < 1e-3
    q = np.genfromtxt(tmp_path / "offline" / "quality.csv", delimiter=",", names=True)
    q = {float(r["start_m"]): r for r in np.atleast_1d(q)}
    assert segments
    for start, v in segments.items():
        for k in ("left_sd_pm_mm", "right_sd_pm_mm"):
            assert float(v[k]) > 0 and abs(float(v[k]) - q[start][k]) < 1e-4, (start, k, v[k], q[start][k])


def test_defect_bounds_round_trip_the_message_and_label_the_marker():
    pytest.importorskip("visualization_msgs")
    from train_track_monitor.io import messages as m
    from train_track_monitor.nodes.markers import DefectMarkers
    d = {"chainage_m": 12.5, "rail": "left", "kind": "weld", "amplitude_mm": -0.62, "length_m": 0.8, "score": 9.0,
         "level": "intervention", "depth_pm_mm": 0.2134, "location_pm_m": 0.061}
    back, = m.decode_defects(m.deserialize(m.encode_defects(1, [d]), m.DIAGNOSTIC_ARRAY))
    assert back["depth_pm_mm"] == 0.2134 and back["location_pm_m"] == 0.061
    truth, = m.decode_defects(m.deserialize(m.encode_defects(1, [{k: v for k, v in d.items() if "pm" not in k}]),
                                            m.DIAGNOSTIC_ARRAY))
    assert "depth_pm_mm" not in truth                                       # the truth has no ±
    assert DefectMarkers(0.75).array(0, [d]).markers[1].text == "weld -0.62 ± 0.21 mm ERROR"


def test_a_biased_channel_does_not_condemn_its_rail():
    """A channel with a bias of its own RMS is named (biased) and left out. It drags the rail's mean at the
    first decision, so the other three are flagged with it; they are then judged against each other, not
    against it, and come back (before: the four stayed suspect and the rail voted with all of them)."""
    res = simulate_scenario(SCENARIOS["S2"], seed=4, duration_s=8.0)
    rec = Recording.from_run(res)
    rec.accel[:, 1] += np.std(rec.accel[:, 1])                                 # w1_right
    _, est, _ = build_estimator(None, 16, res.fs_Hz)
    ProfileBlock.concat(feed_recording(rec, est))
    rep = est.health.report()
    assert rep["suspect"] == ["w1_right"], {n: c["reason"] for n, c in rep["channels"].items()}
    c = rep["channels"]["w1_right"]
    assert "biased" in c["reason"] and not c["in_fusion"] and c["first_flagged_at_m"] <= 25.0
    assert abs(c["bias_mps2"] - np.std(res.accel[:, 1])) < 0.1 * np.std(res.accel[:, 1])


def _clipping_run():
    """S2 with w2_left reading 30 % high and every channel clipped at the range the others reach at
    0.5 % of their samples (values at the range: the intake's ``saturated``, made missing there)."""
    res = simulate_scenario(SCENARIOS["S2"], seed=4, duration_s=8.0)
    rec = Recording.from_run(res)
    limit = float(np.quantile(np.abs(rec.accel), 0.995))
    rec.accel[:, 2] *= 1.3
    rec.accel[:] = np.clip(rec.accel, -limit, limit)
    return res, rec, limit


def test_a_clipping_channel_is_named_from_the_intakes_count():
    """The intake makes values at the range missing (so ``add_raw`` sees NaN); their per-channel count
    (``intake.Segment.clipped``) reaches the health, which names the channel that clips far more than its
    rail's others (they clip too, at 0.4-0.6 %: a deep defect's way, not a fault)."""
    from train_track_monitor.estimation.settings import config_from_values
    res, rec, limit = _clipping_run()
    _, est, _ = build_estimator(None, 16, res.fs_Hz, config_from_values({"saturation_mps2": limit}))
    ProfileBlock.concat(feed_recording(rec, est))
    rep = est.health.report()
    assert rep["suspect"] == ["w2_left"], {n: c["reason"] for n, c in rep["channels"].items()}
    c = rep["channels"]["w2_left"]
    assert "clipping" in c["reason"] and not c["in_fusion"] and c["first_flagged_at_m"] <= 50.0
    near = (np.abs(rec.accel) >= est.cfg.health.clip_fraction * limit).sum(axis=0)   # within 2 % or at the range
    assert [ch["clipped"] for ch in rep["channels"].values()] == list(near)         # every one of them counted
    assert est.conditioner.count.saturated == (np.abs(rec.accel) >= limit).sum()
    assert c["clipped_share"] > 0.02 and all(0 < ch["clipped_share"] < 0.012 for n, ch in rep["channels"].items()
                                             if n != "w2_left")


def test_live_node_names_a_clipping_channel_on_diagnostics(tmp_path):
    pytest.importorskip("rclpy")
    from rclpy.serialization import deserialize_message
    from diagnostic_msgs.msg import DiagnosticArray
    from test_nodes import _drive
    from train_track_monitor.io import messages as m
    from train_track_monitor.nodes.estimator import SENSORS_NAME
    from train_track_monitor.pipeline.recording import DEFAULT_START_NS, run_messages
    import dataclasses
    res, rec, limit = _clipping_run()
    run = dataclasses.replace(res, accel=rec.accel)
    msgs = [(topic, m.ODOMETRY if topic == m.ODOM_TOPIC else m.POINTCLOUD2, data)
            for _, part in run_messages(run, "block", 50, DEFAULT_START_NS) for topic, _, data in part
            if topic in (m.ODOM_TOPIC, m.ACCEL_TOPIC)]
    v, prof, diags = _drive(msgs, {"saturation_mps2": limit})
    assert v["values_saturated"] == (np.abs(rec.accel) >= limit).sum()
    sensors = [st for data in diags for st in deserialize_message(data, DiagnosticArray).status
               if st.name == SENSORS_NAME]
    clipping = [st for st in sensors if "clipping" in st.message]
    states = [{kv.key: kv.value for kv in st.values if kv.key.endswith("_state")} for st in clipping]
    assert clipping and all([k for k, v in sv.items() if "clipping" in v] == ["w2_left_state"] for sv in states)
    st = clipping[-1]              # WARN, the channel named, left out (at first all four wheels of the rail are
    #                                suspect: w2_left drags their mean, so they all vote until judged apart), counted
    vals = {kv.key: kv.value for kv in st.values}
    assert (st.level[0] if isinstance(st.level, bytes) else st.level) == 1
    assert vals["w2_left_state"].startswith("out of fusion") and "clipping" in vals["w2_left_state"]
    # counted so far when that status went out (live: when the diagnostics timer fired), beyond the
    # rule's peer ratio (HealthConfig.clip_peer_ratio x the median of the others) even against their largest
    from train_track_monitor.estimation.health import HealthConfig
    peer = HealthConfig().clip_peer_ratio
    assert int(vals["w2_left_clipped"]) > peer * max(int(vals[f"w{k}_left_clipped"]) for k in (1, 3, 4))
    last = {kv.key: kv.value for kv in sensors[-1].values}
    assert int(last["w2_left_clipped"]) <= (np.abs(rec.accel[:, 2]) >= 0.98 * limit).sum()
    # and the profile `estimate` makes of the same messages with the same range (the fusion left w2_left out alike)
    from test_nodes import assert_same_profile, profile_of
    from train_track_monitor.io.bags import BagWriter, qos
    from train_track_monitor.pipeline.estimate import run_estimate
    with BagWriter(tmp_path / "bag") as bw:
        for topic, ty in ((m.ODOM_TOPIC, m.ODOMETRY), (m.ACCEL_TOPIC, m.POINTCLOUD2)):
            bw.add_topic(topic, ty, qos(depth=1000))
        for k, (topic, _, data) in enumerate(msgs):
            bw.write(topic, DEFAULT_START_NS + k, data)
    (tmp_path / "p.yaml").write_text(f"estimator:\n  saturation_mps2: {limit!r}\n")
    s = run_estimate(str(tmp_path / "bag"), str(tmp_path / "off"), params=str(tmp_path / "p.yaml"))
    assert s["sensor_health"]["suspect"] == ["w2_left"]
    assert_same_profile(profile_of(prof), np.loadtxt(tmp_path / "off" / "profile.csv", delimiter=",", skiprows=1),
                        min_points=5000)
