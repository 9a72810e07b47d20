"""Benchmark: defect detection and the track quality index (issue 6).

    python bench/defects.py [--seeds 10] [--duration 30]

1. S5 (10 welds, a = 0.2-0.8 mm, lambda = 0.5-1.2 m, 1 % noise) over the seeds:
   recall (all welds, and welds with a >= 0.3 mm), precision, mean and max
   location error, amplitude error (relative), through the streaming
   estimator exactly as `estimate` runs it.
2. S2 (no defects): false alarms per km.
3. Quality index on S2: per 200 m segment and rail, the estimate's index
   against the same index computed on the ground truth (largest relative
   difference over complete segments).
4. Squats at fs = 10 kHz (dx = 4 mm grid): recall and location error for
   squats a = 0.2-0.5 mm, 30-60 mm long (no bar; see the note it prints).
"""
from __future__ import annotations

import argparse

import numpy as np

from train_track_monitor.pipeline.estimate import feed_recording
from train_track_monitor.estimation.setup import build_estimator
from train_track_monitor.estimation.streaming import EstimatorConfig, ProfileBlock
from train_track_monitor.detection.quality import quality_of
from train_track_monitor.pipeline.recording import Recording
from train_track_monitor.sim.scenarios import SCENARIOS
from train_track_monitor.evaluation.scoring import match_defects
from train_track_monitor.sim.scenarios import simulate_scenario


def estimate(run, cfg: EstimatorConfig | None = None) -> ProfileBlock:
    rec = Recording.from_run(run)
    _, est, _ = build_estimator(None, 16, run.fs_Hz, cfg)
    return ProfileBlock.concat(feed_recording(rec, est, block=max(500, int(run.fs_Hz / 2))))


def judged_range(prof: ProfileBlock, margin_m: float = 8.0) -> tuple[float, float]:
    return float(prof.x_m[0] + margin_m), float(prof.x_m[-1] - margin_m)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--duration", type=float, default=30.0)
    args = ap.parse_args()
    tp = fp = fn = 0
    tp3 = fn3 = 0
    loc, amp = [], []
    for seed in range(1, args.seeds + 1):
        run = simulate_scenario(SCENARIOS["S5"], seed=seed, duration_s=args.duration)
        prof = estimate(run)
        truth = [d.record() for d in run.track.defects]
        lo, hi = judged_range(prof)
        truth = [t for t in truth if lo <= t["chainage_m"] <= hi]
        m = match_defects(prof.defects, truth)
        tp += m["n_matched"]
        fp += len(prof.defects) - m["n_matched"]
        fn += len(truth) - m["n_matched"]
        for t, d in m["pairs"]:
            loc.append(abs(d["chainage_m"] - t["chainage_m"]))
            amp.append(abs(d["amplitude_mm"] - t["amplitude_mm"]) / t["amplitude_mm"])
        big = [t for t in truth if t["amplitude_mm"] >= 0.3]
        mb = match_defects(prof.defects, big)
        tp3 += mb["n_matched"]
        fn3 += len(big) - mb["n_matched"]
        missed = [f"{t['rail']} {t['chainage_m']:.1f} m a={t['amplitude_mm']:.2f}" for t in truth
                  if all(t is not p[0] for p in m["pairs"])]
        print(f"S5 seed {seed:2d}: {len(truth)} welds, {len(prof.defects)} detections, {m['n_matched']} matched"
              + (f"; missed {', '.join(missed)}" if missed else ""))
    loc, amp = np.array(loc), np.array(amp)
    print(f"S5 x {args.seeds}: recall {tp / max(tp + fn, 1):.3f} (a >= 0.3 mm: {tp3 / max(tp3 + fn3, 1):.3f}), "
          f"precision {tp / max(tp + fp, 1):.3f}; location error mean {loc.mean():.3f} m, max {loc.max():.3f} m; "
          f"amplitude error mean {100 * amp.mean():.1f} %, max {100 * amp.max():.1f} %")
    # S2: false alarms and the quality index
    km = 0.0
    fa = 0
    worst = 0.0
    for seed in range(1, max(2, args.seeds // 2) + 1):
        run = simulate_scenario(SCENARIOS["S2"], seed=seed, duration_s=args.duration)
        prof = estimate(run)
        lo, hi = judged_range(prof)
        km += (hi - lo) / 1000
        fa += len(prof.defects)
        x = prof.x_m
        qt = quality_of(x, run.track("left", x), run.track("right", x), x[1] - x[0])
        for qe, qtr in zip(prof.quality, qt):
            if qe["complete"]:
                for rail in ("left", "right"):
                    worst = max(worst, abs(qe[f"{rail}_sd_mm"] / qtr[f"{rail}_sd_mm"] - 1))
        print(f"S2 seed {seed}: {len(prof.defects)} false alarms over {(hi - lo) / 1000:.2f} km; quality "
              + ", ".join(f"{q['start_m']:.0f}-{q['end_m']:.0f} m L {q['left_sd_mm']:.3f}/"
                          f"{t['left_sd_mm']:.3f} R {q['right_sd_mm']:.3f}/{t['right_sd_mm']:.3f} mm"
                          for q, t in zip(prof.quality, qt) if q["complete"]))
    print(f"S2: {fa / km:.2f} false alarms per km; quality index within {100 * worst:.1f} % of the truth's "
          f"(complete 200 m segments, est/true)")
    # squats at 10 kHz
    rng = np.random.default_rng(7)
    defects = [{"kind": "squat", "rail": r, "chainage_m": float(c), "amplitude_mm": float(a), "length_m": float(L)}
               for r, c, a, L in zip(rng.choice(["left", "right"], 8), np.linspace(100, 380, 8),
                                     rng.uniform(0.2, 0.5, 8), rng.uniform(0.03, 0.06, 8))]
    run = simulate_scenario(SCENARIOS["S2"], seed=11, duration_s=10.0, fs_Hz=10000.0, welds=0, defects=defects)
    prof = estimate(run, EstimatorConfig(dx_m=0.004))
    m = match_defects(prof.defects, defects)
    kinds = [d["kind"] for _, d in m["pairs"]]
    le = [abs(d["chainage_m"] - t["chainage_m"]) for t, d in m["pairs"]]
    print(f"squats at 10 kHz: {m['n_matched']} of {len(defects)} found, {len(prof.defects) - m['n_matched']} false; "
          f"kinds {kinds}; location error max {max(le) if le else float('nan'):.3f} m")


if __name__ == "__main__":
    main()
