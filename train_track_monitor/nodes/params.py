"""The nodes' parameters as data: name, default, unit, range, description, whether it may change live.

Plain Python (no rclpy), so the defaults in ``config/*.yaml`` and the
validation are tested without a ROS graph; ``nodes/common.py`` turns a spec
into declared parameters with descriptors and an on-set validator.
"""
from __future__ import annotations

from typing import Any

from ..estimation.settings import MODEL_SETTINGS, SETTINGS
from ..io.settings import ParamSpec


ESTIMATOR = (
    ParamSpec("input", "block", "axle-box input form: axle_box/accel blocks or the eight Imu topics",
              choices=("block", "imu")),
    *MODEL_SETTINGS,
    ParamSpec("imu_timeout_s", 0.05, "Imu form: an instant is released this long after newer stamps, complete "
              "or not", "s", 0.001, 5.0, read_only=False),
    ParamSpec("odom_timeout_s", 0.5, "odometry older than this (stream time) is absent: ERROR, no profile",
              "s", 0.01, 60.0, read_only=False),
    ParamSpec("accel_qos_depth", 100, "keep-last depth of the axle_box/accel subscription", "messages", 1, 100000),
    ParamSpec("odom_qos_depth", 100, "keep-last depth of the odom subscription", "messages", 1, 100000),
    ParamSpec("imu_qos_depth", 1000, "keep-last depth of each Imu subscription", "messages", 1, 100000),
    ParamSpec("imu_best_effort", False, "Imu subscriptions best effort instead of reliable"),
    ParamSpec("diagnostics_period_s", 1.0, "period of /diagnostics", "s", 0.05, 60.0),
    ParamSpec("calibration_file", "estimator_params.yaml", "~/save_calibration writes the settings in use here "
              "(an estimate --params file; relative to the working folder)", read_only=False),
) + SETTINGS   # the estimator's settings: the same schema as the params file (estimation/settings.py)

RECORDER = (
    ParamSpec("bag", "", "output bag folder; empty: ttm_<date>-<time> in the working folder"),
    ParamSpec("topics", ["axle_box/accel", "odom", "roughness/profile", "roughness/defects", "/diagnostics",
                         "ground_truth/profile", "ground_truth/defects"],
              "topics to record (relative names resolve in the node's namespace)"),
    ParamSpec("qos_depth", 1000, "keep-last depth of each subscription", "messages", 1, 100000),
    ParamSpec("flush_period_s", 1.0, "close the open chunk this often: what a SIGKILL can lose", "s", 0.05, 60.0),
    ParamSpec("discovery_period_s", 0.5, "how often to look for the topics' types", "s", 0.05, 60.0),
)


def _simulator() -> tuple[ParamSpec, ...]:
    """The simulator's specs: its ranges come from pipeline/simulate.py, whose simulator imports
    (scipy.interpolate, scipy.signal: ~1.5 s) the estimator's start does not need."""
    from ..pipeline.simulate import FS_RANGE_HZ, SPEED_RANGE_KMH
    from ..sim.scenarios import SCENARIOS
    return (
        ParamSpec("mode", "synthesise", "synthesise a full-model run, or replay a bag",
                  choices=("synthesise", "replay")),
        ParamSpec("scenario", "S2", "synthesise: the evaluation scenario preset", choices=tuple(SCENARIOS)),
        ParamSpec("duration_s", 60.0, "synthesise: length of the run", "s", 1.0, 86400.0),
        ParamSpec("seed", 1, "synthesise: random seed of rails and noise", "", 0, 2**31 - 1),
        ParamSpec("speed_kmh", 0.0, "synthesise: constant speed; 0: the scenario's", "km/h", 0.0,
                  SPEED_RANGE_KMH[1]),
        ParamSpec("vehicle", "", "synthesise: vehicle YAML; empty: the reference car"),
        ParamSpec("fs_Hz", 1000.0, "synthesise: sample rate (the estimator's fs_Hz must match)", "Hz",
                  *FS_RANGE_HZ),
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


def __getattr__(name: str):
    """``SIMULATOR`` and ``SPECS`` (all three nodes' specs), made on first use (PEP 562)."""
    if name == "SIMULATOR":
        globals()[name] = _simulator()
    elif name == "SPECS":
        globals()[name] = {"estimator_node": ESTIMATOR, "simulator_node": __getattr__("SIMULATOR"),
                           "recorder_node": RECORDER}
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return globals()[name]


def defaults(specs: tuple[ParamSpec, ...]) -> dict[str, Any]:
    return {p.name: p.default for p in specs}
