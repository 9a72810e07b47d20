"""How an estimate is scored (evaluation.md): one function for tests, bench, estimate, report.

Profile accuracy per rail: truth interpolated onto the estimate's chainage
grid, the first and last 50 m dropped, both band-passed with the same
zero-phase 4th-order Butterworth in wavelength, then per band the Pearson
correlation, the normalised RMS error and the PSD ratio (dB) in one-third
octave wavelength bands (Welch, the same segments for both).
Defects: evaluation/defect_scoring.py (kind, location and depth must all match).
"""
from __future__ import annotations

import numpy as np
from scipy import signal

from ..detection.filters import BANDS_M, bandpass

EDGE_M = 50.0


def third_octave_psd(z: np.ndarray, dx_m: float, band_m: tuple[float, float], nperseg: int | None = None
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Welch PSD averaged in one-third-octave wavelength bands inside ``band_m``.

    Returns (centre wavelengths m, PSD m²/(rad/m)). Bands are base-2 third
    octaves centred at 2^(k/3) m.
    """
    if nperseg is None:
        nperseg = min(z.size, int(2 ** np.ceil(np.log2(4 * band_m[1] / dx_m))))
    f, p = signal.welch(z, fs=1.0 / dx_m, nperseg=min(nperseg, z.size))
    return third_octave_bands(f, p, band_m)


def third_octave_bands(f: np.ndarray, p: np.ndarray, band_m: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """A one-sided PSD (cycles/m, m²/(cycles/m)) averaged in the third-octave bands of ``third_octave_psd``."""
    omega, s_omega = 2 * np.pi * f, p / (2 * np.pi)
    ks = np.arange(np.ceil(3 * np.log2(band_m[0])), np.floor(3 * np.log2(band_m[1])) + 1)
    centres, vals = [], []
    for k in ks:
        lam_c = 2 ** (k / 3)
        lo, hi = 2 * np.pi / (lam_c * 2 ** (1 / 6)), 2 * np.pi / (lam_c / 2 ** (1 / 6))
        sel = (omega >= lo) & (omega < hi)
        if sel.any():
            centres.append(lam_c)
            vals.append(s_omega[sel].mean())
    return np.array(centres), np.array(vals)


def score_profile(x_m: np.ndarray, est_m: np.ndarray, truth_x_m: np.ndarray, truth_m: np.ndarray,
                  bands: dict[str, tuple[float, float]] = BANDS_M, edge_m: float = EDGE_M) -> dict:
    """Scores of one rail's estimate (x on a uniform grid) against the truth.

    A profile with holes (the estimator restarts after a data gap) is scored
    piece by piece: each contiguous piece loses ``edge_m`` at both ends (the
    filter's start-up), is band-passed on its own, and the pieces' band-passed
    samples are pooled for the metrics.
    """
    x_m = np.asarray(x_m, float)
    est_m = np.asarray(est_m, float)
    dx = float(np.median(np.diff(x_m)))
    cuts = np.flatnonzero(np.diff(x_m) > 1.5 * dx) + 1
    pieces = []
    for a, b in zip(np.r_[0, cuts], np.r_[cuts, x_m.size]):
        xs, es = x_m[a:b], est_m[a:b]
        keep = (xs >= xs[0] + edge_m) & (xs <= xs[-1] - edge_m) & np.isfinite(es)
        if keep.sum() >= 64:
            pieces.append((xs[keep], es[keep]))
    if not pieces:
        raise ValueError(f"too short to score: no stretch of 64 points after dropping {edge_m} m at each end")
    out: dict = {"length_m": float(sum(p[0][-1] - p[0][0] for p in pieces)), "dx_m": dx, "pieces": len(pieces)}
    for name, band in bands.items():
        eb, tb = [], []
        for xs, es in pieces:
            ts = np.interp(xs, truth_x_m, truth_m)
            eb.append(bandpass(es - es.mean(), dx, band))
            tb.append(bandpass(ts - ts.mean(), dx, band))
        eb, tb = np.concatenate(eb), np.concatenate(tb)
        lam, pe = third_octave_psd(eb, dx, band)
        _, pt = third_octave_psd(tb, dx, band)
        out[name] = {
            "corr": float(np.corrcoef(eb, tb)[0, 1]),
            "nrmse": float(np.sqrt(np.mean((eb - tb) ** 2)) / np.sqrt(np.mean(tb ** 2))),
            "rms_true_mm": float(1e3 * np.sqrt(np.mean(tb ** 2))),
            "psd_ratio_db": {f"{lc:.3g}": float(10 * np.log10(a / b)) for lc, a, b in zip(lam, pe, pt)},
        }
    return out
