"""Zero-phase band filters in wavelength, and the wavelength bands of docs/evaluation.md.

Shared by the streaming detector, the quality index and the scoring, so that
all three band-pass a profile the same way.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

BANDS_M: dict[str, tuple[float, float]] = {"D1": (3.0, 25.0), "short": (1.0, 3.0), "D2": (25.0, 70.0)}


class ZeroPhase:
    """``scipy.signal.sosfiltfilt`` (odd extension, its default pad length) with the
    filter's initial conditions computed once, not at every call: the streaming
    detector and quality index filter thousands of short windows."""

    def __init__(self, sos: np.ndarray):
        from . import iir                      # scipy.signal's kernel without importing it (start-up)
        # sosfilt's compiled loop without its wrapper, whose axis and array checks cost more than
        # filtering a detector window (iir.kernel: scipy's loop, or the public sosfilt in its place)
        self._kernel = iir.kernel()
        self.sos = np.ascontiguousarray(sos, dtype=float)
        self.zi = iir.sosfilt_zi(sos)
        self.padlen = 3 * (2 * len(sos) + 1 - min(int((sos[:, 2] == 0).sum()), int((sos[:, 5] == 0).sum())))

    def _pass(self, x: np.ndarray) -> np.ndarray:
        """One causal pass from rest at x's first value (rows: signals), a new array."""
        zi = self.zi[None, :, :] * x[:, :1, None]             # (signals, sections, 2)
        y = np.array(x, dtype=float, order="C")
        self._kernel(self.sos, y, np.ascontiguousarray(zi))      # in place
        return y

    def __call__(self, z: np.ndarray) -> np.ndarray:
        """Zero-phase filtered z (one profile, or rows of profiles of one length)."""
        z2 = np.atleast_2d(z)
        pad = min(z2.shape[-1] - 1, self.padlen)
        ext = (np.concatenate([2 * z2[:, :1] - z2[:, pad:0:-1], z2, 2 * z2[:, -1:] - z2[:, -2:-pad - 2:-1]], axis=1)
               if pad > 0 else z2)
        y = self._pass(self._pass(ext)[:, ::-1])[:, ::-1]
        y = y[:, pad:y.shape[-1] - pad] if pad > 0 else y
        return y if np.ndim(z) > 1 else y[0]


@lru_cache(maxsize=32)
def band_filter(dx_m: float, band_m: tuple[float, float], order: int = 4) -> ZeroPhase:
    """The zero-phase Butterworth band-pass between two wavelengths (m) on a dx grid."""
    nyq = 0.5 / dx_m                                       # cycles/m
    lo, hi = 1.0 / band_m[1], 1.0 / band_m[0]
    if hi >= nyq:
        raise ValueError(f"band {band_m} m needs a grid finer than {dx_m} m")
    from . import iir as signal
    return ZeroPhase(signal.butter(order, [lo / nyq, hi / nyq], btype="bandpass", output="sos"))


def bandpass(z: np.ndarray, dx_m: float, band_m: tuple[float, float], order: int = 4) -> np.ndarray:
    """Zero-phase Butterworth band-pass between two wavelengths (m) of a profile on a dx grid."""
    return band_filter(float(dx_m), (float(band_m[0]), float(band_m[1])), order)(np.asarray(z, dtype=float))


def median(a: np.ndarray) -> float:
    """``float(np.median(a))`` of a 1-D float array, to the last bit (numpy's partition, NaN
    when any is), without the import of numpy.ma its NaN check makes (8 ms a start; the
    chainage and the scoring take one each)."""
    n, h = a.size, a.size // 2
    p = np.partition(a, [h - 1, h, n - 1] if n % 2 == 0 else [h, n - 1])
    if np.isnan(p[-1]):
        return float("nan")
    return float(p[h]) if n % 2 else float((p[h - 1] + p[h]) / 2)
