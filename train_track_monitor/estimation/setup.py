"""Build the estimator from files: vehicle YAML, model choice, parameter YAML."""
from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

from ..model.modal import reduced_model
from ..model.statespace import continuous_model, discretise
from ..model.vehicle import Vehicle, build_vehicle, load_vehicle, load_vehicle_data, perturbed
from ..io.yamlio import load_yaml
from .streaming import METHODS, EstimatorConfig, StreamingEstimator

DETECTOR_KEYS = {"threshold": "defect_threshold", "alarm_mm": "defect_alarm_mm",
                 "min_amplitude_mm": "defect_min_mm", "separation_m": "defect_separation_m"}
PARAM_KEYS = {"Qw": float, "Qv": float, "Qr": float, "variant": str, "dx_m": float,
              "highpass_wavelength_m": float, "method": str, "dint_highpass_Hz": float,
              "wheelset_mass_scale": float, "saturation_mps2": float, "max_fill_s": float, "silent_s": float,
              **{k: float for k in DETECTOR_KEYS.values()}}


def load_params(path: str | Path | None) -> EstimatorConfig:
    """Estimator parameters from a YAML file (keys of PARAM_KEYS; all optional)."""
    cfg = EstimatorConfig()
    if path is None:
        return cfg
    p = Path(path)
    try:
        data = load_yaml(p.read_text()) or {}
    except OSError as exc:
        raise ValueError(f"{p}: cannot read parameters ({exc.strerror})") from exc
    except Exception as exc:  # noqa: BLE001 - YAML syntax
        raise ValueError(f"{p}: not valid YAML ({str(exc).splitlines()[0]})") from exc
    if not isinstance(data, dict):
        raise ValueError(f"{p}: expected a mapping of parameters")
    data = data.get("estimator", data)
    for k, v in data.items():
        if k not in PARAM_KEYS:
            raise ValueError(f"{p}: unknown parameter '{k}' (known: {', '.join(PARAM_KEYS)})")
        if PARAM_KEYS[k] is float and (isinstance(v, bool) or not isinstance(v, (int, float))):
            raise ValueError(f"{p}: {k}: not a number: {v!r}")
        if PARAM_KEYS[k] is float and v < 0:
            raise ValueError(f"{p}: {k}: must not be negative, got {v}")
    for k in ("Qw", "Qv", "Qr", "variant"):
        if k in data:
            setattr(cfg.dkf, k, PARAM_KEYS[k](data[k]))
    if "wheelset_mass_scale" in data and not 0.5 <= data["wheelset_mass_scale"] <= 2.0:
        raise ValueError(f"{p}: wheelset_mass_scale: {data['wheelset_mass_scale']} is outside [0.5, 2]")
    for k in ("dx_m", "highpass_wavelength_m", "dint_highpass_Hz", "wheelset_mass_scale", "saturation_mps2",
              "max_fill_s", "silent_s"):
        if k in data:
            setattr(cfg, k, float(data[k]))
    for field, key in DETECTOR_KEYS.items():           # detection thresholds (detection/defects.py)
        if key in data:
            setattr(cfg.detector, field, float(data[key]))
    if "method" in data:
        if data["method"] not in METHODS:
            raise ValueError(f"{p}: method: {data['method']!r} is not one of {', '.join(METHODS)}")
        cfg.method = data["method"]
    if data.get("variant", "consistent") not in ("consistent", "paper"):
        raise ValueError(f"{p}: variant: {data['variant']!r} is not 'consistent' or 'paper'")
    return cfg


def build_estimator(vehicle: Vehicle | str | Path | None = None, modes: int | None = 16, fs_Hz: float = 1000.0,
                    config: EstimatorConfig | None = None) -> tuple[Vehicle, StreamingEstimator, dict]:
    """The streaming estimator on the reduced (``modes``) or full (``modes=None``) FOH model."""
    cfg = config or EstimatorConfig()
    if isinstance(vehicle, Vehicle):
        veh = vehicle
        if cfg.wheelset_mass_scale != 1.0:
            raise ValueError("a calibrated wheelset mass needs the vehicle file, not a built Vehicle")
    elif cfg.wheelset_mass_scale != 1.0:
        data, src = load_vehicle_data(vehicle)
        veh = build_vehicle(perturbed(data, mass_scale={"ws": cfg.wheelset_mass_scale}), src)
    else:
        veh = load_vehicle(vehicle)
    full = continuous_model(veh)
    ss = full if modes is None else reduced_model(veh, full, modes)[0]
    model = discretise(ss, 1.0 / fs_Hz, "foh")
    info = {"model": "full" if modes is None else f"reduced, {modes} modes", "states": ss.n_states,
            "fs_Hz": fs_Hz, "method": cfg.method, "dkf": asdict(cfg.dkf), "dx_m": cfg.dx_m,
            "highpass_wavelength_m": cfg.highpass_wavelength_m, "vehicle": veh.name,
            "wheelset_mass_scale": cfg.wheelset_mass_scale}
    return veh, StreamingEstimator(veh, model, cfg), info
