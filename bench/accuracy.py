"""Benchmark: accuracy table, scenario x method x rail x band (issue 4).

    python bench/accuracy.py [--duration 30] [--seeds 1]

DKF fused on S0-S4 and S6 (S5 is the defect scenario). Prints corr and nrmse
per band (D1, short, D2) for each rail, and the single-wheel (w1) row of the
DKF for comparison. The augmented Kalman filter and double integration are
not implemented yet (see the README).
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from train_track_monitor.estimate_command import feed_recording
from train_track_monitor.estimation.setup import build_estimator
from train_track_monitor.estimation.streaming import ProfileBlock
from train_track_monitor.recording import Recording
from train_track_monitor.scenarios import SCENARIOS
from train_track_monitor.scoring import score_profile
from train_track_monitor.sim_command import simulate_scenario


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--seeds", type=int, default=1)
    args = ap.parse_args()
    print(f"{'scen':<5}{'seed':>5} {'rail':<6}" + "".join(f"{b + ' corr':>12}{b + ' nrmse':>12}"
                                                      for b in ("D1", "short", "D2")) + f"{'RTF':>8}")
    for name in ("S0", "S1", "S2", "S3", "S4", "S6"):
        scn = SCENARIOS[name]
        for seed in range(1, args.seeds + 1):
            run = simulate_scenario(scn, seed=seed, duration_s=args.duration)
            st = np.round(run.t_s * 1e9).astype(np.int64)
            rec = Recording(None, "block", st, run.accel, st[::10], run.chainage_m[::10], run.speed_mps[::10])
            _, est, _ = build_estimator(None, None if scn.estimator_model == "full" else 16, run.fs_Hz)
            t0 = time.perf_counter()
            prof = ProfileBlock.concat(feed_recording(rec, est))
            rtf = (time.perf_counter() - t0) / run.duration_s
            for rail in ("left", "right"):
                sc = score_profile(prof.x_m, getattr(prof, f"{rail}_m"), prof.x_m, run.track(rail, prof.x_m))
                print(f"{name:<5}{seed:>5} {rail:<6}" + "".join(f"{sc[b]['corr']:12.5f}{sc[b]['nrmse']:12.4f}"
                                                            for b in ("D1", "short", "D2")) + f"{1 / rtf:7.0f}x")


if __name__ == "__main__":
    main()
