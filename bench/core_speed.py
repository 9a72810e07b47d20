"""Benchmark: the streaming core's own cost, per second of data and per call (issue 15).

    python bench/core_speed.py BAG [--blocks 50,500] [--repeat 3] [--vs PYTHONPATH] [--check] [--alone] [--node]

Feeds a bag's data to ``StreamingEstimator`` the way ``estimate`` does (``feed_recording``:
``InputConditioner``, the odometry gate, ``drive``) in calls of each block size, and times
the whole feed in-process, in CPU seconds of the process (``time.process_time``: on a shared
machine, what the work costs rather than how long it waited). What the core calls in other
modules (the chainage fusion, the detector, the saturation guard, the quality index, σ's
``BandSigma``, the odometry gate and the odometry path ``add_odometry_many``) is timed apart
by wrapping their classes' methods (outermost call only); ``core`` is the rest: the
conditioner, the DKF, mapping, the grid, the wheels' interpolation, fusion, health, the
high-pass. ``streaming s`` is everything but the other helpers' modules (the chainage fusion, the
detector, the quality index, the saturation guard, the sensor health): the streaming core's own
cost with σ and the odometry gate (estimation/streaming, intake, dkf, fusion, uncertainty, rows,
model/statespace); ``health s`` the sensor health's own (estimation/health), and ``s.+h. CPU-s/h``
the two together per hour of data (the streaming core's owner's files). ``--alone``: those others
switched off instead (the chainage fusion, detection, the quality index, σ). Reading the bag and
building the model are not timed.

``--node``: fed as ``estimator_node`` feeds it instead: each odometry message alone as it comes
(the gate's ``check``, then ``add_odometry``, which maps and emits what waited for it; timed as core),
the samples in blocks. The profile is the offline one (node = offline).

``--vs PYTHONPATH`` runs the same figures with another checkout's package (say main's) in a
child process, alternating A B A B per repeat, and prints the ratios; ``--check`` compares the
two runs' profiles (x, both rails, σ, valid) and defects, which must be identical.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from train_track_monitor.pipeline.blas import limit_blas_threads

limit_blas_threads()            # one BLAS thread, as the commands and nodes run (before numpy loads; the
#                                 children inherit it): OpenBLAS's threads cost 70x on the DKF's products here

import numpy as np


def _wrap_classes(classes, acc: dict) -> None:
    """Every method of these classes adds its CPU time to acc['other'] (outermost call only)."""
    import functools
    depth = [0]

    def wrap(f):
        @functools.wraps(f)
        def g(*a, **k):
            if depth[0]:
                return f(*a, **k)
            depth[0] += 1
            t0 = time.process_time()
            try:
                return f(*a, **k)
            finally:
                acc["other"] += time.process_time() - t0
                depth[0] -= 1
        return g

    for cls, names in classes:
        for name in names or [n for n in vars(cls) if not n.startswith("__")]:
            v = vars(cls)[name]
            if isinstance(v, staticmethod):
                setattr(cls, name, staticmethod(wrap(v.__func__)))
            elif callable(v) and not isinstance(v, type):
                setattr(cls, name, wrap(v))


def feed_node(rec, est, block: int) -> list:
    """The node's order (nodes/estimator.py ``_on_odom``, ``_feed``): each odometry message through
    the gate and into the estimator alone, before the block of samples that reaches its stamp."""
    from train_track_monitor.estimation.intake import (ODOM_ACCEPT, ODOM_REJECT, InputConditioner,
                                                       OdometryGate, drive)
    c = est.cfg
    cond = InputConditioner.from_config(rec.fs_Hz, rec.accel.shape[1], c.intake, c.limits)
    gate = OdometryGate(c.limits)
    ot, os_, ov = rec.odom_stamps_ns, rec.odom_chainage_m, rec.odom_speed_mps
    var = np.zeros(ot.size) if rec.odom_cov_m2 is None else rec.odom_cov_m2
    out, j, n = [], 0, rec.stamps_ns.size

    def odometry_up_to(reach: int) -> None:
        nonlocal j
        while j < ot.size and ot[j] <= reach:
            verdict, msgs = gate.check(int(ot[j]), float(os_[j]), float(ov[j]))
            if verdict == ODOM_ACCEPT:
                out.extend(est.add_odometry(*msgs[0], float(var[j])))
            elif verdict != ODOM_REJECT:
                out.extend(est.relocalise(msgs))
            j += 1

    for b0 in range(0, n, block):
        b1 = min(n, b0 + block)
        odometry_up_to(int(rec.stamps_ns[b1 - 1]))
        out.extend(drive(est, cond.add(rec.stamps_ns[b0:b1], rec.accel[b0:b1])))
    odometry_up_to(np.iinfo(np.int64).max)
    out.extend(drive(est, cond.finish()) + est.finish())
    return [b for b in out if b.x_m.size or b.defects or b.quality]


def run_once(bag: str, block: int, out_npz: str | None = None, alone: bool = False, node: bool = False) -> dict:
    """One feed of the bag in calls of ``block`` samples: total and other seconds (``alone``:
    with the chainage fusion, detection, the quality index and σ switched off; ``node``: fed as
    the node feeds it, ``feed_node``)."""
    from train_track_monitor.detection.defects import DefectDetector
    from train_track_monitor.detection.quality import QualityIndex
    from train_track_monitor.detection.saturation import SaturationGuard
    from train_track_monitor.estimation import streaming
    from train_track_monitor.estimation.chainage import ChainageFusion
    from train_track_monitor.estimation.intake import OdometryGate
    from train_track_monitor.estimation.setup import build_estimator, load_params
    from train_track_monitor.estimation.uncertainty import BandSigma
    from train_track_monitor.pipeline.estimate import feed_recording
    from train_track_monitor.pipeline.recording import load_recording
    from train_track_monitor.estimation.streaming import ProfileBlock

    acc = {"other": 0.0}
    _wrap_classes([(ChainageFusion, None), (DefectDetector, None), (QualityIndex, None), (SaturationGuard, None),
                   (BandSigma, None), (OdometryGate, None),
                   (streaming.StreamingEstimator, (["add_odometry_many"] if node else
                                                   ["add_odometry", "add_odometry_many", "_append_odom"]))], acc)
    from train_track_monitor.estimation.health import SensorHealth
    foreign = {"other": 0.0}
    _wrap_classes([(ChainageFusion, None), (DefectDetector, None), (QualityIndex, None), (SaturationGuard, None),
                   (SensorHealth, None)], foreign)
    health = {"other": 0.0}
    _wrap_classes([(SensorHealth, None)], health)
    rec = load_recording(bag)
    cfg = load_params(None)
    if alone:
        cfg.chainage.enabled = cfg.detect = cfg.uncertainty.enabled = False
        cfg.quality.segment_m = 0.0
    _, est, _ = build_estimator(None, 16, rec.fs_Hz, cfg)
    calls = [0]
    add = est.add_samples

    def counted(*a, **k):
        calls[0] += 1
        return add(*a, **k)
    est.add_samples = counted
    t0 = time.process_time()
    blocks = feed_node(rec, est, block) if node else feed_recording(rec, est, block=block)
    total = time.process_time() - t0
    data_s = rec.stamps_ns.size / rec.fs_Hz
    if out_npz:
        p = ProfileBlock.concat(blocks)
        defects = [d for b in blocks for d in b.defects]
        np.savez(out_npz, x=p.x_m, left=p.left_m, right=p.right_m, sl=p.left_sigma_m, sr=p.right_sigma_m,
                 valid=p.valid_mask, stamps=p.final_stamp_ns,
                 defects=json.dumps(defects, sort_keys=True, default=float))
    return {"block": block, "total_s": total, "other_s": acc["other"], "core_s": total - acc["other"],
            "streaming_s": total - foreign["other"], "health_s": health["other"],
            "data_s": data_s, "calls": calls[0]}


def _child(pythonpath: str, bag: str, block: int, npz: str | None, alone: bool, node: bool) -> dict:
    env = dict(os.environ, PYTHONPATH=pythonpath)
    cmd = [sys.executable, __file__, bag, "--child", str(block)] + (["--npz", npz] if npz else []) + \
        (["--alone"] if alone else []) + (["--node"] if node else [])
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def _compare(a: str, b: str) -> str:
    A, B = np.load(a), np.load(b)
    lines = []
    for k in ("x", "left", "right", "sl", "sr", "stamps"):
        if A[k].shape != B[k].shape:
            lines.append(f"{k}: shapes {A[k].shape} vs {B[k].shape}")
            continue
        d = np.abs(A[k].astype(float) - B[k].astype(float))
        lines.append(f"{k}: max |d| {d.max() if d.size else 0.0:.3g}")
    lines.append(f"valid: {'same' if np.array_equal(A['valid'], B['valid']) else 'DIFFERENT'}")
    lines.append(f"defects: {_compare_defects(json.loads(str(A['defects'])), json.loads(str(B['defects'])))}")
    return ", ".join(lines)


def _compare_defects(a: list[dict], b: list[dict]) -> str:
    """'same', or the largest relative difference of their numbers where only numbers differ."""
    if a == b:
        return "same"
    if len(a) != len(b) or any(set(x) != set(y) for x, y in zip(a, b)):
        return "DIFFERENT"
    rel = 0.0
    for x, y in zip(a, b):
        for k in x:
            if x[k] == y[k]:
                continue
            if not all(isinstance(v, (int, float)) for v in (x[k], y[k])):
                return "DIFFERENT"
            rel = max(rel, abs(x[k] - y[k]) / max(abs(x[k]), abs(y[k])))
    return f"numbers only, max relative |d| {rel:.2g}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("bag")
    ap.add_argument("--blocks", default="50,500")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--vs", default=None, help="PYTHONPATH of the package to compare with (B)")
    ap.add_argument("--check", action="store_true")
    ap.add_argument("--alone", action="store_true", help="chainage fusion, detection, quality index and σ off")
    ap.add_argument("--node", action="store_true", help="fed as estimator_node feeds it (odometry one by one)")
    ap.add_argument("--child", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--npz", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child is not None:
        print(json.dumps(run_once(a.bag, a.child, a.npz, a.alone, a.node)))
        return
    mine = os.environ.get("PYTHONPATH", str(Path(__file__).resolve().parents[1]))
    sides = [("A", mine)] + ([("B", a.vs)] if a.vs else [])
    print(f"bag {a.bag}; A = {mine}" + (f", B = {a.vs}" if a.vs else "") +
          ("; chainage fusion, detection, quality, σ off" if a.alone else "") +
          ("; fed as the node feeds it" if a.node else ""))
    print(f"{'side':4} {'block':>5} {'calls':>6} {'total s':>8} {'other s':>8} {'core s':>8} "
          f"{'core ms/s data':>14} {'core us/call':>12} {'streaming s':>11} {'s. CPU-s/h':>10} {'s. us/call':>10} "
          f"{'health s':>8} {'s.+h. CPU-s/h':>13}")
    for block in (int(b) for b in a.blocks.split(",")):
        res = {s: [] for s, _ in sides}
        for r in range(a.repeat):
            for s, pp in sides:
                npz = f"/tmp/core_speed_{os.getpid()}_{s}_{block}.npz" if a.check and r == 0 else None
                res[s].append(_child(pp, a.bag, block, npz, a.alone, a.node))
        for s, _ in sides:
            med = {k: float(np.median([x[k] for x in res[s]])) for k in ("total_s", "other_s", "core_s",
                                                                         "streaming_s", "health_s")}
            own = float(np.median([x["streaming_s"] + x["health_s"] for x in res[s]]))
            x = res[s][0]
            print(f"{s:4} {block:5d} {x['calls']:6d} {med['total_s']:8.3f} {med['other_s']:8.3f} "
                  f"{med['core_s']:8.3f} {1e3 * med['core_s'] / x['data_s']:14.2f} "
                  f"{1e6 * med['core_s'] / x['calls']:12.1f} {med['streaming_s']:11.3f} "
                  f"{3600 * med['streaming_s'] / x['data_s']:10.2f} {1e6 * med['streaming_s'] / x['calls']:10.1f} "
                  f"{med['health_s']:8.3f} {3600 * own / x['data_s']:13.2f}")
        if a.vs:
            ratios = [b["core_s"] / m["core_s"] for m, b in zip(res["A"], res["B"])]
            tot = [b["total_s"] / m["total_s"] for m, b in zip(res["A"], res["B"])]
            own = [b["streaming_s"] / m["streaming_s"] for m, b in zip(res["A"], res["B"])]
            sh = [(b["streaming_s"] + b["health_s"]) / (m["streaming_s"] + m["health_s"])
                  for m, b in zip(res["A"], res["B"])]
            print(f"     block {block}: core B/A median {np.median(ratios):.2f}x "
                  f"(runs {', '.join(f'{q:.2f}' for q in ratios)}); streaming B/A {np.median(own):.2f}x "
                  f"(runs {', '.join(f'{q:.2f}' for q in own)}); streaming + health B/A {np.median(sh):.2f}x "
                  f"(runs {', '.join(f'{q:.2f}' for q in sh)}); total B/A {np.median(tot):.2f}x")
            if a.check:
                print(f"     block {block}: A vs B: "
                      + _compare(*(f"/tmp/core_speed_{os.getpid()}_{s}_{block}.npz" for s in "AB")))


if __name__ == "__main__":
    main()
