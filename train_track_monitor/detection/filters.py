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
        from scipy import signal               # scipy.signal only when a filter is made (start-up)
        self._sosfilt = signal.sosfilt
        self.sos = sos
        self.zi = signal.sosfilt_zi(sos)
        self.padlen = 3 * (2 * len(sos) + 1 - min(int((sos[:, 2] == 0).sum()), int((sos[:, 5] == 0).sum())))

    def __call__(self, z: np.ndarray) -> np.ndarray:
        pad = min(z.size - 1, self.padlen)
        ext = np.concatenate([2 * z[0] - z[pad:0:-1], z, 2 * z[-1] - z[-2:-pad - 2:-1]]) if pad > 0 else z
        y, _ = self._sosfilt(self.sos, ext, zi=self.zi * ext[0])
        y, _ = self._sosfilt(self.sos, y[::-1], zi=self.zi * y[-1])
        y = y[::-1]
        return y[pad:y.size - pad] if pad > 0 else y


@lru_cache(maxsize=32)
def band_filter(dx_m: float, band_m: tuple[float, float], order: int = 4) -> ZeroPhase:
    """The zero-phase Butterworth band-pass between two wavelengths (m) on a dx grid."""
    nyq = 0.5 / dx_m                                       # cycles/m
    lo, hi = 1.0 / band_m[1], 1.0 / band_m[0]
    if hi >= nyq:
        raise ValueError(f"band {band_m} m needs a grid finer than {dx_m} m")
    from scipy import signal
    return ZeroPhase(signal.butter(order, [lo / nyq, hi / nyq], btype="bandpass", output="sos"))


def bandpass(z: np.ndarray, dx_m: float, band_m: tuple[float, float], order: int = 4) -> np.ndarray:
    """Zero-phase Butterworth band-pass between two wavelengths (m) of a profile on a dx grid."""
    return band_filter(float(dx_m), (float(band_m[0]), float(band_m[1])), order)(np.asarray(z, dtype=float))
