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


def wheel_sum(a: np.ndarray) -> np.ndarray:
    """Σ over the last axis (a rail's few wheels) in its order, ((a₀ + a₁) + a₂) + …, as numpy's sum
    adds such a short axis, in k − 1 additions of whole columns: numpy's reduction of a short last axis
    runs a loop per row (16 µs for 1000 rows of 4 here, the additions 4 µs); below ~150 rows numpy's
    own loop is the cheaper (the same sums)."""
    if a.size < 150 * a.shape[-1]:
        return a.sum(axis=-1)
    if a.shape[-1] == 1:
        return a[..., 0].copy()
    out = a[..., 0] + a[..., 1]
    for j in range(2, a.shape[-1]):
        out += a[..., j]
    return out


def vote_weights(measured: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Each point's weights (n×k) of the wheels that vote there (``fuse_rail``); a stack of rails
    at once: measured n×R×k, weights R×k."""
    vw = measured * weights                                   # w_j = m_j / σ_j²
    none = wheel_sum(vw) == 0
    if none.any():                                            # no wheel measured: all vote
        vw[none] = np.broadcast_to(weights, vw.shape)[none]
    return vw


def fuse_rail(r_m: np.ndarray, measured: np.ndarray, sigma_r_m: np.ndarray, weights: np.ndarray,
              vw: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(fused roughness, its σ), both (n,), from n×k wheel estimates of one rail.

    ``measured`` (n×k bool) says which wheels vote at each point, ``sigma_r_m`` (k,)
    each wheel's posterior σ (m), ``weights`` (k,) its fusion weight (``fusion_weights``);
    ``vw``: ``vote_weights(measured, weights)`` when the caller has it already. A stack of
    rails at once: r_m, measured n×R×k, sigma_r_m, weights R×k; fused and σ n×R.
    """
    vw = vote_weights(measured, weights) if vw is None else vw
    fused = wheel_sum(r_m * vw) / wheel_sum(vw)               # r̂ = Σ w_j r_j / Σ w_j
    prec = wheel_sum(measured / sigma_r_m ** 2)               # Σ m_j / σ_j²
    sigma = 1.0 / np.sqrt(np.where(prec > 0, prec, (1.0 / sigma_r_m ** 2).sum(axis=-1)))   # σ̂
    return fused, sigma


class DriftHighpass:
    """The causal drift high-pass of both rails, its state carried across calls: scipy's
    compiled ``sosfilt`` kernel itself (detection/iir.kernel, bit for bit ``sosfilt`` however
    the points are split), on both rails in one call, without sosfilt's argument handling."""

    def __init__(self, dx_m: float, cutoff_wavelength_m: float, order: int = 2):
        self.sos = None
        if cutoff_wavelength_m > 0:
            from ..detection import iir as signal     # without importing scipy.signal (start-up)
            self.sos = np.ascontiguousarray(signal.butter(order, 1.0 / cutoff_wavelength_m, btype="highpass",
                                                          fs=1.0 / dx_m, output="sos"), dtype=float)
            self._kernel = signal.kernel()
            self._zi1 = signal.sosfilt_zi(self.sos)           # sections × 2: a unit step's steady state
        self._z = None                                        # rails × sections × 2 (the kernel's layout)

    def apply(self, left_m: np.ndarray, right_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.sos is None or not left_m.size:
            return left_m, right_m
        x = np.array([left_m, right_m], dtype=float)          # rails × points, filtered in place
        if self._z is None:                                   # start in steady state at the first value
            self._z = np.ascontiguousarray(self._zi1[None] * x[:, 0, None, None])
        self._kernel(self.sos, x, self._z)
        return x[0], x[1]
