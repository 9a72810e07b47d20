"""σ that means what it says: the uncertainty of the fused profile in the band it claims.

The DKF's posterior (≈ 5e-8 m) only says how well the filter knows its own
input given its own model; the real error of the profile in the scored band
(1–70 m) is 10–30 µm. Two terms that are measured, not assumed:

1. The disagreement of the wheels of a rail, once aligned. Each wheel's
   estimate r_j = r + e_j; with its rail's fused profile r̄ (the mean of the
   n wheels in the fusion), the band-passed deviations d_j = BP(r_j − r̄) give
   s² = Σ d_j² / (n − 1), and the fused profile's error from independent
   per-wheel errors (sensor noise, a wheel's own dynamics) is s² / n.
2. A model-error term: an error common to all wheels, which their spread
   cannot see (the estimate's sensitivity loss at long wavelengths, the
   vehicle model's transfer function slightly off), scales with the signal:
   σ_m² = Σ_b κ_b² · MS(BP_b(r̄)) over the sub-bands b = short (1–3 m),
   D1 (3–25 m), D2 (25–70 m), κ = ``model_rel`` = (1 %, 3 %, 5 %): the
   relative error of an acceleration-based estimate grows with the wavelength
   (sensitivity ∝ 1/λ²), and after a (re)start the D2 term is raised while
   the drift high-pass settles (× (1 + ``startup`` e^(−distance/``startup_m``))).
   On S2 (20 s, seed 1) the measured band errors are 0.5 %, 2.4–3.4 % and
   7–12 % of the band's RMS. κ and ``startup`` were fitted on S2, seeds 1–3
   (pooled coverage 0.93, 0.97, 0.93) and are checked on the other scenarios
   and seeds (bench/trust.py, test_trust.py).

    σ² = s² / n + σ_m² + ``floor_m``²

BP is a causal 2nd-order Butterworth band-pass (per wheel for the spread,
per sub-band for the signal) run as the points become final; the mean
squares MS are exponential averages along the chainage (the spread over
``window_m``, a sub-band over twice its longest wavelength). Causal, so the
node publishes σ with the profile, and the same as ``estimate``.

Coverage (what σ is for): |BP₀(estimate − truth)| ≤ 2σ, BP₀ the scoring's
zero-phase 1–70 m band-pass, for 90–99 % of the points.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal


@dataclass
class UncertaintyConfig:
    enabled: bool = True
    band_m: tuple[float, float] = (1.0, 70.0)   # the band σ claims (the scored bands' union)
    window_m: float = 10.0                     # averaging length of the spread's mean square
    # model error relative to the signal, per sub-band (short 1–3 m, D1 3–25 m, D2 25–70 m): it
    # grows with the wavelength, as an acceleration-based estimate's does (sensitivity ∝ 1/λ²)
    model_bands_m: tuple[tuple[float, float], ...] = ((1.0, 3.0), (3.0, 25.0), (25.0, 70.0))
    model_rel: tuple[float, ...] = (0.01, 0.03, 0.05)
    floor_m: float = 1e-7                      # below any real error
    # the drift high-pass settles after a (re)start: the long-wavelength term is larger there,
    # × (1 + startup · exp(−distance / startup_m)), startup_m ≈ the high-pass's length λ_c / 2π
    startup: float = 1.5
    startup_m: float = 160.0


class BandSigma:
    """Per rail: wheels' estimates (aligned) and their fusion weights in, σ of the fused profile out."""

    def __init__(self, dx_m: float, rail_cols: dict[str, list[int]], config: UncertaintyConfig | None = None):
        self.cfg = config or UncertaintyConfig()
        c = self.cfg
        fs = 1.0 / dx_m

        def bp(band):
            return signal.butter(2, [1.0 / band[1], 1.0 / band[0]], btype="bandpass", fs=fs, output="sos")
        self.sos = bp(c.band_m)
        self.sub = [bp(b) for b in c.model_bands_m]
        # mean squares: the spread over window_m, each sub-band's signal over twice its longest wavelength
        self.alpha = np.array([min(1.0, dx_m / c.window_m)] + [min(1.0, dx_m / (2 * b[1])) for b in c.model_bands_m])
        self.kappa2 = np.asarray(c.model_rel, float) ** 2
        self.rail_cols = rail_cols
        self.reset()

    def reset(self) -> None:
        self._zi: dict[str, np.ndarray] = {}
        self._zs: dict[str, list[np.ndarray]] = {}
        self._ms: dict[str, np.ndarray] = {}
        self._x0: dict[str, float] = {}

    def sigma(self, rail: str, r: np.ndarray, weights: np.ndarray, fused: np.ndarray, x_m: np.ndarray
              ) -> np.ndarray:
        """σ (m) at each point of a rail's block: r (points × wheels of the rail), the fusion's
        weights (0 for a wheel left out), the fused profile (before any high-pass)."""
        if not fused.size:
            return np.zeros(0)
        dev = r - fused[:, None]                             # deviations per wheel
        if rail not in self._zi:
            self._zi[rail] = signal.sosfilt_zi(self.sos)[:, :, None] * dev[0][None, None, :]
            self._zs[rail] = [signal.sosfilt_zi(s) * fused[0] for s in self.sub]
        db, self._zi[rail] = signal.sosfilt(self.sos, dev, axis=0, zi=self._zi[rail])
        use = weights > 0
        n = np.maximum(use.sum(axis=1), 1)
        spread = (db ** 2 * use).sum(axis=1) / np.maximum(n - 1, 1)             # s², per point
        cols = [spread / n]
        for k, sos in enumerate(self.sub):
            sb, self._zs[rail][k] = signal.sosfilt(sos, fused, zi=self._zs[rail][k])
            cols.append(sb ** 2)
        inst = np.column_stack(cols)
        # exponential means along the chainage, state carried from block to block
        ms = np.empty_like(inst)
        m0 = self._ms.get(rail, inst[0])
        for k, a in enumerate(self.alpha):
            ms[:, k], _ = signal.lfilter([a], [1.0, -(1.0 - a)], inst[:, k], zi=[(1.0 - a) * m0[k]])
        self._ms[rail] = ms[-1]
        c = self.cfg
        x0 = self._x0.setdefault(rail, float(x_m[0]))
        k2 = np.tile(self.kappa2, (x_m.size, 1))
        k2[:, -1] *= (1.0 + c.startup * np.exp(-(x_m - x0) / c.startup_m)) ** 2
        return np.sqrt(ms[:, 0] + (ms[:, 1:] * k2).sum(axis=1) + c.floor_m ** 2)


def defect_bounds(defects: list[dict], x_m: np.ndarray, sigma: dict[str, np.ndarray],
                  chainage_sigma_m, dx_m: float) -> list[dict]:
    """Each defect with ``depth_pm_mm`` and ``location_pm_m`` (≈ 95 %, 2σ) added.

    Depth: twice the profile's σ at the defect (its rail, interpolated) — the error a
    dip's depth carries. Location: twice the root sum of the chainage's own σ there
    (``chainage_sigma_m(x)``, from the odometry fusion: the last fix's and the speed's)
    and the detector's grid (dx/√12, a uniform rounding)."""
    out = []
    for d in defects:
        s = float(np.interp(d["chainage_m"], x_m, sigma[d["rail"]])) if x_m.size else float("nan")
        loc = float(np.hypot(chainage_sigma_m(d["chainage_m"]), dx_m / np.sqrt(12.0)))
        out.append({**d, "depth_pm_mm": 2e3 * s, "location_pm_m": 2.0 * loc})
    return out


def quality_bounds(segments: list[dict], model_rel_D1: float) -> list[dict]:
    """Each 200 m quality segment with ``left_sd_pm_mm`` / ``right_sd_pm_mm`` (≈ 95 %): the D1
    standard deviation carries the D1 band's relative error κ_D1 (uncertainty.py), twice that."""
    return [{**q, "left_sd_pm_mm": 2 * model_rel_D1 * q["left_sd_mm"],
             "right_sd_pm_mm": 2 * model_rel_D1 * q["right_sd_mm"]} for q in segments]
