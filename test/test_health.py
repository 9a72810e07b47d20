"""Sensor health (estimation/health.py) decides from the data, not from when the driver hands it over."""
from __future__ import annotations

import numpy as np

from test_trust import _clipping_run

from train_track_monitor.estimation import health as health_mod
from train_track_monitor.estimation.intake import InputConditioner, drive
from train_track_monitor.estimation.settings import config_from_values
from train_track_monitor.estimation.setup import build_estimator
from train_track_monitor.estimation.streaming import ProfileBlock
from train_track_monitor.pipeline.estimate import feed_recording


def _decisions(monkeypatch) -> list:
    """Every segment close's outcome: suspects and reasons, clipped shares, the raw sums decided on."""
    log = []
    close = health_mod.SensorHealth._close_segment

    def logged(self, *args):
        close(self, *args)
        log.append((self.segments, self.suspect.tolist(), list(self.reasons), self.clip_share().copy(),
                    self._dec.copy(), self.weight.tolist()))
    monkeypatch.setattr(health_mod.SensorHealth, "_close_segment", logged)
    return log


def test_health_is_independent_of_how_odometry_and_samples_interleave(monkeypatch):
    """The clipping run (marginal shares: a decision that flips shows) fed as ``estimate`` feeds it (odometry
    a chunk at once, then 50-sample blocks) and as the node did (20-sample blocks, each odometry message
    on its own before the block that follows it, the points it lets through emitted at once): the same
    suspects, reasons and weights at every segment close, the same shares and sums, the same profile."""
    res, rec, limit = _clipping_run()
    cfg = config_from_values({"saturation_mps2": limit})
    runs = []
    for style in ("estimate", "node"):
        log = _decisions(monkeypatch)
        _, est, _ = build_estimator(None, 16, res.fs_Hz, cfg)
        if style == "estimate":
            out = feed_recording(rec, est, block=50)
        else:
            cond = InputConditioner.from_config(res.fs_Hz, 8, cfg.intake, cfg.limits)
            out, j, ot = [], 0, rec.odom_stamps_ns
            for b0 in range(0, rec.stamps_ns.size, 20):
                st = rec.stamps_ns[b0:b0 + 20]
                while j < ot.size and ot[j] <= st[-1]:
                    out += est.add_odometry(int(ot[j]), float(rec.odom_chainage_m[j]), float(rec.odom_speed_mps[j]))
                    j += 1
                out += drive(est, cond.add(st, rec.accel[b0:b0 + 20]))
            out += drive(est, cond.finish()) + est.finish()
        runs.append((list(log), ProfileBlock.concat(out), est.health.report()))
        monkeypatch.undo()
    (log_a, prof_a, rep_a), (log_b, prof_b, rep_b) = runs
    assert len(log_a) >= 10 and len(log_a) == len(log_b)
    assert any("clipping" in r for entry in log_a for r in entry[2])
    for a, b in zip(log_a, log_b):
        assert a[:3] == b[:3] and a[5] == b[5], (a[:3], b[:3])
        np.testing.assert_allclose(a[3], b[3], rtol=1e-12, atol=0)
        np.testing.assert_allclose(a[4], b[4], rtol=1e-12, atol=1e-12)
    assert rep_a["suspect"] == rep_b["suspect"] == ["w2_left"]
    assert [c["clipped"] for c in rep_a["channels"].values()] == [c["clipped"] for c in rep_b["channels"].values()]
    n = min(prof_a.x_m.size, prof_b.x_m.size)
    assert n > 5000
    np.testing.assert_array_equal(prof_a.x_m[:n], prof_b.x_m[:n])
    for rail in ("left_m", "right_m"):
        assert np.abs(getattr(prof_a, rail)[:n] - getattr(prof_b, rail)[:n]).max() <= 1e-10


def test_raw_samples_wait_for_a_close_boundedly():
    """No point final for a long time (standing, no odometry): the raw samples held for the next close are
    taken into the decisions by age (health.RAW_HOLD_NS), not kept without bound; every one is counted."""
    names = [f"c{j}" for j in range(8)]
    h = health_mod.SensorHealth(names, ["left"] * 4 + ["right"] * 4, 0.25, 100.0)
    fs = 1000
    for k in range(130):                                   # 130 s of 1 kHz, no profile point
        st = (np.arange(fs) + k * fs) * 1_000_000
        h.add_raw(np.full((fs, 8), 0.5), st)
    held = sum(b[0].size for b in h._raw_due)
    assert held <= health_mod.RAW_HOLD_NS // 1_000_000 + fs
    assert h._dec[0][0] + held == 130 * fs and h.raw_n[0] == 130 * fs
