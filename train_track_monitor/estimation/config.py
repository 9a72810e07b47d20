"""The estimator's configuration: one dataclass per part, composed.

Each part lives beside the code it configures (``DKFParams`` in dkf.py,
``DetectorConfig`` in detection/defects.py, ``QualityConfig`` in
detection/quality.py, ``IntakeConfig`` in intake.py, ``DintConfig`` in
baselines.py); ``EstimatorConfig`` composes them with the mapping and fusion
settings. The defaults written here are the only defaults: the settings
schema (settings.py) reads them for the params file, the node's parameters
and the command line.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from ..detection.defects import DetectorConfig
from ..detection.quality import QualityConfig
from ..model.sensor import SensorConfig
from ..model.statespace import DISCRETISATIONS
from .baselines import DintConfig
from .chainage import ChainageConfig
from .dkf import DKFParams
from .health import HealthConfig
from .intake import FaultLimits, IntakeConfig
from .uncertainty import UncertaintyConfig

METHODS = ("dkf", "akf", "dint")
HOLDS = tuple(d for d in DISCRETISATIONS if d != "zoh")    # the estimator's model: lagrange (default) or foh


@dataclass
class CalibrationConfig:
    """Model corrections fitted from the data (``tune --calibrate``, calibration.py)."""

    wheelset_mass_scale: float = 1.0
    track_stiffness_scale: float = 1.0       # of the given track file's k_t (tune --calibrate --track)
    track_damping_scale: float = 1.0         # of its c_t
    # relative sensitivity of each channel, w1_left..w4_right (health.py); divided out before the filter
    channel_gains: list = field(default_factory=lambda: [1.0] * 8)


@dataclass
class EstimatorConfig:
    method: str = "dkf"                      # "dkf", or the rivals "akf", "dint" (baselines.py)
    dx_m: float = 0.04                       # profile grid step
    highpass_wavelength_m: float = 1000.0    # drift high-pass of the fused profile; 0: off
    block: int = 20                          # DKF lifted block (samples): node and offline must agree
    detect: bool = True                      # defect detection on the fused profile
    dkf: DKFParams = field(default_factory=DKFParams)
    detector: DetectorConfig = field(default_factory=DetectorConfig)
    quality: QualityConfig = field(default_factory=QualityConfig)
    intake: IntakeConfig = field(default_factory=IntakeConfig)
    dint: DintConfig = field(default_factory=DintConfig)
    calibration: CalibrationConfig = field(default_factory=CalibrationConfig)
    discretisation: str = "lagrange"         # the model's input hold (model/statespace.py): lagrange or foh
    sensor: SensorConfig = field(default_factory=SensorConfig)   # the accelerometers (model/sensor.py)
    limits: FaultLimits = field(default_factory=FaultLimits)   # what one message may do (both drivers)
    chainage: ChainageConfig = field(default_factory=ChainageConfig)        # odometry checked by the wheelbase
    health: HealthConfig = field(default_factory=HealthConfig)              # sensor health
    uncertainty: UncertaintyConfig = field(default_factory=UncertaintyConfig)   # the published σ
