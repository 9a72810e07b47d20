"""Issue 13's figures: chainage from the data (T1, T2), σ coverage (S0–S6, T1–T4, F* when present),
sensor health (T3, T4). Prints a table per part; run: python bench/trust.py [--seed N] [--quick]

T1/T2: corrected chainage error at every defect (the true chainage at the instant the leading
wheelset passes it), defect recall/precision/location, D1 and short correlation, the odometry's
scale error as estimated against the truth. Coverage: the fraction of valid points with
|BP(estimate − truth)| ≤ 2σ, BP the scoring's zero-phase 1–70 m band-pass, per rail and pooled
(evaluation/coverage.py; bench/coverage.py prints it for every scenario at a chosen duration).
T3/T4: the channel named by sensor health, the chainage (and the data time) at which it was
first flagged, D1/short correlation and gain (std ratio) per rail.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from train_track_monitor.estimation.settings import config_from_values
from train_track_monitor.estimation.setup import build_estimator
from train_track_monitor.estimation.streaming import ProfileBlock
from train_track_monitor.evaluation.coverage import sigma_coverage
from train_track_monitor.evaluation.defect_scoring import match_defects
from train_track_monitor.evaluation.scoring import BANDS_M, bandpass, score_profile
from train_track_monitor.model.modal import default_modes
from train_track_monitor.pipeline.estimate import feed_recording
from train_track_monitor.pipeline.recording import Recording, truth_grid
from train_track_monitor.sim.scenarios import SCENARIOS, simulate_scenario


def _estimator(scn, fs_Hz: float, values: dict | None = None):
    """The estimator as ``estimate`` builds it for a scenario's bag: the model, track and sensor
    filter the scenario gives (``estimator_given``: F2's anti-alias filter too), ``values`` on top."""
    given = scn.estimator_given()
    values = {**{k: given[k] for k in ("accel_lowpass_order", "accel_lowpass_Hz") if k in given}, **(values or {})}
    modes = None if scn.estimator_model == "full" else default_modes(given["track"] or None)
    return build_estimator(None, modes, fs_Hz, config_from_values(values), track=given["track"] or None)[1]


def run(name: str, seed: int, duration_s: float | None = None):
    scn = SCENARIOS[name]
    res = simulate_scenario(scn, seed=seed, duration_s=duration_s)
    rec = Recording.from_run(res)
    est = _estimator(scn, res.fs_Hz)
    est.chain.released_log = released = []
    t0 = time.perf_counter()
    prof = ProfileBlock.concat(feed_recording(rec, est))
    return res, est, prof, np.array(released), time.perf_counter() - t0


def scores(res, prof) -> dict:
    x, left, right = truth_grid(res)
    out = {}
    for rail, tv in (("left", left), ("right", right)):
        sc = score_profile(prof.x_m, getattr(prof, f"{rail}_m"), x, tv)
        out[rail] = sc
        for band in BANDS_M:          # gain: the estimate's band RMS over the truth's (std ratio)
            xs = prof.x_m[(prof.x_m >= prof.x_m[0] + 50) & (prof.x_m <= prof.x_m[-1] - 50)]
            e = np.interp(xs, prof.x_m, getattr(prof, f"{rail}_m"))
            t = np.interp(xs, x, tv)
            sc[band]["gain"] = float(np.std(bandpass(e - e.mean(), 0.04, BANDS_M[band]))
                                     / np.std(bandpass(t - t.mean(), 0.04, BANDS_M[band])))
    return out


def chainage_part(seed: int) -> None:
    print("== chainage from the data (T1: odometry +1 %, T2: braking 160-80 km/h, -0.7 %, two slides) ==")
    print("scen  err@defects max  err max   scale est / true     recall prec  loc max   D1 l/r         "
          "short l/r      est s")
    for name in ("T1", "T2"):
        res, est, prof, rel, dt = run(name, seed)
        tt = (rel[:, 0] - rel[0, 0]) * 1e-9 + res.t_s[0]
        err = rel[:, 1] - np.interp(tt, res.t_s, res.chainage_m)
        at = [np.interp(res.t_s[np.searchsorted(res.chainage_m, d.chainage_m)], tt, err) for d in res.track.defects]
        sc = scores(res, prof)
        md = match_defects(prof.defects, [d.record() for d in res.track.defects])
        eps = est.chain.scale_error()
        true = SCENARIOS[name].odometry.scale_error
        print(f"{name}    {np.max(np.abs(at)):.4f} m       {np.max(np.abs(err)):.4f} m  "
              f"{100 * eps:+.4f} / {100 * true:+.2f} %"
              f"   {md['recall']:.2f}   {md['precision']:.2f}  {md['max_location_error_m']:.3f} m"
              f"  {sc['left']['D1']['corr']:.4f}/{sc['right']['D1']['corr']:.4f}"
              f"  {sc['left']['short']['corr']:.4f}/{sc['right']['short']['corr']:.4f}  {dt:.1f}")
        print(f"      slides found: {est.chain.slides()}")


def coverage_part(seed: int, names: list[str]) -> None:
    print("== sigma coverage per rail (evaluation/coverage.py; all scenarios: bench/coverage.py), target 0.90-0.99 ==")
    print("scen  left   right  pooled   median sigma (um)")
    for name in names:
        res, est, prof, _, _ = run(name, seed)
        cv = sigma_coverage(prof, *truth_grid(res))
        print(f"{name:5s} {cv['left']['coverage']:.3f}  {cv['right']['coverage']:.3f}  {cv['pooled']:.3f}    "
              f"{1e6 * cv['left']['median_sigma_m']:.0f} / {1e6 * cv['right']['median_sigma_m']:.0f}")


def health_part(seed: int) -> None:
    print("== sensor health (T3: w2_left 8 % low; T4: w3_right gain +20 % over the run) ==")
    print("scen  suspect    reason                         flagged at   D1 l/r         short l/r      gain D1 l/r")
    for name in ("T3", "T4"):
        res, est, prof, _, _ = run(name, seed)
        rep = est.health.report()
        sc = scores(res, prof)
        for ch in rep["suspect"] or ["-"]:
            c = rep["channels"].get(ch, {})
            at = c.get("first_flagged_at_m")
            t_at = (float(np.interp(at + float(np.max(res.wheel_delay_m)), res.chainage_m, res.t_s))
                    if at else float("nan"))
            print(f"{name}    {ch:10s} {c.get('reason', ''):30s} {at} m ({t_at:.1f} s of data)"
                  f"  {sc['left']['D1']['corr']:.4f}/{sc['right']['D1']['corr']:.4f}"
                  f"  {sc['left']['short']['corr']:.4f}/{sc['right']['short']['corr']:.4f}"
                  f"  {sc['left']['D1']['gain']:.3f}/{sc['right']['D1']['gain']:.3f}")
        print(f"      fitted gains (tune --calibrate): {np.round(rep['fitted_gains'], 4).tolist()}")


# the injected faults (as the tests inject them) on S2: (channel index, what the health must say, the edit)
def _bias(a, j, cfg):
    a[:, j] += np.std(a[:, j])


def _dead(a, j, cfg):
    a[:, j] = np.nan


def _gain(a, j, cfg):
    a[:, j] *= 0.92


def _noise(a, j, cfg):                     # white, twice the channel's RMS
    a[:, j] += np.random.default_rng(7).normal(0.0, 2.0 * np.std(a[:, j]), a.shape[0])


def _clipping(a, j, cfg):                  # a channel 30 % high clips at a range the others reach at 0.5 %
    cfg["saturation_mps2"] = float(np.quantile(np.abs(a), 0.995))
    a[:, j] *= 1.3
    a[:] = np.clip(a, -cfg["saturation_mps2"], cfg["saturation_mps2"])


FAULTS = {"bias": (1, "biased", _bias), "dead": (3, "dead", _dead), "gain -8 %": (2, "sensitivity", _gain),
          "noise": (4, "noisy", _noise), "clipping": (2, "clipping", _clipping)}


def health_run(name: str, seed: int, fault: str | None = None, duration_s: float | None = 20.0) -> dict:
    """Sensor health's report of a scenario run as ``estimate`` makes it (the scenario's given model,
    track and sensor filter), with one of ``FAULTS`` injected into what the estimator receives."""
    scn = SCENARIOS[name]
    res = simulate_scenario(scn, seed=seed, duration_s=duration_s)
    rec = Recording.from_run(res)
    values: dict = {}
    if fault is not None:
        FAULTS[fault][2](rec.accel, FAULTS[fault][0], values)
    est = _estimator(scn, res.fs_Hz, values)
    feed_recording(rec, est)
    return est.health.report()


def health_flags_part(seeds: list[int]) -> None:
    """False flags (healthy channels named) on model error (S6) and the field runs (F1–F6), true flags on
    the injected faults (S2 with FAULTS): channels ever suspect, and the share of their segments."""
    print(f"== sensor health flags, seeds {seeds}, 20 s runs (flagged: ever suspect; seg %: of segments) ==")
    print("run              flagged healthy channels (seg %)                 faulty channel: named, reason, seg %")
    for name, fault in [("S6", None)] + [(f"F{k}", None) for k in range(1, 7)] + [("S2", f) for f in FAULTS]:
        for seed in seeds:
            rep = health_run(name, seed, fault)
            j_bad, want = (FAULTS[fault][0], FAULTS[fault][1]) if fault else (None, "")
            chans = list(rep["channels"].items())
            seg = max(rep["segments"], 1)
            false = [f"{n}({100 * c['flagged_segments'] / seg:.0f})" for j, (n, c) in enumerate(chans)
                     if j != j_bad and c["first_flagged_at_m"] is not None]
            true = ""
            if fault:
                n, c = chans[j_bad]
                true = (f"{n}: {'yes' if want in c['reason'] or c['flagged_segments'] else 'NO '}, "
                        f"{'yes' if want in c['reason'] else 'NO '} ({c['reason'][:40]}), "
                        f"{100 * c['flagged_segments'] / seg:.0f}")
            label = f"{name} {fault or ''}".strip()
            print(f"{label:12s} s{seed}  {len(false)}  {' '.join(false)[:50]:50s}  {true}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="coverage on S2, S5, T2 only")
    ap.add_argument("--health-flags", default="", metavar="SEEDS",
                    help="only the sensor health's false and true flags on these seeds (e.g. 1,2,3)")
    a = ap.parse_args()
    if a.health_flags:
        health_flags_part([int(v) for v in a.health_flags.split(",")])
        return
    chainage_part(a.seed)
    names = ["S2", "S5", "T2"] if a.quick else [n for n in SCENARIOS if n[0] in "STF"]
    coverage_part(a.seed, names)
    health_part(a.seed)


if __name__ == "__main__":
    main()
