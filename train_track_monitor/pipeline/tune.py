"""``train-track-monitor tune``: the L-curve of Q^v over a bag; writes params.yaml, l_curve.png, l_curve.json."""
from __future__ import annotations

import json

import numpy as np

from .outputs import output_folder
from ..estimation.settings import load_params, write_params
from ..estimation.setup import build_estimator, estimator_track
from ..estimation.tuning import l_curve, plot_l_curve
from .recording import load_recording


def run_tune(bag: str, out: str, modes: int | None = 16, vehicle: str | None = None, params: str | None = None,
             seconds: float = 20.0, rule: str = "plateau", qv_range: tuple[float, float] = (1e4, 1e14),
             per_decade: int = 3, overwrite: bool = False, progress=None, calibrate: bool = False,
             track: str | None = None) -> dict:
    """Sweep Q^v over the first ``seconds`` of the bag; the chosen value goes to OUT/params.yaml.

    ``plateau`` (the default) writes the larger of the plateau and the starting Q^v (``params`` or the
    default 1e10 N²): on this model accuracy never falls with a larger Q^v, so the default can only keep or
    raise it, never make the estimate worse. ``corner`` writes the chapter's L-curve corner as it is; it lies
    2-3 decades below the Q^v that scores best (docs/evaluation.md).
    """
    out_dir = output_folder(out, overwrite)
    if not (0 < qv_range[0] < qv_range[1]):
        raise ValueError(f"the Q^v range must be 0 < min < max, got {qv_range[0]:g}:{qv_range[1]:g}")
    rec = load_recording(bag)
    cfg = load_params(params)
    estimator_track(track, cfg)                          # a bad track file or a calibration without one: now
    cal = None
    if calibrate:
        cal = calibrate_model(rec, vehicle, track, cfg)
        cal["channel_gains"] = channel_gains(rec, vehicle, modes, cfg, track)
        cfg.calibration.channel_gains = cal["channel_gains"]
    _, est, info = build_estimator(vehicle, modes, rec.fs_Hz, cfg, track=track)
    n = min(rec.stamps_ns.size, int(round(seconds * rec.fs_Hz)))
    if n < 2 * rec.fs_Hz:
        raise ValueError(f"{bag}: {n / rec.fs_Hz:.2f} s of data; the L-curve needs at least 2 s")
    decades = np.log10(qv_range[1] / qv_range[0])
    sweep = np.logspace(np.log10(qv_range[0]), np.log10(qv_range[1]), int(round(decades * per_decade)) + 1)
    lc = l_curve(est.model, rec.accel[:n], cfg.dkf, sweep, rule=rule, progress=progress)
    out_dir.mkdir(parents=True, exist_ok=True)
    plot_l_curve(lc, out_dir / "l_curve.png")
    qv_start = cfg.dkf.Qv
    qv = float(lc.Qv_best) if rule == "corner" else max(float(lc.Qv_best), qv_start)   # plateau: never lower
    cfg.dkf.Qv = qv
    # the whole configuration (the --params given, with the tuned and calibrated values), so that
    # estimate --params OUT/params.yaml runs exactly what was tuned
    write_params(out_dir / "params.yaml", cfg,
                 f"written by train-track-monitor tune ({rule} of the L-curve over {n / rec.fs_Hz:.1f} s of {bag})"
                 + (f"\nthe track scales apply to {track}: give it as --track (node: track)" if track else ""))
    result = {"bag": str(bag), "seconds": n / rec.fs_Hz, "estimator": info, **lc.as_dict(), "calibration": cal,
              "Qv_start": qv_start, "Qv_written": qv}
    (out_dir / "l_curve.json").write_text(json.dumps(result, indent=2))
    return result


def calibrate_model(rec, vehicle: str | None, track: str | None, cfg) -> dict:
    """``tune --calibrate``: the track's stiffness and damping scales (with a track), then the
    wheelset mass on that track; both written into ``cfg``. Returns what was found."""
    from ..estimation.calibration import track_scales, wheelset_mass_scale
    from ..estimation.streaming import EstimatorConfig
    from ..model.track import coupled_vehicle
    from ..model.vehicle import load_vehicle
    veh = load_vehicle(vehicle)
    found: dict = {}
    if track:
        v = rec.odom_speed_mps
        if v.size == 0 or np.ptp(v) > 0.04 * np.mean(v):
            raise ValueError(f"the track calibration needs a run at constant speed (+-2 %); the speed runs "
                             f"{np.min(v) * 3.6:.0f}-{np.max(v) * 3.6:.0f} km/h")
        nominal = estimator_track(track, EstimatorConfig())
        found["track"] = track_scales(veh, nominal, rec.accel, rec.fs_Hz, float(np.mean(v)))
        cfg.calibration.track_stiffness_scale = found["track"]["track_stiffness_scale"]
        cfg.calibration.track_damping_scale = found["track"]["track_damping_scale"]
    on_track = coupled_vehicle(veh, estimator_track(track, cfg))
    found.update(wheelset_mass_scale(on_track, rec.accel, rec.fs_Hz))
    cfg.calibration.wheelset_mass_scale = found["wheelset_mass_scale"]
    return found


def channel_gains(rec, vehicle: str | None, modes: int | None, cfg, track: str | None = None) -> list[float]:
    """Relative sensitivities of the eight channels from a run of the estimator over the bag
    (estimation/health.py: each channel against the other wheels of its rail), times the gains
    already applied; normalised to a median of 1 per rail."""
    from copy import deepcopy

    from .estimate import feed_recording
    c = deepcopy(cfg)
    c.health.enabled = True
    _, est, _ = build_estimator(vehicle, modes, rec.fs_Hz, c, track=track)
    feed_recording(rec, est)
    if est.health.segments < 2:
        raise ValueError("too short a run to fit the channel gains (two 25 m segments needed)")
    g = est.health.fitted_gains() * np.asarray(cfg.calibration.channel_gains, float)
    return [round(float(v), 5) for v in g]
