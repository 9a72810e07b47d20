"""Build the estimator from files: vehicle YAML, model choice, parameter YAML."""
from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

from ..model.vehicle import Vehicle, build_vehicle, load_vehicle, load_vehicle_data, perturbed
from . import cache
from .config import EstimatorConfig
from .settings import load_params
from .streaming import StreamingEstimator

__all__ = ["build_estimator", "load_params"]   # load_params re-exported from settings.py


def build_estimator(vehicle: Vehicle | str | Path | None = None, modes: int | None = 16, fs_Hz: float = 1000.0,
                    config: EstimatorConfig | None = None) -> tuple[Vehicle, StreamingEstimator, dict]:
    """The streaming estimator on the reduced (``modes``) or full (``modes=None``) FOH model
    (the model and the DKF gains from the disk cache when these inputs built them before)."""
    inputs = dict(locals())                    # every argument: the model cache's key (estimation/cache.py)
    cfg = config or EstimatorConfig()
    if isinstance(vehicle, Vehicle):
        veh = vehicle
        if cfg.calibration.wheelset_mass_scale != 1.0:
            raise ValueError("a calibrated wheelset mass needs the vehicle file, not a built Vehicle")
    elif cfg.calibration.wheelset_mass_scale != 1.0:
        data, src = load_vehicle_data(vehicle)
        veh = build_vehicle(perturbed(data, mass_scale={"ws": cfg.calibration.wheelset_mass_scale}), src)
    else:
        veh = load_vehicle(vehicle)
    model, n_states, gains = cache.estimator_model(inputs, veh, modes, fs_Hz, cfg)
    info = {"model": "full" if modes is None else f"reduced, {modes} modes", "states": n_states,
            "fs_Hz": fs_Hz, "method": cfg.method, "dkf": asdict(cfg.dkf), "dx_m": cfg.dx_m,
            "highpass_wavelength_m": cfg.highpass_wavelength_m, "vehicle": veh.name,
            "wheelset_mass_scale": cfg.calibration.wheelset_mass_scale}
    return veh, StreamingEstimator(veh, model, cfg, gains=gains), info
