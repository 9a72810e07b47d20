"""Benchmark: the reading, writing and scoring parts of `estimate`, CPU seconds per data hour.

    python bench/io_speed.py BAG OUT [--repeat 3]

BAG is a bag ``estimate`` read, OUT the folder it wrote (profile.csv, truth.csv). Each part
is timed on its own (``time.process_time``, the best of ``--repeat``; CPU, not wall: the
machine is shared) and scaled to an hour of data:

- reading: ``BagStream.batches`` over the whole bag (mapping, CRCs, decompression, records,
  decoding the samples, odometry and truth; the Imu form's alignment of the eight channels);
- CSV: the rows of profile.csv and truth.csv formatted (``csvfmt.rows``, 8192 at a time, as
  ``estimate`` writes them);
- bag writing: the profile as ``roughness/profile`` messages of ~520 points (``encode_rails``)
  into a new zstd bag (``BagWriter``, CRCs included);
- truth scoring: both rails through ``streaming_scores.RailScore``, 50 000 points at a time.

Run it with another checkout first on PYTHONPATH for a before/after on the same bag (the
parts only use APIs both have).
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from train_track_monitor.evaluation.streaming_scores import RailScore
from train_track_monitor.io import csvfmt, messages as m
from train_track_monitor.io.bags import BagWriter, qos
from train_track_monitor.pipeline.recording import BagStream

CSV_ROWS = 8192
PIECE = 520                      # profile points a message (the estimate bag's)
SCORE_POINTS = 50_000            # points scored together (estimate's SCORE_BATCH_POINTS)
PROFILE_FMT = "%.6f,%.9e,%.9e,%.3e,%.3e,%d"
TRUTH_FMT = "%.6f,%.9e,%.9e"


def best(fn, repeat: int) -> float:
    out = []
    for _ in range(repeat):
        t0 = time.process_time()
        fn()
        out.append(time.process_time() - t0)
    return min(out)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("bag")
    ap.add_argument("out", help="the folder estimate wrote for BAG")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    prof = np.loadtxt(Path(args.out) / "profile.csv", delimiter=",", skiprows=1)
    truth = np.loadtxt(Path(args.out) / "truth.csv", delimiter=",", skiprows=1)
    holder: dict = {}

    def read() -> None:
        bs = BagStream(args.bag)
        n = sum(b.stamps_ns.size for b in bs.batches())
        holder["duration_s"] = n / bs.fs_Hz()
        holder["form"] = bs.input_form

    def csv() -> None:
        for arr, fmt in ((prof, PROFILE_FMT), (truth, TRUTH_FMT)):
            for i in range(0, arr.shape[0], CSV_ROWS):
                csvfmt.rows(fmt, arr[i:i + CSV_ROWS])

    def write() -> None:
        with tempfile.TemporaryDirectory() as tmp, BagWriter(Path(tmp) / "bag") as bag:
            bag.add_topic(m.PROFILE_TOPIC, m.POINTCLOUD2, qos())
            for i in range(0, prof.shape[0], PIECE):
                p = prof[i:i + PIECE]
                data = m.encode_rails(i, p[:, 0], p[:, 1], p[:, 2], 0.75, p[:, 3], p[:, 4], p[:, 5] > 0.5)
                bag.write(m.PROFILE_TOPIC, i, data)

    def score() -> None:
        for j, rail in ((1, "left"), (2, "right")):
            rs = RailScore()
            t = np.interp(prof[:, 0], truth[:, 0], truth[:, j])
            for i in range(0, prof.shape[0], SCORE_POINTS):
                sl = slice(i, i + SCORE_POINTS)
                rs.add(prof[sl, 0], prof[sl, j], t[sl], prof[sl, 5] > 0.5)
            rs.result()

    parts = (("reading", read), ("CSV", csv), ("bag writing", write), ("truth scoring", score))
    times = {name: best(fn, args.repeat) for name, fn in parts}
    hour = 3600.0 / holder["duration_s"]
    print(f"{Path(args.bag).name} ({holder['form']} form, {holder['duration_s']:.0f} s), CPU s, best of "
          f"{args.repeat}: " + ", ".join(f"{k} {v:.2f} ({v * hour:.1f} per data hour)" for k, v in times.items())
          + f"; all {sum(times.values()) * hour:.1f} per data hour")


if __name__ == "__main__":
    main()
