"""From the four wheels of a rail to one profile: inverse-variance fusion and the drift high-pass.

The four wheelsets of a rail run over the same rail, so once each wheel's
estimate is mapped to chainage they are independent estimates of one
quantity. Their best linear unbiased combination weighs each by its inverse
variance (the DKF's posterior σ of the wheel's input, over kH):

    w_j = m_j / σ_j²                    (only wheels whose channel was measured: m_j = 1)
    r̂  = Σ_j w_j r_j / Σ_j w_j
    σ̂  = (Σ_j m_j / σ_j²)^(−1/2)

Where no wheel of the rail was measured, all four vote (their predictions)
with the σ of all four. A method without a posterior (double integration)
gives σ = NaN; its wheels are weighed equally and σ̂ stays NaN.

The fused profile is then high-passed in chainage (causal 2nd-order
Butterworth, default cut-off wavelength 1000 m, outside every scored band)
so that the published profile stays near zero mean.
"""
from __future__ import annotations

import numpy as np


def fusion_weights(sigma_r_m: np.ndarray) -> np.ndarray:
    """1/σ² per wheel; equal weights when a method has no posterior (σ not finite)."""
    return 1.0 / sigma_r_m ** 2 if np.all(np.isfinite(sigma_r_m)) else np.ones(sigma_r_m.size)


def fuse_rail(r_m: np.ndarray, measured: np.ndarray, sigma_r_m: np.ndarray, weights: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray]:
    """(fused roughness, its σ), both (n,), from n×k wheel estimates of one rail.

    ``measured`` (n×k bool) says which wheels vote at each point, ``sigma_r_m`` (k,)
    each wheel's posterior σ (m), ``weights`` (k,) its fusion weight (``fusion_weights``).
    """
    vw = measured * weights[None, :]                          # w_j = m_j / σ_j²
    vw[vw.sum(axis=1) == 0] = weights                         # no wheel measured: all vote
    fused = (r_m * vw).sum(axis=1) / vw.sum(axis=1)           # r̂ = Σ w_j r_j / Σ w_j
    prec = (measured / sigma_r_m[None, :] ** 2).sum(axis=1)   # Σ m_j / σ_j²
    sigma = 1.0 / np.sqrt(np.where(prec > 0, prec, (1.0 / sigma_r_m ** 2).sum()))   # σ̂
    return fused, sigma


class DriftHighpass:
    """The causal drift high-pass of both rails, its state carried across calls."""

    def __init__(self, dx_m: float, cutoff_wavelength_m: float, order: int = 2):
        self.sos = None
        if cutoff_wavelength_m > 0:
            from scipy import signal
            self.sos = signal.butter(order, 1.0 / cutoff_wavelength_m, btype="highpass", fs=1.0 / dx_m,
                                     output="sos")
        self._zi = None

    def apply(self, left_m: np.ndarray, right_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.sos is None:
            return left_m, right_m
        from scipy import signal
        z = np.column_stack([left_m, right_m])
        if self._zi is None:                                  # start in steady state at the first value
            self._zi = signal.sosfilt_zi(self.sos)[:, :, None] * z[0][None, None, :]
        z, self._zi = signal.sosfilt(self.sos, z, axis=0, zi=self._zi)
        return z[:, 0], z[:, 1]
