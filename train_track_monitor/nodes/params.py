"""The nodes' parameters as data: name, default, unit, range, description, whether it may change live.

Plain Python (no rclpy), so the defaults in ``config/*.yaml`` and the
validation are tested without a ROS graph; ``nodes/common.py`` turns a spec
into declared parameters with descriptors and an on-set validator.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from ..sim.scenarios import SCENARIOS


@dataclass(frozen=True)
class ParamSpec:
    name: str
    default: Any
    description: str
    unit: str = ""
    low: float | None = None          # inclusive range for numbers
    high: float | None = None
    choices: tuple[str, ...] = ()
    read_only: bool = True             # most change the model: set them at start-up

    def check(self, value: Any) -> str | None:
        """None if ``value`` is acceptable, else the reason in one line."""
        kind = type(self.default)
        if kind is float:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                return f"{self.name} must be a number, got {value!r}"
            if not math.isfinite(value):
                return f"{self.name} must be finite, got {value}"
        elif kind is int:
            if isinstance(value, bool) or not isinstance(value, int):
                return f"{self.name} must be an integer, got {value!r}"
        elif kind is bool:
            if not isinstance(value, bool):
                return f"{self.name} must be true or false, got {value!r}"
        elif kind is str:
            if not isinstance(value, str):
                return f"{self.name} must be a string, got {value!r}"
        elif kind is list:
            if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
                return f"{self.name} must be a list of strings, got {value!r}"
        if kind in (int, float):
            if self.low is not None and value < self.low:
                return f"{self.name} = {value} is below its minimum {self.low:g} {self.unit}".rstrip()
            if self.high is not None and value > self.high:
                return f"{self.name} = {value} is above its maximum {self.high:g} {self.unit}".rstrip()
        if self.choices and value not in self.choices:
            return f"{self.name} must be one of {', '.join(self.choices)}, got {value!r}"
        return None

    @property
    def text(self) -> str:
        """The descriptor text: description, unit and range."""
        parts = [self.description]
        if self.unit:
            parts.append(f"unit: {self.unit}")
        if self.low is not None or self.high is not None:
            parts.append(f"range: [{self.low if self.low is not None else '-inf'}, "
                         f"{self.high if self.high is not None else 'inf'}]")
        if self.choices:
            parts.append("one of: " + ", ".join(self.choices))
        return "; ".join(parts)


ESTIMATOR = (
    ParamSpec("input", "block", "axle-box input form: axle_box/accel blocks or the eight Imu topics",
              choices=("block", "imu")),
    ParamSpec("vehicle", "", "vehicle YAML file; empty: the reference ICE3-type car"),
    ParamSpec("modes", 16, "modes of the reduced model; 0: the full 35-DOF model", "", 0, 39),
    ParamSpec("fs_Hz", 1000.0, "sample rate of the axle-box accelerometers", "Hz", 100.0, 50000.0),
    ParamSpec("Qv", 1e10, "DKF random-walk input noise Q^v (L-curve: train-track-monitor tune)", "N^2", 1e-6, 1e30),
    ParamSpec("Qw", 1e-10, "DKF state noise Q^w", "model units^2", 0.0, 1.0),
    ParamSpec("Qr", 1e-2, "DKF measurement noise Q^r", "(m/s^2)^2", 1e-12, 1e6),
    ParamSpec("dx_m", 0.04, "chainage step of the published profile", "m", 0.005, 1.0),
    ParamSpec("highpass_wavelength_m", 1000.0, "cut-off wavelength of the drift high-pass; 0: off", "m", 0.0, 1e5),
    ParamSpec("saturation_mps2", 490.0, "samples at or beyond this magnitude are treated as missing", "m/s^2",
              1.0, 1e5, read_only=False),
    ParamSpec("max_fill_s", 0.01, "holes and NaN runs up to this long are interpolated; longer ones restart "
              "the filter", "s", 0.0, 1.0, read_only=False),
    ParamSpec("silent_s", 0.2, "a channel without a changing finite value this long is reported silent", "s",
              0.01, 60.0, read_only=False),
    ParamSpec("imu_timeout_s", 0.05, "Imu form: an instant is released this long after newer stamps, complete "
              "or not", "s", 0.001, 5.0, read_only=False),
    ParamSpec("odom_timeout_s", 0.5, "odometry older than this (stream time) is absent: ERROR, no profile",
              "s", 0.01, 60.0, read_only=False),
    ParamSpec("accel_qos_depth", 100, "keep-last depth of the axle_box/accel subscription", "messages", 1, 100000),
    ParamSpec("imu_qos_depth", 1000, "keep-last depth of each Imu subscription", "messages", 1, 100000),
    ParamSpec("imu_best_effort", False, "Imu subscriptions best effort instead of reliable"),
    ParamSpec("diagnostics_period_s", 1.0, "period of /diagnostics", "s", 0.05, 60.0),
    ParamSpec("defect_threshold", 6.0, "defect detection score (robust sigmas of the matched filter)", "",
              3.0, 100.0),
    ParamSpec("defect_min_mm", 0.1, "defects shallower than this are not reported", "mm", 0.0, 10.0),
    ParamSpec("defect_alarm_mm", 0.5, "defects this deep or deeper are ERROR, shallower WARN", "mm", 0.0, 20.0,
              read_only=False),
)

SIMULATOR = (
    ParamSpec("mode", "synthesise", "synthesise a full-model run, or replay a bag", choices=("synthesise", "replay")),
    ParamSpec("scenario", "S2", "synthesise: the evaluation scenario preset", choices=tuple(SCENARIOS)),
    ParamSpec("duration_s", 60.0, "synthesise: length of the run", "s", 1.0, 86400.0),
    ParamSpec("seed", 1, "synthesise: random seed of rails and noise", "", 0, 2**31 - 1),
    ParamSpec("speed_kmh", 0.0, "synthesise: constant speed; 0: the scenario's", "km/h", 0.0, 400.0),
    ParamSpec("vehicle", "", "synthesise: vehicle YAML; empty: the reference car"),
    ParamSpec("fs_Hz", 1000.0, "synthesise: sample rate (the estimator's fs_Hz must match)", "Hz", 100.0, 20000.0),
    ParamSpec("input", "block", "synthesise: publish blocks or the eight Imu topics", choices=("block", "imu")),
    ParamSpec("block_len", 20, "synthesise: samples per axle_box/accel block (20: 50 Hz at 1 kHz)", "samples", 1,
              10000),
    ParamSpec("bag", "", "replay: the bag folder"),
    ParamSpec("rate", 1.0, "playback speed: 1 is real time", "x", 0.01, 100.0),
    ParamSpec("start_delay_s", 0.5, "wait before the first message (discovery)", "s", 0.0, 60.0),
    ParamSpec("wait_for_subscribers", 0, "also wait until this many subscribers match the input topic(s)",
              "", 0, 100),
    ParamSpec("shutdown_when_done", False, "exit after the last message"),
)

RECORDER = (
    ParamSpec("bag", "", "output bag folder; empty: ttm_<date>-<time> in the working folder"),
    ParamSpec("topics", ["axle_box/accel", "odom", "roughness/profile", "roughness/defects", "/diagnostics",
                         "ground_truth/profile", "ground_truth/defects"],
              "topics to record (relative names resolve in the node's namespace)"),
    ParamSpec("qos_depth", 1000, "keep-last depth of each subscription", "messages", 1, 100000),
    ParamSpec("flush_period_s", 1.0, "close the open chunk this often: what a SIGKILL can lose", "s", 0.05, 60.0),
    ParamSpec("discovery_period_s", 0.5, "how often to look for the topics' types", "s", 0.05, 60.0),
)

SPECS = {"estimator_node": ESTIMATOR, "simulator_node": SIMULATOR, "recorder_node": RECORDER}


def defaults(specs: tuple[ParamSpec, ...]) -> dict[str, Any]:
    return {p.name: p.default for p in specs}
