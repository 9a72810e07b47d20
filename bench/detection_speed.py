"""Benchmark: the streaming defect detector's own cost per second of data (issue 15).

    python bench/detection_speed.py BAG [--track YAML] [--call-samples N] [--repeat 5] [--inputs FILE]
                                        [--vs PYTHONPATH] [--check]

Feeds the bag to the streaming estimator as ``estimate`` does (``feed_recording``; ``--call-samples``
samples a call of the estimator: estimate's 10 000 by default, 50 as the node calls it) once, recording
every call the estimator makes to its ``DefectDetector`` (construction, ``add`` with the fused
profile's points, ``finish``); ``--inputs FILE`` keeps that record (pickle) and reuses it when it
exists. Then replays the record into fresh detectors, ``--repeat`` times after one untimed warm-up
(the templates' and filters' caches), timed in CPU seconds of the process (``time.process_time``,
one BLAS thread: what the work costs on a shared machine, not how long it waited), and prints the
detector's CPU seconds per data hour and per window.

``--vs PYTHONPATH`` replays the same record with another checkout's package (say main's) in a
child process, alternating A B A B per repeat, and prints the ratio B/A pair by pair; ``--check``
compares the two sides' defects (every field of every record, as ``repr``): they must be identical.
"""
from __future__ import annotations

import argparse
import json
import os
import pickle
import subprocess
import sys
import time
from pathlib import Path

from train_track_monitor.pipeline.blas import limit_blas_threads

limit_blas_threads()            # one BLAS thread, as the commands and nodes run (before numpy loads)

import numpy as np


def record(bag: str, track: str | None, call_samples: int | None) -> dict:
    """The bag fed through the estimator once; the calls into its detector(s), in order."""
    from train_track_monitor.detection.defects import DefectDetector
    from train_track_monitor.estimation.setup import build_estimator, load_params
    from train_track_monitor.model.modal import default_modes
    from train_track_monitor.pipeline.estimate import INTAKE_BLOCK_SAMPLES, feed_recording
    from train_track_monitor.pipeline.recording import load_recording

    calls: list[tuple] = []
    init, add, finish = DefectDetector.__init__, DefectDetector.add, DefectDetector.finish

    def rec_init(self, dx_m, config=None, wheel_radius_m=0.46):
        calls.append(("init", dx_m, config, wheel_radius_m))
        init(self, dx_m, config, wheel_radius_m)

    def rec_add(self, x_m, left_m, right_m):
        calls.append(("add", np.array(x_m, float), np.array(left_m, float), np.array(right_m, float)))
        return add(self, x_m, left_m, right_m)

    def rec_finish(self):
        calls.append(("finish",))
        return finish(self)

    DefectDetector.__init__, DefectDetector.add, DefectDetector.finish = rec_init, rec_add, rec_finish
    try:
        rec = load_recording(bag)
        _, est, _ = build_estimator(None, default_modes(track), rec.fs_Hz, load_params(None), track=track)
        if call_samples is None:                   # its end: est.finish()
            feed_recording(rec, est)
        else:                                      # calls below the intake's block: blocks of that size
            feed_recording(rec, est, block=min(INTAKE_BLOCK_SAMPLES, call_samples), call_samples=call_samples)
    finally:
        DefectDetector.__init__, DefectDetector.add, DefectDetector.finish = init, add, finish
    return {"calls": calls, "data_s": rec.stamps_ns.size / rec.fs_Hz}


def replay(calls: list[tuple]) -> list[dict]:
    """The recorded calls into fresh detectors: every defect they returned."""
    from train_track_monitor.detection.defects import DefectDetector
    det, out = None, []
    for c in calls:
        if c[0] == "init":
            det = DefectDetector(c[1], c[2], c[3])
        elif c[0] == "add":
            out += det.add(c[1], c[2], c[3])
        else:
            out += det.finish()
    return out


def windows(calls: list[tuple]) -> int:
    """Analysis windows the record makes (one a hop of profile, per detector)."""
    from train_track_monitor.detection.defects import DetectorConfig
    n, first, last, hop = 0, None, None, DetectorConfig().hop_m
    for c in calls:
        if c[0] == "init":
            n += 0 if first is None else int((last - first) / hop)
            hop, first, last = (c[2] or DetectorConfig()).hop_m, None, None
        elif c[0] == "add" and c[1].size:
            first, last = (c[1][0] if first is None else first), c[1][-1]
    return n + (0 if first is None else int((last - first) / hop))


def run_child(inputs: str) -> dict:
    """One timed replay, after an untimed one (caches, imports)."""
    with open(inputs, "rb") as f:
        data = pickle.load(f)
    replay(data["calls"])                                       # warm-up: caches, imports
    t0 = time.process_time()
    out = replay(data["calls"])
    cpu = time.process_time() - t0
    return {"cpu_s": cpu, "data_s": data["data_s"], "windows": windows(data["calls"]), "n": len(out),
            "defects": repr(sorted(out, key=lambda d: (d["chainage_m"], d["rail"])))}


def _child(pythonpath: str, inputs: str) -> dict:
    env = dict(os.environ, PYTHONPATH=pythonpath)
    cmd = [sys.executable, __file__, "-", "--inputs", inputs, "--child"]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("bag")
    ap.add_argument("--track", default=None, help="track YAML (as estimate's --track)")
    ap.add_argument("--call-samples", type=int, default=None,
                    help="samples a call of the estimator when recording (default: estimate's)")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--inputs", default=None, help="the detector's recorded inputs (made when missing)")
    ap.add_argument("--vs", default=None, help="PYTHONPATH of the package to compare with (B)")
    ap.add_argument("--check", action="store_true")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        print(json.dumps(run_child(a.inputs)))
        return
    inputs = a.inputs or f"/tmp/detection_speed_{os.getpid()}.pkl"
    if not Path(inputs).exists():
        with open(inputs, "wb") as f:
            pickle.dump(record(a.bag, a.track, a.call_samples), f)
    mine = os.environ.get("PYTHONPATH", str(Path(__file__).resolve().parents[1]))
    sides = [("A", mine)] + ([("B", a.vs)] if a.vs else [])
    print(f"bag {a.bag}; A = {mine}" + (f", B = {a.vs}" if a.vs else ""))
    res = {s: [] for s, _ in sides}
    for _ in range(a.repeat):
        for s, pp in sides:
            res[s].append(_child(pp, inputs))
    print(f"{'side':4} {'defects':>7} {'windows':>7} {'cpu s (median)':>14} {'cpu s / data h':>14} {'ms / window':>11}")
    for s, _ in sides:
        x = res[s][0]
        cpu = float(np.median([q["cpu_s"] for q in res[s]]))
        print(f"{s:4} {x['n']:7d} {x['windows']:7d} {cpu:14.3f} {3600 * cpu / x['data_s']:14.2f} "
              f"{1e3 * cpu / max(x['windows'], 1):11.3f}")
    if a.vs:
        ratios = [b["cpu_s"] / m["cpu_s"] for m, b in zip(res["A"], res["B"])]
        print(f"B/A median {np.median(ratios):.2f}x (runs {', '.join(f'{q:.2f}' for q in ratios)})")
        if a.check:
            same = res["A"][0]["defects"] == res["B"][0]["defects"]
            print(f"defects A vs B: {'identical' if same else 'DIFFERENT'}")
    if not a.inputs:
        os.unlink(inputs)


if __name__ == "__main__":
    main()
