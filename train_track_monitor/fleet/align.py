"""Alignment of a run to the line's reference: piecewise cross-correlation → offset and scale.

A run's chainage comes from its odometry, which is off by metres (an offset
at the start, a wheel-diameter scale error that grows along the run). The
rail profile itself is the fingerprint: windows of the run's profile are
cross-correlated with the reference profile (both rails together), each
window's best lag gives one point (chainage in the run, chainage on the
line), and a straight-line fit through the points gives

    aligned chainage = offset_m + scale × odometry chainage.

Two passes: a coarse one in the D1 band (3–25 m) with a wide search
(±``search_m``), then a fine one in 1–25 m around the coarse fit with
sub-sample (parabolic) peak interpolation. Windows whose normalised
correlation is weak are dropped, and so are outliers of the fit.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal

from ..detection.filters import bandpass

COARSE_BAND_M = (3.0, 25.0)
FINE_BAND_M = (1.0, 25.0)


class AlignError(ValueError):
    """The run's profile does not match the reference (another line, or too little overlap)."""


@dataclass(frozen=True)
class AlignConfig:
    window_m: float = 100.0          # correlation window
    hop_m: float = 50.0              # window spacing
    search_m: float = 60.0           # coarse search, ± (odometry offset + scale error × run length)
    fine_search_m: float = 1.0       # fine search around the coarse fit, ±
    min_corr_coarse: float = 0.5     # normalised correlation a window needs (coarse, fine)
    min_corr_fine: float = 0.7
    min_windows: int = 3
    outlier_m: float = 0.25          # fine-pass windows further from the fit are dropped


@dataclass(frozen=True)
class Reference:
    """The line's reference profile on a uniform grid, band-passed once for both passes."""

    run_id: str
    x0_m: float
    dx_m: float
    left_m: np.ndarray
    right_m: np.ndarray
    coarse: tuple[np.ndarray, np.ndarray]
    fine: tuple[np.ndarray, np.ndarray]

    @classmethod
    def from_profile(cls, run_id: str, x_m: np.ndarray, left_m: np.ndarray, right_m: np.ndarray,
                     dx_m: float) -> "Reference":
        g, (left, right), _ = line_grid_profile(np.asarray(x_m, float), [left_m, right_m], dx_m)
        return cls(run_id, float(g[0]), dx_m, left, right,
                   (bandpass(left, dx_m, COARSE_BAND_M), bandpass(right, dx_m, COARSE_BAND_M)),
                   (bandpass(left, dx_m, FINE_BAND_M), bandpass(right, dx_m, FINE_BAND_M)))

    @property
    def x_end_m(self) -> float:
        return self.x0_m + (self.left_m.size - 1) * self.dx_m


@dataclass(frozen=True)
class Alignment:
    offset_m: float
    scale: float
    residual_m: float                # RMS of the fine windows about the fit
    windows: int                     # fine windows used
    points: np.ndarray               # (k, 2): window centre in the run, on the line


def align_profile(x_m: np.ndarray, left_m: np.ndarray, right_m: np.ndarray, ref: Reference,
                  cfg: AlignConfig = AlignConfig()) -> Alignment:
    """The run's (offset, scale) against the reference; raises AlignError when it does not match."""
    dx = ref.dx_m
    g, (left, right), _ = line_grid_profile(np.asarray(x_m, float), [left_m, right_m], dx)
    run_coarse = (bandpass(left, dx, COARSE_BAND_M), bandpass(right, dx, COARSE_BAND_M))
    run_fine = (bandpass(left, dx, FINE_BAND_M), bandpass(right, dx, FINE_BAND_M))
    pts = _windows(g, run_coarse, ref, ref.coarse, 0.0, 1.0, cfg.search_m, cfg, cfg.min_corr_coarse)
    if len(pts) < min(cfg.min_windows, 2):
        raise AlignError(f"alignment: {len(pts)} of the run's windows match the line's reference "
                         f"(run {g[0]:.0f}-{g[-1]:.0f} m, reference {ref.x0_m:.0f}-{ref.x_end_m:.0f} m)")
    a, b = _fit(pts, robust_m=2.0)
    for _ in range(2):                                  # fine pass, then once more about its own fit
        pts = _windows(g, run_fine, ref, ref.fine, a, b, cfg.fine_search_m, cfg, cfg.min_corr_fine)
        if len(pts) < 2:
            raise AlignError(f"alignment: only {len(pts)} windows correlate in the fine pass")
        a, b = _fit(pts, robust_m=cfg.outlier_m)
    res = pts[:, 1] - (a + b * pts[:, 0])
    keep = np.abs(res) <= cfg.outlier_m
    return Alignment(float(a), float(b), float(np.sqrt(np.mean(res[keep] ** 2))), int(keep.sum()), pts)


def _fit(pts: np.ndarray, robust_m: float) -> tuple[float, float]:
    """Least squares line x_line = a + b·x_run, dropping points beyond ``robust_m`` (iterated); a
    single point, or points spanning < 100 m, fit an offset only."""
    keep = np.ones(len(pts), bool)
    a, b = 0.0, 1.0
    for _ in range(4):
        p = pts[keep]
        if len(p) >= 2 and np.ptp(p[:, 0]) >= 100.0:
            b, a = np.polyfit(p[:, 0], p[:, 1], 1)
        else:
            b, a = 1.0, float(np.median(p[:, 1] - p[:, 0]))
        res = np.abs(pts[:, 1] - (a + b * pts[:, 0]))
        new = res <= max(robust_m, 3.0 * 1.4826 * np.median(res[keep]))
        if new.sum() < 1 or np.array_equal(new, keep):
            break
        keep = new
    return float(a), float(b)


def _windows(g: np.ndarray, run: tuple[np.ndarray, np.ndarray], ref: Reference,
             ref_z: tuple[np.ndarray, np.ndarray], a: float, b: float, search_m: float, cfg: AlignConfig,
             min_corr: float) -> np.ndarray:
    """(run centre, line position) of every window whose correlation peak passes ``min_corr``.

    Each window of the run is resampled onto the line grid at its predicted position a + b·x, so
    a scale error does not stretch it against the reference; the best lag corrects the prediction.
    """
    dx = ref.dx_m
    half = cfg.window_m / 2
    n_lag = int(round(search_m / dx))
    out = []
    centres = np.arange(g[0] + half, g[-1] - half + 1e-9, cfg.hop_m)
    for c in centres:
        pc = a + b * c                                    # predicted line position of the centre
        k0 = int(round((pc - half - ref.x0_m) / dx))      # reference index of the window start
        n = int(round(cfg.window_m / dx))
        if k0 - n_lag < 0 or k0 + n + n_lag > ref.left_m.size:
            continue
        xl = ref.x0_m + (k0 + np.arange(n)) * dx          # line grid points of the window
        xr = (xl - a) / b                                 # where they are in the run
        if xr[0] < g[0] or xr[-1] > g[-1]:
            continue
        ncc = np.zeros(2 * n_lag + 1)
        e_run = 0.0
        e_ref = np.zeros(2 * n_lag + 1)
        for zr, zf in zip(run, ref_z):
            w = np.interp(xr, g, zr)
            w = w - w.mean()
            seg = zf[k0 - n_lag:k0 + n + n_lag]
            ncc += signal.correlate(seg, w, mode="valid", method="fft")
            e_run += float(w @ w)
            cs = np.concatenate([[0.0], np.cumsum(seg ** 2)])
            e_ref += cs[n:] - cs[:-n]
        ncc /= np.sqrt(e_run * np.maximum(e_ref, 1e-300))
        j = int(np.argmax(ncc))
        if ncc[j] < min_corr or j == 0 or j == ncc.size - 1:
            continue
        y0, y1, y2 = ncc[j - 1], ncc[j], ncc[j + 1]
        frac = 0.5 * (y0 - y2) / (y0 - 2 * y1 + y2) if (y0 - 2 * y1 + y2) < 0 else 0.0
        lag_m = (j - n_lag + frac) * dx                   # the run's content sits this far along the line
        out.append((c, pc + lag_m))
    return np.array(out).reshape(-1, 2)


def line_grid_profile(x_m: np.ndarray, values: list[np.ndarray], dx_m: float
                      ) -> tuple[np.ndarray, list[np.ndarray], np.ndarray]:
    """Resample profiles given at (non-uniform, increasing) chainages onto the line's grid k·dx;
    grid points inside a hole of the profile (a step > 1.5 median steps) are marked invalid."""
    step = float(np.median(np.diff(x_m)))
    g = np.arange(np.ceil(x_m[0] / dx_m), np.floor(x_m[-1] / dx_m) + 1) * dx_m
    i = np.clip(np.searchsorted(x_m, g), 1, x_m.size - 1)
    valid = (x_m[i] - x_m[i - 1]) <= 1.5 * step
    return g, [np.interp(g, x_m, v) for v in values], valid
