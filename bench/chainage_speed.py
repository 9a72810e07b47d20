"""Benchmark: the cost of chainage from the data (estimation/chainage.py) per second of data (issue 15).

    python bench/chainage_speed.py [--scenario T2] [--duration 60] [--seed 2] [--repeat 3] [--measure-cells 1 2 4]
    python bench/chainage_speed.py --bag BAG [--track YAML] [--repeat 3] [--call-samples 10000] [--vs /work/main]

Runs the scenario (or a recorded bag, ``--bag``) through ``estimate``'s driver once, recording what
the ChainageFusion gets (the odometry in the batches the offline driver gives, the wheels'
roughness estimates as the filter releases them), then replays that into fresh ChainageFusions:

- offline: the batches as recorded (``add_odometry_many``, ``add_signals`` as the estimator calls it);
- node: one odometry message at a time and 50 samples at a time, as ``estimator_node`` feeds it.

Prints the CPU time of each (best of ``--repeat``) in ms per second of data, in CPU-s per hour of
data and as a real-time factor, the measurement points, and the largest difference between the two replays' corrected
chainage (the node must equal ``estimate`` to 1e-9 m) and scale error. ``--measure-cells``: the
offline replay's cost at other measurement cadences (ChainageConfig.measure_cells), the same data.
``--call-samples``: the samples per estimator call of the recording run (default: ``estimate``'s,
pipeline/estimate.OFFLINE_CALL_SAMPLES).
``--vs TREE``: the same replays also through TREE's estimation/chainage.py (another checkout, e.g.
/work/main), the two in turn (A B A B ...): medians, the median of the paired ratios, and the
largest difference between the two's corrected chainage and fused cell speeds (0: bit-identical).
"""
from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import sys
import time
from pathlib import Path

import numpy as np

from train_track_monitor.estimation.chainage import ChainageFusion
from train_track_monitor.estimation.setup import build_estimator
from train_track_monitor.model.modal import default_modes
from train_track_monitor.pipeline.estimate import feed_recording
from train_track_monitor.pipeline.recording import Recording, load_recording
from train_track_monitor.sim.scenarios import SCENARIOS, simulate_scenario


def record(name: str, seed: int, duration_s: float, call_samples: int | None = None) -> tuple[tuple, list, float]:
    """The fusion's constructor arguments and every call it got in one offline run of a scenario."""
    scn = SCENARIOS[name]
    res = simulate_scenario(scn, seed=seed, duration_s=duration_s)
    track = scn.estimator_track or None
    _, est, _ = build_estimator(None, None if scn.estimator_model == "full" else default_modes(track), res.fs_Hz,
                                track=track)
    return record_run(est, Recording.from_run(res), call_samples)


def record_bag(bag: str, track: str | None, call_samples: int | None = None) -> tuple[tuple, list, float]:
    """The same for a recorded bag (the reference vehicle, the default model for the track)."""
    rec = load_recording(bag)
    _, est, _ = build_estimator(None, default_modes(track), rec.fs_Hz, track=track)
    return record_run(est, rec, call_samples)


def record_run(est, rec: Recording, call_samples: int | None = None) -> tuple[tuple, list, float]:
    """Feed a recording to an estimator as ``estimate``'s driver does, keeping every call its fusion gets."""
    chain = est.chain
    calls: list = []
    many, signals = chain.add_odometry_many, chain.add_signals

    def add_odometry_many(st, s, v, var=None):
        calls.append(("odometry", np.array(st), np.array(s), np.array(v),
                      np.zeros(len(st)) if var is None else np.array(var)))
        return many(st, s, v, var)

    def add_signals(t, r, valid):
        calls.append(("signals", np.array(t), np.array(r), np.array(valid)))
        return signals(t, r, valid)

    chain.add_odometry_many, chain.add_signals = add_odometry_many, add_signals
    feed_recording(rec, est, call_samples=call_samples)
    args = (est.delay, ["left" if j in est.left else "right" for j in range(len(est.delay))], 1.0 / est.model.dt,
            est.cfg.chainage)
    return args, calls, float(rec.stamps_ns[-1] - rec.stamps_ns[0]) * 1e-9


def fusion_of(tree: str) -> type:
    """ChainageFusion as another checkout's estimation/chainage.py defines it (``--vs``), loaded as a
    module of this package (its relative imports are this checkout's modules)."""
    path = Path(tree) / "train_track_monitor/estimation/chainage.py"
    spec = importlib.util.spec_from_file_location("train_track_monitor.estimation._vs_chainage", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod                                 # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod.ChainageFusion


def replay(args: tuple, calls: list, node: bool, fusion: type = ChainageFusion) -> tuple[float, ChainageFusion]:
    chain = fusion(*args)
    chain.released_log = []
    t0 = time.process_time()
    for kind, *x in calls:
        if kind == "odometry" and node:
            for msg in zip(*(col.tolist() for col in x)):
                chain.add_odometry(*msg)
        elif kind == "odometry":
            chain.add_odometry_many(*x)
        elif node:
            for i in range(0, x[0].size, 50):
                chain.add_signals(*(col[i:i + 50] for col in x))
        else:
            chain.add_signals(*x)
    chain.flush()
    return time.process_time() - t0, chain


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="T2", choices=sorted(SCENARIOS))
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--seed", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--measure-cells", type=int, nargs="*", default=[],
                    help="also replay offline with these measurement cadences (cells), to compare the cost")
    ap.add_argument("--bag", help="a recorded bag in place of the scenario (e.g. /tmp/speed5/bags/s5_block_600s)")
    ap.add_argument("--track", help="with --bag: the track YAML estimate is given (e.g. config/track_ballasted.yaml)")
    ap.add_argument("--call-samples", type=int, help="samples per estimator call of the recording run "
                    "(default: estimate's)")
    ap.add_argument("--vs", metavar="TREE", help="also replay through TREE's chainage.py, in turn: paired ratios")
    a = ap.parse_args()
    args, calls, dur = record_bag(a.bag, a.track, a.call_samples) if a.bag else \
        record(a.scenario, a.seed, a.duration, a.call_samples)
    label = a.bag.rstrip("/").split("/")[-1] if a.bag else a.scenario
    for n in a.measure_cells:
        alt = (*args[:3], dataclasses.replace(args[3], measure_cells=n))
        runs = [replay(alt, calls, False) for _ in range(a.repeat)]
        best = min(r[0] for r in runs)
        print(f"{label} {dur:.0f} s, offline, measure_cells {n}: {1e3 * best / dur:6.2f} ms CPU per s of data "
              f"(RTF {dur / best:6.0f}), {runs[0][1].measurements} measurements, "
              f"scale error {runs[0][1].scale_error():+.6%}")
    out = {}
    for mode in ("offline", "node"):
        runs = [replay(args, calls, mode == "node") for _ in range(a.repeat)]
        best = min(r[0] for r in runs)
        out[mode] = runs[0][1]
        print(f"{label} {dur:.0f} s, {mode:7s}: {1e3 * best / dur:6.2f} ms CPU per s of data "
              f"({3600 * best / dur:5.2f} CPU-s per data hour, RTF {dur / best:6.0f}), "
              f"{out[mode].measurements} measurements, {out[mode].rejected} rejected")
    if a.vs:
        compare(args, calls, dur, label, a.vs, a.repeat)
    ro, rn = (np.array(c.released_log, float) for c in (out["offline"], out["node"]))
    same = ro.shape == rn.shape and np.array_equal(ro[:, 0], rn[:, 0])
    diff = float(np.max(np.abs(ro[:, 1] - rn[:, 1]))) if same else float("nan")
    print(f"node vs offline: same stamps {same}, max |corrected chainage difference| {diff:.2e} m, "
          f"scale error {out['offline'].scale_error():+.6%} / {out['node'].scale_error():+.6%}")


def compare(args: tuple, calls: list, dur: float, label: str, tree: str, repeat: int) -> None:
    """This checkout's fusion (A) against TREE's (B), replayed in turn, offline and node-style."""
    other = fusion_of(tree)
    for mode in ("offline", "node"):
        ta, tb, last = [], [], None
        for _ in range(max(repeat, 1)):
            (t_a, ca), (t_b, cb) = replay(args, calls, mode == "node"), replay(args, calls, mode == "node", other)
            ta.append(t_a)
            tb.append(t_b)
            last = ca, cb
        ca, cb = last
        ra, rb = np.array(ca.released_log, float), np.array(cb.released_log, float)
        va, vb = np.frombuffer(ca.cell_v_mps), np.frombuffer(cb.cell_v_mps)
        same = ra.shape == rb.shape and np.array_equal(ra[:, 0], rb[:, 0]) and va.shape == vb.shape
        ds = float(np.max(np.abs(ra[:, 1:] - rb[:, 1:]))) if same else float("nan")
        dv = float(np.max(np.abs(va - vb))) if same else float("nan")
        print(f"{label} {mode:7s} vs {tree}: {3600 * np.median(ta) / dur:5.2f} vs {3600 * np.median(tb) / dur:5.2f} "
              f"CPU-s per data hour (medians of {len(ta)}), A/B {np.median(np.array(ta) / np.array(tb)):.3f}; "
              f"max |Δ| corrected (s, v) {ds:.2e}, cell speeds {dv:.2e} m/s, measurements "
              f"{ca.measurements}/{cb.measurements}, scale error {ca.scale_error():+.9%}/{cb.scale_error():+.9%}")


if __name__ == "__main__":
    main()
