"""Benchmark: seconds to simulate and write 60 s of 8 x fs data (issue 3).

    python bench/simulate.py [--duration 60]

Prints the time to simulate (full 35-DOF model, FOH, block recursion) and to
write the MCAP bag, at 1 kHz and at 10 kHz. Target: 60 s at 1 kHz < 10 s.
"""
from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from train_track_monitor.pipeline.recording import write_run_bag
from train_track_monitor.rail.roughness import Track
from train_track_monitor.sim.simulation import KMH, SpeedProfile, simulate
from train_track_monitor.model.vehicle import load_vehicle


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=60.0)
    args = ap.parse_args()
    veh = load_vehicle()
    print(f"cores: {os.cpu_count()}, duration {args.duration:g} s at 150 km/h, 8 channels")
    for fs in (1000.0, 10000.0):
        t0 = time.perf_counter()
        res = simulate(veh, Track.random(1, defects=[]), SpeedProfile.constant(150 * KMH, args.duration),
                       fs_Hz=fs, noise_rel=0.01)
        t1 = time.perf_counter()
        with tempfile.TemporaryDirectory() as d:
            write_run_bag(res, Path(d) / "bag", "block", block_len=int(fs / 20))
            t2 = time.perf_counter()
            size = sum(f.stat().st_size for f in (Path(d) / "bag").iterdir())
        print(f"fs {fs:>7.0f} Hz: simulate {t1 - t0:6.2f} s, write bag {t2 - t1:6.2f} s, "
              f"total {t2 - t0:6.2f} s ({size / 1e6:.1f} MB)")


if __name__ == "__main__":
    main()
