"""Build the estimator from files: vehicle YAML, model choice, parameter YAML."""
from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

from ..model.sensor import AccelLowpass
from ..model.track import TrackModel, coupled_vehicle, load_track
from ..model.vehicle import Vehicle, build_vehicle, load_vehicle, load_vehicle_data, perturbed
from . import cache
from .config import EstimatorConfig
from .settings import load_params
from .streaming import StreamingEstimator

__all__ = ["build_estimator", "load_params"]   # load_params re-exported from settings.py


def estimator_track(track: TrackModel | str | Path | None, cfg: EstimatorConfig) -> TrackModel | None:
    """The track the estimator models: the file's nominal track (no sections) with the
    calibrated scales of ``cfg``; None (rigid) when no track is given."""
    scales = (cfg.calibration.track_stiffness_scale, cfg.calibration.track_damping_scale)
    if not track:
        if scales != (1.0, 1.0):
            raise ValueError("the parameters hold a track calibration (track_stiffness_scale, "
                             "track_damping_scale) but no track was given (--track / track)")
        return None
    tm = track if isinstance(track, TrackModel) else load_track(track)
    return tm.nominal().scaled(*scales)


def build_estimator(vehicle: Vehicle | str | Path | None = None, modes: int | None = 16, fs_Hz: float = 1000.0,
                    config: EstimatorConfig | None = None, track: TrackModel | str | Path | None = None
                    ) -> tuple[Vehicle, StreamingEstimator, dict]:
    """The streaming estimator on the reduced (``modes``) or full (``modes=None``) model of the
    vehicle on ``track`` (model/track.py; None: the rigid track), discretised by
    ``config.discretisation`` (lagrange or foh, model/statespace.py); the model and the DKF gains
    come from the disk cache when these inputs built them before."""
    inputs = dict(locals())                    # every argument: the model cache's key (estimation/cache.py)
    cfg = config or EstimatorConfig()
    lowpass = AccelLowpass(cfg.sensor.lowpass_order, cfg.sensor.lowpass_Hz, fs_Hz)   # bad values: ValueError
    if isinstance(vehicle, Vehicle):
        veh = vehicle
        if cfg.calibration.wheelset_mass_scale != 1.0:
            raise ValueError("a calibrated wheelset mass needs the vehicle file, not a built Vehicle")
    elif cfg.calibration.wheelset_mass_scale != 1.0:
        data, src = load_vehicle_data(vehicle)
        veh = build_vehicle(perturbed(data, mass_scale={"ws": cfg.calibration.wheelset_mass_scale}), src)
    else:
        veh = load_vehicle(vehicle)
    tm = estimator_track(track, cfg)
    on_track = coupled_vehicle(veh, tm)
    model, n_states, gains, meta = cache.estimator_model(inputs, on_track, modes, fs_Hz, cfg,
                                                         with_fidelity=tm is not None and modes is not None)
    info = {"model": "full" if modes is None else f"reduced, {modes} modes", "states": n_states,
            "fs_Hz": fs_Hz, "method": cfg.method, "dkf": asdict(cfg.dkf), "dx_m": cfg.dx_m,
            "highpass_wavelength_m": cfg.highpass_wavelength_m, "vehicle": veh.name,
            "wheelset_mass_scale": cfg.calibration.wheelset_mass_scale, "discretisation": cfg.discretisation,
            "discrete_states": model.n_states,
            "accel_lowpass": {"order": cfg.sensor.lowpass_order, "cutoff_Hz": cfg.sensor.lowpass_Hz,
                              "delay_s": lowpass.group_delay_s},
            "track": tm.describe() if tm is not None else None}
    if tm is not None:
        info.update(track_stiffness_scale=cfg.calibration.track_stiffness_scale,
                    track_damping_scale=cfg.calibration.track_damping_scale)
        if "fidelity" in meta:
            info["fidelity"] = meta["fidelity"]
    return veh, StreamingEstimator(veh, model, cfg, gains=gains), info
