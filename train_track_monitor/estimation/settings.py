"""The estimator's settings: one schema for the params file, the node's parameters and the CLI.

Each setting names its place in ``EstimatorConfig`` (a dotted path, e.g.
``dkf.Qv``); its default is read from the dataclasses (config.py), so a
default is written once. The schema adds what the dataclasses do not say:
the unit, the range and whether the node may change it live. Used by

* ``load_params`` / ``write_params``: the params file (``estimator:`` mapping),
  validated with every error reported at once, and written back whole
  (``tune`` round-trips the file it was given);
* ``nodes/params.py``: the estimator node's parameters (descriptors, ranges);
* the node and the CLI, to build an ``EstimatorConfig`` from values.

Why dataclasses and not pydantic: the node needs the ranges as ROS parameter
descriptors and the core stays free of a validation framework; the checks are
a dozen lines (io/settings.py), and the dataclasses are what the filters take.
"""
from __future__ import annotations

import copy
from dataclasses import fields, is_dataclass
from pathlib import Path
from typing import Any

from ..io.settings import ParamSpec, SettingsError, check_mapping
from ..io.yamlio import load_yaml_file
from .config import HOLDS, METHODS, EstimatorConfig

_DEFAULTS = EstimatorConfig()


def _get(obj: Any, path: str) -> Any:
    for part in path.split("."):
        obj = getattr(obj, part)
    return obj


def _set(obj: Any, path: str, value: Any) -> None:
    *head, last = path.split(".")
    for part in head:
        obj = getattr(obj, part)
    setattr(obj, last, value)


def _s(name: str, path: str, description: str, unit: str = "", low: float | None = None,
       high: float | None = None, choices: tuple[str, ...] = (), read_only: bool = True) -> ParamSpec:
    PATHS[name] = path
    return ParamSpec(name, _get(_DEFAULTS, path), description, unit, low, high, choices, read_only)


PATHS: dict[str, str] = {}
SETTINGS: tuple[ParamSpec, ...] = (
    _s("method", "method", "estimator: the DKF, or the rivals (augmented KF, double integration)",
       choices=METHODS),
    _s("Qv", "dkf.Qv", "DKF random-walk input noise Q^v (L-curve: train-track-monitor tune)", "N^2", 1e-6, 1e30),
    _s("Qw", "dkf.Qw", "DKF state noise Q^w", "model units^2", 0.0, 1.0),
    _s("Qr", "dkf.Qr", "DKF measurement noise Q^r", "(m/s^2)^2", 1e-12, 1e6),
    _s("variant", "dkf.variant", "DKF form: 'consistent' (prediction, then the updates) or the chapter's "
       "'paper' ordering", choices=("consistent", "paper")),
    _s("discretisation", "discretisation", "the model's input hold: lagrange (degree 5, exact on a smooth rail) "
       "or the chapter's foh (9 % low at 1 kHz on a smooth rail)", choices=HOLDS),
    _s("accel_lowpass_order", "sensor.lowpass_order", "order of the accelerometers' Butterworth anti-alias "
       "low-pass; 0: none", "", 0, 10),
    _s("accel_lowpass_Hz", "sensor.lowpass_Hz", "cut-off of the accelerometers' low-pass (below fs_Hz/2)", "Hz",
       0.0, 25000.0),
    _s("dx_m", "dx_m", "chainage step of the published profile", "m", 0.001, 1.0),
    _s("highpass_wavelength_m", "highpass_wavelength_m", "cut-off wavelength of the drift high-pass; 0: off",
       "m", 0.0, 1e5),
    _s("wheelset_mass_scale", "calibration.wheelset_mass_scale", "calibrated wheelset mass, a factor on the "
       "vehicle file's (tune --calibrate)", "", 0.5, 2.0),
    _s("track_stiffness_scale", "calibration.track_stiffness_scale", "calibrated track stiffness, a factor on "
       "the track file's (tune --calibrate --track)", "", 0.2, 5.0),
    _s("track_damping_scale", "calibration.track_damping_scale", "calibrated track damping, a factor on the "
       "track file's (tune --calibrate --track)", "", 0.2, 5.0),
    _s("saturation_mps2", "intake.saturation_mps2", "samples at or beyond this magnitude are treated as missing",
       "m/s^2", 1.0, 1e5, read_only=False),
    _s("max_fill_s", "intake.max_fill_s", "holes and NaN runs up to this long are interpolated; longer ones "
       "restart the filter", "s", 0.0, 1.0, read_only=False),
    _s("silent_s", "intake.silent_s", "a channel without a changing finite value this long is reported silent",
       "s", 0.01, 60.0, read_only=False),
    _s("detect", "detect", "detect isolated defects on the fused profile"),
    _s("defect_threshold", "detector.threshold", "defect detection score (robust sigmas of the matched filter)",
       "", 3.0, 100.0),
    _s("defect_min_mm", "detector.min_amplitude_mm", "defects shallower than this are not reported", "mm",
       0.0, 10.0),
    _s("defect_limits", "detector.limits_file", "severity limits YAML (alert/intervention/immediate depths per "
       "defect kind, quality limits per speed class); empty: the shipped config/limits.yaml"),
    _s("defect_separation_m", "detector.separation_m", "one defect is reported per this distance", "m",
       0.05, 50.0),
    _s("quality_segment_m", "quality.segment_m", "segment length of the track quality index; 0: off", "m",
       0.0, 10000.0),
    _s("dint_highpass_Hz", "dint.highpass_Hz", "double integration only: its drift high-pass", "Hz",
       0.01, 100.0),
    _s("chainage_measure_cells", "chainage.measure_cells", "chainage from the data: a wheelbase delay "
       "measurement every this many speed cells (chainage.cell_s = 0.1 s); larger: cheaper, fewer measurements",
       "cells", 1, 10),
    # fault limits (intake.FaultLimits): what one message may do, in the node and in estimate
    _s("max_stamp_jump_s", "limits.max_stamp_jump_s", "samples stamped further ahead are held until "
       "resync_samples rows confirm them", "s", 0.05, 3600.0),
    _s("resync_samples", "limits.resync_samples", "consecutive consistent rows that confirm a stamp jump, or a "
       "stream behind the last stamp (a wrong stamp, a source restart)", "samples", 10, 100000),
    _s("max_speed_mps", "limits.max_speed_mps", "odometry faster than this is rejected", "m/s", 1.0, 200.0),
    _s("chainage_tolerance_m", "limits.chainage_tolerance_m", "odometry further than this off its "
       "predecessor's s + v dt (plus 10 % of v dt and 1 m/s^2 dt^2) is an outlier", "m", 0.1, 1000.0),
    _s("relocalise_after", "limits.relocalise_after", "consecutive consistent odometry messages that confirm "
       "a chainage jump: the profile restarts there", "messages", 2, 1000),
    _s("max_odom_gap_s", "limits.max_odom_gap_s", "odometry further apart is checked like a jump", "s", 0.1, 600.0),
    _s("min_speed_mps", "limits.min_speed_mps", "slower (standstill, creeping) is not mapped; motion resuming "
       "restarts the filter", "m/s", 0.0, 50.0),
    _s("max_gap_mapped_m", "limits.max_gap_mapped_m", "mapped samples further apart in chainage are not bridged",
       "m", 0.1, 1000.0),
    _s("max_unmapped_s", "limits.max_unmapped_s", "samples waiting longer for odometry are dropped (bounds memory)",
       "s", 1.0, 600.0),
    _s("channel_gains", "calibration.channel_gains", "relative sensitivity of each channel, w1_left..w4_right "
       "(tune --calibrate); divided out before the filter", "", 0.5, 2.0),
)
BY_NAME = {s.name: s for s in SETTINGS}

# the model behind the estimator: command-line options of estimate/tune, and node parameters
MODEL_SETTINGS: tuple[ParamSpec, ...] = (
    ParamSpec("vehicle", "", "vehicle YAML file; empty: the reference ICE3-type car"),
    ParamSpec("modes", 16, "modes of the reduced model; 0: the full 35-DOF model", "", 0, 39),
    ParamSpec("track", "", "track YAML under each wheel (e.g. config/track_ballasted.yaml); empty: a rigid "
              "track (on a track use 32 modes)"),
    ParamSpec("fs_Hz", 1000.0, "sample rate of the axle-box accelerometers", "Hz", 100.0, 50000.0),
)
MODEL = {s.name: s for s in MODEL_SETTINGS}


def config_from_values(values: dict[str, Any], base: EstimatorConfig | None = None) -> EstimatorConfig:
    """An EstimatorConfig with ``values`` (checked names) set over ``base`` (default: the defaults)."""
    cfg = copy.deepcopy(base) if base is not None else EstimatorConfig()
    for k, v in values.items():
        _set(cfg, PATHS[k], v)
    return cfg


def config_values(cfg: EstimatorConfig) -> dict[str, Any]:
    """Every setting's value in ``cfg``, in schema order (what ``write_params`` writes)."""
    return {s.name: _get(cfg, PATHS[s.name]) for s in SETTINGS}


def set_live(cfg: EstimatorConfig, name: str, value: Any) -> None:
    """Change one setting of a running estimator's config (the node's on-set path)."""
    _set(cfg, PATHS[name], value)


def load_params(path: str | Path | None) -> EstimatorConfig:
    """The params file: a mapping of settings, optionally under ``estimator:``; all optional."""
    if path is None:
        return EstimatorConfig()
    p = Path(path)
    data = load_yaml_file(p, "parameters", SettingsError)
    data = {} if data is None else data
    if isinstance(data, dict) and "estimator" in data:
        data = data["estimator"]
        if data is None:
            data = {}
    return config_from_values(check_mapping(data, SETTINGS, str(p)))


def write_params(path: str | Path, cfg: EstimatorConfig, comment: str = "") -> None:
    """Write every setting of ``cfg`` as a params file that ``load_params`` reads back equal."""
    lines = [f"# {line}" for line in comment.splitlines()] + ["estimator:"]
    for s in SETTINGS:
        v = _get(cfg, PATHS[s.name])
        text = ("true" if v else "false") if isinstance(v, bool) else repr(v) if isinstance(v, (int, float)) \
            else "[" + ", ".join(repr(float(x)) for x in v) + "]" if isinstance(v, list) else f'"{v}"'
        lines.append(f"  {s.name}: {text:<24} # {s.text}")
    Path(path).write_text("\n".join(lines) + "\n")


def _dataclass_leaves(obj: Any, prefix: str = "") -> list[str]:
    out = []
    for f in fields(obj):
        v = getattr(obj, f.name)
        out += _dataclass_leaves(v, prefix + f.name + ".") if is_dataclass(v) else [prefix + f.name]
    return out


LEAVES = _dataclass_leaves(_DEFAULTS)   # every field of the config (tests: which are settings, which are not)
__all__ = ["SETTINGS", "BY_NAME", "MODEL_SETTINGS", "MODEL", "PATHS", "LEAVES", "SettingsError", "config_from_values",
           "config_values", "set_live", "load_params", "write_params"]
