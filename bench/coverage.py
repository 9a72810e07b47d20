"""Issue 13: σ coverage per scenario and rail — the fraction of valid profile points with
|BP(estimate − truth)| ≤ 2σ, BP the scoring's zero-phase 1–70 m band-pass (evaluation/coverage.py);
target 0.90–0.99 in every cell. Also the median σ and the band-passed error's RMS (µm), whose ratio
says how σ compares with the error it claims (a Gaussian error at σ: RMS/σ = 1). Where the run has
defects: the fraction of matched ones whose depth and location errors are within their ± (≈ 95 %).

run: python bench/coverage.py [--seed N[,N...]] [--duration S] [--only S2,F1,...]
(issue 13's table: --seed 1,2,3, the 102 cells of S0–S6, F1–F6, T1–T4 × 3 seeds × 2 rails)
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from train_track_monitor.estimation.settings import config_from_values
from train_track_monitor.estimation.setup import build_estimator
from train_track_monitor.estimation.streaming import ProfileBlock
from train_track_monitor.evaluation.coverage import TARGET, sigma_coverage
from train_track_monitor.evaluation.defect_scoring import match_defects
from train_track_monitor.model.modal import default_modes
from train_track_monitor.pipeline.estimate import feed_recording
from train_track_monitor.pipeline.recording import Recording, truth_grid
from train_track_monitor.sim.scenarios import SCENARIOS, simulate_scenario


def defect_coverage(res, prof: ProfileBlock) -> dict | None:
    """Matched defects (evaluation/defect_scoring.py): the fraction whose depth error is within
    ``depth_pm_mm`` and whose location error within ``location_pm_m``, and the median ratios."""
    pairs = match_defects(prof.defects, [d.record() for d in res.track.defects])["pairs"]
    if not pairs:
        return None
    de = np.array([abs(d["amplitude_mm"] - t["amplitude_mm"]) for t, d in pairs])
    le = np.array([abs(d["chainage_m"] - t["chainage_m"]) for t, d in pairs])
    dp = np.array([d["depth_pm_mm"] for _, d in pairs])
    lp = np.array([d["location_pm_m"] for _, d in pairs])
    return {"n": len(pairs), "depth": float(np.mean(de <= dp)), "location": float(np.mean(le <= lp)),
            "depth_ratio": float(np.median(de / dp)), "location_ratio": float(np.median(le / lp))}


def scenario_coverage(name: str, seed: int, duration_s: float | None) -> tuple[dict, ProfileBlock]:
    """Simulate a scenario, estimate it as ``estimate`` does (the scenario's model and track), cover it."""
    scn = SCENARIOS[name]
    res = simulate_scenario(scn, seed=seed, duration_s=duration_s)
    given = scn.estimator_given()          # the track and sensor model the scenario gives (bench/field.py)
    cfg = config_from_values({k: given[k] for k in ("accel_lowpass_order", "accel_lowpass_Hz") if k in given})
    modes = None if scn.estimator_model == "full" else default_modes(given["track"] or None)
    _, est, _ = build_estimator(None, modes, res.fs_Hz, cfg, track=given["track"] or None)
    prof = ProfileBlock.concat(feed_recording(Recording.from_run(res), est))
    cv = sigma_coverage(prof, *truth_grid(res))
    cv["defects"] = defect_coverage(res, prof) if res.track.defects else None
    return cv, prof


def _defect_cells(dc: dict | None) -> str:
    if dc is None:
        return ""
    return (f"   defects {dc['n']:2d}: depth within +- {dc['depth']:.2f} (err/pm {dc['depth_ratio']:.2f}),"
            f" location {dc['location']:.2f} ({dc['location_ratio']:.2f})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", default="2", help="seed, or comma-separated seeds (default 2)")
    ap.add_argument("--duration", type=float, default=20.0, help="seconds per run (default 20)")
    ap.add_argument("--only", default="", help="comma-separated scenarios (default: S0-S6, F1-F6, T1-T4)")
    a = ap.parse_args()
    names = a.only.split(",") if a.only else [n for n in SCENARIOS if n[0] in "SFT"]
    bad = cells = 0
    for seed in [int(v) for v in a.seed.split(",")]:
        print(f"== sigma coverage, seed {seed}, {a.duration:g} s runs: |BP(est - truth)| <= 2 sigma "
              f"(target {TARGET[0]:.2f}-{TARGET[1]:.2f}) ==")
        print("scen   left   right  pooled   points l/r    median sigma l/r (um)   rms err l/r (um)   ok   s")
        for name in names:
            t0 = time.perf_counter()
            cv, _ = scenario_coverage(name, seed, a.duration)
            out = [not TARGET[0] <= cv[r]["coverage"] <= TARGET[1] for r in ("left", "right")]
            bad, cells = bad + sum(out), cells + 2
            L, R = cv["left"], cv["right"]
            print(f"{name:5s}  {L['coverage']:.3f}  {R['coverage']:.3f}  {cv['pooled']:.3f}    "
                  f"{L['points']:5d}/{R['points']:5d}   {1e6 * L['median_sigma_m']:7.1f} / "
                  f"{1e6 * R['median_sigma_m']:7.1f}      {1e6 * L['rms_error_m']:6.1f} / {1e6 * R['rms_error_m']:6.1f}"
                  f"    {'NO ' if any(out) else 'yes'}  {time.perf_counter() - t0:4.0f}" + _defect_cells(cv["defects"]),
                  flush=True)
    print(f"cells outside the target: {bad} of {cells} (scenario x rail x seed)")


if __name__ == "__main__":
    main()
