"""Benchmark: accuracy table, scenario x method x rail x band (issue 4).

    python bench/accuracy.py [--duration 30] [--seeds 1]

The DKF fused on S0-S4 and S6 (S5 is the defect scenario), and on S2 and S3
also the single-wheel DKF (w1, mapped to chainage) and the rivals: the
augmented Kalman filter (akf) and double integration (dint), fused the same
way. Prints corr and nrmse per band (D1, short, D2) for each rail, and the
speed (x faster than real time, single process). dkf-cal (S2, S6): the
wheelset mass first fitted to the lateral mode seen in the data
(estimation/calibration.py, tune --calibrate).
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from train_track_monitor.pipeline.estimate import feed_recording
from train_track_monitor.estimation.calibration import wheelset_mass_scale
from train_track_monitor.estimation.dkf import SteadyStateDKF
from train_track_monitor.estimation.setup import build_estimator
from train_track_monitor.estimation.streaming import EstimatorConfig, ProfileBlock
from train_track_monitor.pipeline.recording import Recording
from train_track_monitor.sim.scenarios import SCENARIOS
from train_track_monitor.evaluation.scoring import score_profile
from train_track_monitor.sim.scenarios import simulate_scenario
from train_track_monitor.model.vehicle import load_vehicle

BANDS = ("D1", "short", "D2")


def _row(name, seed, method, rail, sc, speed):
    print(f"{name:<5}{seed:>5} {method:<10}{rail:<6}" + "".join(
        f"{sc[b]['corr']:12.5f}{sc[b]['nrmse']:12.4f}" for b in BANDS) + f"{speed:8.0f}x")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--seeds", type=int, default=1)
    args = ap.parse_args()
    print(f"{'scen':<5}{'seed':>5} {'method':<10}{'rail':<6}" +
          "".join(f"{b + ' corr':>12}{b + ' nrmse':>12}" for b in BANDS) + f"{'speed':>9}")
    for name in ("S0", "S1", "S2", "S3", "S4", "S6"):
        scn = SCENARIOS[name]
        modes = None if scn.estimator_model == "full" else 16
        methods = ["dkf", "akf", "dint"] if name in ("S2", "S3") else ["dkf"]
        methods += ["dkf-cal"] if name in ("S2", "S6") else []
        for seed in range(1, args.seeds + 1):
            run = simulate_scenario(scn, seed=seed, duration_s=args.duration)
            rec = Recording.from_run(run)
            for method in methods:
                cfg = EstimatorConfig(method=method.split("-")[0])
                if method == "dkf-cal":          # the wheelset mass fitted to the lateral mode in the data
                    cfg.calibration.wheelset_mass_scale = wheelset_mass_scale(load_vehicle(), run.accel, run.fs_Hz)[
                        "wheelset_mass_scale"]
                veh, est, _ = build_estimator(None, modes, run.fs_Hz, cfg)
                t0 = time.perf_counter()
                prof = ProfileBlock.concat(feed_recording(rec, est))
                speed = run.duration_s / (time.perf_counter() - t0)
                for rail in ("left", "right"):
                    sc = score_profile(prof.x_m, getattr(prof, f"{rail}_m"), prof.x_m, run.track(rail, prof.x_m))
                    _row(name, seed, method, rail, sc, speed)
                if method == "dkf" and name in ("S2", "S3"):
                    # one wheel alone (w1 left, w1 right), no fusion
                    r = SteadyStateDKF(est.model, est.cfg.dkf).run(run.accel) / veh.kH_N_per_m
                    x1 = run.chainage_m - veh.wheel_delay_m[0]
                    for rail, j in (("left", 0), ("right", 1)):
                        sc = score_profile(prof.x_m, np.interp(prof.x_m, x1, r[:, j]), prof.x_m,
                                           run.track(rail, prof.x_m))
                        _row(name, seed, "dkf-w1", rail, sc, float("nan"))


if __name__ == "__main__":
    main()
