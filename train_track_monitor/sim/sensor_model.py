"""The simulator's accelerometer: anti-alias low-pass, sensitivity error, bias, noise.

A real axle-box accelerometer chain is not the ideal sampler of the
estimator's model. ``AccelerometerModel`` holds its parameters and
``apply`` turns the converged, high-rate truth into what the data logger
records:

1. an analog Butterworth low-pass (``lowpass_order``, ``lowpass_Hz``; order 0
   = none), run on the internal-rate signal (the analog prototype discretised
   by the bilinear transform with pre-warping at the internal rate, so its
   response at the output band is the analog one to < 0.1 %);
2. sampling at the output rate (every N-th internal sample; no further
   anti-alias: the filter above *is* the anti-alias filter);
3. a per-channel sensitivity factor 1 + ε_j, ε_j uniform in ±``sensitivity_error``
   (seeded), and a per-channel bias uniform in ±``bias_mps2``;
4. white Gaussian noise σ_j = ``noise_rel`` × the channel's clean RMS
   (or ``noise_sigma_mps2``).

The estimator side of the filter (``accel_lowpass_order``/``accel_lowpass_Hz``
in the estimator's model) is another module's; ``estimator_settings`` says
what a scenario gives the estimator.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy import signal


@dataclass(frozen=True)
class AccelerometerModel:
    """Parameters of the simulated accelerometer chain (see the module docstring)."""

    lowpass_order: int = 0
    lowpass_Hz: float = 0.0
    sensitivity_error: float = 0.0     # half-width of the uniform per-channel error, e.g. 0.03
    bias_mps2: float = 0.0             # half-width of the uniform per-channel bias
    noise_rel: float = 0.0
    noise_sigma_mps2: float | None = None

    def __post_init__(self) -> None:
        if self.lowpass_order < 0 or int(self.lowpass_order) != self.lowpass_order:
            raise ValueError(f"accelerometer low-pass order must be a non-negative integer, got {self.lowpass_order}")
        if self.lowpass_order and not self.lowpass_Hz > 0:
            raise ValueError(f"accelerometer low-pass cut-off must be positive, got {self.lowpass_Hz} Hz")
        if not 0 <= self.sensitivity_error < 1:
            raise ValueError(f"sensitivity error must be in [0, 1), got {self.sensitivity_error}")
        if self.bias_mps2 < 0 or self.noise_rel < 0 or (self.noise_sigma_mps2 or 0) < 0:
            raise ValueError("bias and noise must not be negative")

    def check_rates(self, fs_Hz: float) -> None:
        if self.lowpass_order and self.lowpass_Hz >= fs_Hz / 2:
            raise ValueError(f"accelerometer low-pass at {self.lowpass_Hz:g} Hz is not below fs/2 = {fs_Hz / 2:g} Hz")

    def estimator_settings(self) -> dict:
        """What an estimator that models this sensor's filter is given (params-file keys)."""
        return {"accel_lowpass_order": int(self.lowpass_order),
                "accel_lowpass_Hz": float(self.lowpass_Hz) if self.lowpass_order else 0.0}

    def describe(self) -> dict:
        return {**asdict(self), "lowpass_type": "butterworth"}


@dataclass
class SensedSignal:
    accel: np.ndarray          # (N, 8) recorded, m/s²
    clean: np.ndarray          # (N, 8) after the filter, before sensitivity, bias and noise
    sensitivity: np.ndarray    # (8,) factors 1 + ε_j
    bias_mps2: np.ndarray      # (8,)
    noise_sigma: np.ndarray    # (8,)


def lowpass(y: np.ndarray, order: int, cutoff_Hz: float, rate_Hz: float) -> np.ndarray:
    """The analog Butterworth low-pass on samples at ``rate_Hz`` (bilinear, pre-warped), causal."""
    if order == 0:
        return y
    sos = signal.butter(order, cutoff_Hz, btype="low", fs=rate_Hz, output="sos")  # pre-warped bilinear
    return signal.sosfilt(sos, y, axis=0)


def apply(model: AccelerometerModel, y_internal: np.ndarray, internal_Hz: float, step: int,
          seed: int) -> SensedSignal:
    """Sensor chain on the (N·step, 8) internal-rate truth; returns N output samples."""
    model.check_rates(internal_Hz / step)
    filtered = lowpass(y_internal, model.lowpass_order, model.lowpass_Hz, internal_Hz)
    clean = filtered[::step]
    rng = np.random.default_rng([seed, 0xACCE2])
    m = clean.shape[1]
    sens = 1.0 + rng.uniform(-1, 1, m) * model.sensitivity_error
    bias = rng.uniform(-1, 1, m) * model.bias_mps2
    rms = np.sqrt(np.mean(clean ** 2, axis=0))
    sigma = np.full(m, model.noise_sigma_mps2) if model.noise_sigma_mps2 is not None else model.noise_rel * rms
    accel = clean * sens + bias + rng.standard_normal(clean.shape) * sigma
    return SensedSignal(accel, clean, sens, bias, sigma)
