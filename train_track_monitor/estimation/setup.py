"""Build the estimator from files: vehicle YAML, model choice, parameter YAML."""
from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

from ..model.modal import reduced_model
from ..model.sensor import AccelLowpass
from ..model.statespace import continuous_model, discretise
from ..model.vehicle import Vehicle, build_vehicle, load_vehicle, load_vehicle_data, perturbed
from .config import EstimatorConfig
from .settings import load_params
from .streaming import StreamingEstimator

__all__ = ["build_estimator", "load_params"]   # load_params re-exported from settings.py


def build_estimator(vehicle: Vehicle | str | Path | None = None, modes: int | None = 16, fs_Hz: float = 1000.0,
                    config: EstimatorConfig | None = None) -> tuple[Vehicle, StreamingEstimator, dict]:
    """The streaming estimator on the reduced (``modes``) or full (``modes=None``) model,
    discretised by ``config.discretisation`` (lagrange or foh, model/statespace.py)."""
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
    full = continuous_model(veh)
    ss = full if modes is None else reduced_model(veh, full, modes)[0]
    model = discretise(ss, 1.0 / fs_Hz, cfg.discretisation)
    info = {"model": "full" if modes is None else f"reduced, {modes} modes", "states": ss.n_states,
            "fs_Hz": fs_Hz, "method": cfg.method, "dkf": asdict(cfg.dkf), "dx_m": cfg.dx_m,
            "highpass_wavelength_m": cfg.highpass_wavelength_m, "vehicle": veh.name,
            "wheelset_mass_scale": cfg.calibration.wheelset_mass_scale, "discretisation": cfg.discretisation,
            "discrete_states": model.n_states,
            "accel_lowpass": {"order": cfg.sensor.lowpass_order, "cutoff_Hz": cfg.sensor.lowpass_Hz,
                              "delay_s": lowpass.group_delay_s}}
    return veh, StreamingEstimator(veh, model, cfg), info
