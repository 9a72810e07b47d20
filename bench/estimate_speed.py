"""Benchmark: `estimate` real-time factor on 60 s of data, and the steady-state DKF against the time-varying one.

    python bench/estimate_speed.py [--duration 60]

1. Simulates S2 (150 km/h, 1 kHz, 1 % noise) for --duration s, writes the
   bag, and times the whole `estimate` command on it (bag read, model build,
   filter, fusion, outputs), for both input forms.
2. Runs the time-varying DKF (the reference) and the steady-state DKF over
   the first 4 s and prints their largest difference after 2 s, relative to
   max |p|, and the speed-up.
"""
from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from train_track_monitor.io import messages as m
from train_track_monitor.io.bags import BagWriter, qos, read_bag
from train_track_monitor.pipeline.estimate import run_estimate
from train_track_monitor.estimation.dkf import DKFParams, DualKalmanFilter, SteadyStateDKF
from train_track_monitor.estimation.setup import build_estimator
from train_track_monitor.pipeline.recording import write_run_bag
from train_track_monitor.sim.scenarios import SCENARIOS
from train_track_monitor.sim.scenarios import simulate_scenario


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=60.0)
    args = ap.parse_args()
    run = simulate_scenario(SCENARIOS["S2"], seed=1, duration_s=args.duration)
    with tempfile.TemporaryDirectory() as tmp:
        for form in ("block", "imu"):
            bag = Path(tmp) / form
            write_run_bag(run, bag, input_form=form)
            t0 = time.perf_counter()
            s = run_estimate(str(bag), str(Path(tmp) / f"out_{form}"))
            wall = time.perf_counter() - t0
            print(f"estimate, {form} bag, {args.duration:.0f} s of 8 x 1 kHz on {os.cpu_count()} cores: "
                  f"whole command {wall:.2f} s = {args.duration / wall:.0f}x faster than real time; "
                  f"filter, fusion, detection, quality alone {s['timing']['estimate_s']:.2f} s = "
                  f"{s['timing']['real_time_factor']:.0f}x")
            if form == "block":
                # a field recording: no ground truth, so no scoring and no truth files
                field = Path(tmp) / "field"
                raw = read_bag(bag)
                with BagWriter(field) as bw:
                    for topic in (m.ACCEL_TOPIC, m.ODOM_TOPIC):
                        bw.add_topic(topic, raw.topics[topic], qos())
                    for r in raw.messages:
                        if r.topic in (m.ACCEL_TOPIC, m.ODOM_TOPIC):
                            bw.write(r.topic, r.log_time_ns, r.data)
                t0 = time.perf_counter()
                run_estimate(str(field), str(Path(tmp) / "out_field"))
                wall = time.perf_counter() - t0
                print(f"estimate, block bag without ground truth (a field recording): whole command {wall:.2f} s = "
                      f"{args.duration / wall:.0f}x faster than real time")
    _, est, _ = build_estimator(None, 16, run.fs_Hz)
    model, n = est.model, 4000
    Y = run.accel[:n]
    t0 = time.perf_counter()
    p_tv, _ = DualKalmanFilter(model, DKFParams()).run(Y)
    t_tv = time.perf_counter() - t0
    t0 = time.perf_counter()
    p_ss = SteadyStateDKF(model, DKFParams()).run(Y)
    t_ss = time.perf_counter() - t0
    diff = np.abs(p_tv[2000:] - p_ss[2000:]).max() / np.abs(p_tv).max()
    print(f"steady-state vs time-varying DKF over 4 s: max |difference| after 2 s = {diff:.2e} of max |p|; "
          f"time-varying {t_tv:.3f} s, steady {t_ss:.4f} s ({t_tv / t_ss:.0f}x faster)")


if __name__ == "__main__":
    main()
