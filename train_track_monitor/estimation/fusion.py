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


def vote_weights(measured: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Each point's weights (n×k) of the wheels that vote there (``fuse_rail``)."""
    vw = measured * weights[None, :]                          # w_j = m_j / σ_j²
    vw[vw.sum(axis=1) == 0] = weights                         # no wheel measured: all vote
    return vw


def fuse_rail(r_m: np.ndarray, measured: np.ndarray, sigma_r_m: np.ndarray, weights: np.ndarray,
              vw: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(fused roughness, its σ), both (n,), from n×k wheel estimates of one rail.

    ``measured`` (n×k bool) says which wheels vote at each point, ``sigma_r_m`` (k,)
    each wheel's posterior σ (m), ``weights`` (k,) its fusion weight (``fusion_weights``);
    ``vw``: ``vote_weights(measured, weights)`` when the caller has it already.
    """
    vw = vote_weights(measured, weights) if vw is None else vw
    fused = (r_m * vw).sum(axis=1) / vw.sum(axis=1)           # r̂ = Σ w_j r_j / Σ w_j
    prec = (measured / sigma_r_m[None, :] ** 2).sum(axis=1)   # Σ m_j / σ_j²
    sigma = 1.0 / np.sqrt(np.where(prec > 0, prec, (1.0 / sigma_r_m ** 2).sum()))   # σ̂
    return fused, sigma


class SosStream:
    """``scipy.signal.sosfilt`` along axis 0, cheap on the short blocks the node emits (≈ 10
    points a call, where sosfilt's own argument handling costs ≈ 60 µs). The state is
    sosfilt's ``zi``; blocks longer than ``max_n`` go to sosfilt itself.

    Short blocks (the drift high-pass: the published profile) run the transposed direct
    form II of sosfilt's kernel, the same operations in the same order on Python floats
    (≈ 10 µs), bit-identical to sosfilt however the input is split."""

    def __init__(self, sos: np.ndarray, max_n: int = 64):
        self.sos = np.asarray(sos, float)
        self._rows = self.sos.tolist()
        self.max_n = max_n

    def zi(self) -> np.ndarray:
        """The steady state for a unit step (``sosfilt_zi``), sections × 2."""
        from ..detection import iir as signal
        return signal.sosfilt_zi(self.sos)

    def __call__(self, x: np.ndarray, zi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(y, zf) as ``sosfilt(sos, x, axis=0, zi=zi)``: x (n,) or (n, k), zi (sections, 2) or (sections, 2, k)."""
        n = x.shape[0]
        if n == 0:
            return x.copy(), zi
        if n > self.max_n:
            from ..detection import iir as signal
            return signal.sosfilt(self.sos, x, axis=0, zi=zi)
        y, z = self.exact_columns(x.reshape(n, -1).T.tolist(), zi)
        return y.T.reshape(x.shape), z

    def exact_columns(self, cols: list[list[float]], zi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The exact kernel on columns given as lists: (y (columns × n), zf (as zi))."""
        z = zi.reshape(len(self._rows), 2, -1).tolist()
        for c, col in enumerate(cols):
            for s, (b0, b1, b2, _, a1, a2) in enumerate(self._rows):
                z0, z1 = z[s][0][c], z[s][1][c]
                for i, xc in enumerate(col):               # sosfilt's kernel, operation for operation
                    xn = b0 * xc + z0
                    z0 = b1 * xc - a1 * xn + z1
                    z1 = b2 * xc - a2 * xn
                    col[i] = xn
                z[s][0][c], z[s][1][c] = z0, z1
        return np.array(cols, dtype=float), np.array(z, dtype=float).reshape(zi.shape)


class DriftHighpass:
    """The causal drift high-pass of both rails, its state carried across calls."""

    def __init__(self, dx_m: float, cutoff_wavelength_m: float, order: int = 2):
        self.sos = None
        if cutoff_wavelength_m > 0:
            from ..detection import iir as signal     # without importing scipy.signal (start-up)
            self.sos = SosStream(signal.butter(order, 1.0 / cutoff_wavelength_m, btype="highpass", fs=1.0 / dx_m,
                                               output="sos"))
        self._zi = None

    def apply(self, left_m: np.ndarray, right_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.sos is None:
            return left_m, right_m
        if self._zi is None:                                  # start in steady state at the first value
            self._zi = self.sos.zi()[:, :, None] * np.array([left_m[0], right_m[0]])[None, None, :]
        if 0 < left_m.size <= self.sos.max_n:                 # (SosStream's exact kernel, without the stacking)
            y, self._zi = self.sos.exact_columns([left_m.tolist(), right_m.tolist()], self._zi)
            return y[0], y[1]
        z, self._zi = self.sos(np.column_stack([left_m, right_m]), self._zi)
        return z[:, 0], z[:, 1]
