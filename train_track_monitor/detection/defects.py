"""Isolated defects (welds, dipped joints, squats) on each rail's fused profile, streaming.

Method: a matched-filter bank. The profile z(x) (m, on the estimator's grid
dx) is band-passed (zero-phase 4th-order Butterworth in wavelength,
0.2–3 m by default) and pre-whitened by its second difference (the
background spectrum falls as Ω⁻⁴, so its curvature is about white); so is
every template of the bank:

- cosine dips of unit depth, h(u) = −½(1 − cos 2πu/λ), λ = 0.3 … 1.5 m (welds,
  vehicle.md), and 0.02 … 0.08 m (squats) where the grid resolves them;
- V dips of unit depth over a length L = 0.3 … 1.5 m (dipped joints).

For each template g the correlation c(x) = Σ z_bp(x+u) g(u) gives the
least-squares depth â = c/‖g‖² of that shape centred at x, and its score
|c| / σ_c, with σ_c = 1.4826·MAD(c) over the analysis window: a robust
noise level of that filter's own output, so coloured background roughness
and estimator noise are both accounted for. A defect is a local maximum of
the best score over the bank, above ``threshold``, the largest within
±``separation_m``. Its chainage is refined by a parabola through the score
peak; its kind is that of the best template (``weld`` for a cosine of
λ ≥ 0.15 m, ``squat`` below, ``dipped_joint`` for a V), ``unknown`` when the
best template explains less than ``min_fit`` of the local signal energy
(reported only above ``unknown_factor`` × the threshold);
its length is the template's, refined; its amplitude (mm, positive = dip,
negative = raised) the least-squares depth after whitening by an AR(16)
model of the window's own background (Yule–Walker), which the simulated
rails (no roughness below 1 m) leave far from Ω⁻⁴; its level WARN, or ERROR at |amplitude| ≥ ``alarm_mm``.

Streaming: analysis windows of ``window_m`` end on a fixed chainage grid
(every ``hop_m``); a window's final region is its last hop short of the
edge margin, so every chainage is judged by exactly one window, whatever
the chunking of the input, and a defect is out ``margin_m`` + one hop after
the profile passes it. ``finish`` judges the rest but the last ``margin_m``;
the first ``margin_m`` of a run is not judged either (filter edges).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import linalg

from .filters import ZeroPhase


@dataclass
class DetectorConfig:
    band_m: tuple[float, float] = (0.2, 3.0)          # analysis band, wavelengths (m)
    weld_lengths_m: tuple[float, ...] = (0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 1.0, 1.2, 1.5)
    joint_lengths_m: tuple[float, ...] = (0.3, 0.5, 0.8, 1.2, 1.5)
    squat_lengths_m: tuple[float, ...] = (0.02, 0.03, 0.04, 0.06, 0.08)
    threshold: float = 6.0                            # score (robust σ of the filter output)
    min_amplitude_mm: float = 0.1                     # smaller estimated depths are not reported
    alarm_mm: float = 0.5                             # ERROR at or above this depth
    separation_m: float = 1.0                         # one defect per ±separation
    min_fit: float = 0.5                              # fraction of local energy the template explains
    unknown_factor: float = 1.5                       # "unknown" shapes need this × threshold
    ar_order: int = 16                                # AR whitening of the depth estimate
    window_m: float = 50.0
    hop_m: float = 20.0
    margin_m: float = 8.0


@dataclass
class _Template:
    kind: str
    length_m: float
    g: np.ndarray          # band-passed unit-depth template (odd length, centred)
    energy: float          # ‖g‖²


def _shape(kind: str, length_m: float, dx: float) -> np.ndarray:
    half = int(np.ceil(length_m / (2 * dx)))
    u = np.arange(-half, half + 1) * dx + length_m / 2
    inside = (u >= 0) & (u <= length_m)
    if kind == "dipped_joint":
        h = 1 - np.abs(2 * u / length_m - 1)
    else:
        h = 0.5 * (1 - np.cos(2 * np.pi * u / length_m))
    return -np.where(inside, h, 0.0)


class DefectDetector:
    """Feed ``add(x, left, right)`` with consecutive profile points; read final defects."""

    def __init__(self, dx_m: float, config: DetectorConfig | None = None):
        self.cfg = c = config or DetectorConfig()
        self.dx = dx_m
        nyq = 0.5 / dx_m
        lo, hi = 1.0 / c.band_m[1], 1.0 / c.band_m[0]
        if lo >= nyq:
            raise ValueError(f"the detection band {c.band_m} m needs a grid finer than {dx_m} m")
        # squats need λ ≥ 4 dx and a band reaching them
        self.squat_lengths = [L for L in c.squat_lengths_m if L >= 4 * dx_m]
        if self.squat_lengths:
            hi = max(hi, 1.0 / (0.5 * min(self.squat_lengths)))
        from scipy import signal               # scipy.signal only when a detector is made (start-up)
        self.sos = signal.butter(4, [lo / nyq, min(hi, 0.9 * nyq) / nyq], btype="bandpass", output="sos")
        self._filtfilt = ZeroPhase(self.sos)
        self.templates: list[_Template] = []
        self._bank_spec: dict[int, np.ndarray] = {}
        self._cache: dict[tuple[str, float], _Template] = {}
        for kind, lengths in (("weld", c.weld_lengths_m), ("dipped_joint", c.joint_lengths_m),
                              ("squat", self.squat_lengths)):
            for L in lengths:
                if L < 4 * dx_m:
                    continue
                self.templates.append(self._template(kind, L))
        self._x0: float | None = None                 # chainage of buffer index 0
        self._buf = {"left": np.zeros(0), "right": np.zeros(0)}
        self._next_end: float | None = None           # end of the next analysis window
        self._judged_to: float | None = None          # chainage judged so far
        self.defects: list[dict] = []

    def _bandpass(self, z: np.ndarray, w: np.ndarray | None = None, prefiltered: bool = False) -> np.ndarray:
        """Band-pass (unless ``prefiltered``), then pre-whiten: by default by the second
        difference (curvature, 1/m) — the background roughness falls as Ω⁻⁴
        (vehicle.md), so its curvature is nearly white and the matched filter is
        close to the optimal detector — or by the FIR ``w``."""
        zb = z if prefiltered else self._filtfilt(z)
        if w is None:
            return np.convolve(zb, [1.0, -2.0, 1.0], mode="same") / self.dx ** 2
        return np.convolve(zb, w, mode="same")

    def _ar_whitener(self, zb: np.ndarray) -> np.ndarray:
        """Whitening FIR of this window's band-passed profile ``zb``: AR(p) by Yule–Walker
        (``scipy.linalg.solve_toeplitz``), for the depth estimate (see ``_refine``)."""
        p = self.cfg.ar_order
        r = np.array([zb[: zb.size - k] @ zb[k:] for k in range(p + 1)]) / zb.size
        if not r[0] > 0:
            return np.array([1.0])
        return np.r_[1.0, -linalg.solve_toeplitz(r[:p], r[1:p + 1])]

    def _correlate_bank(self, zb: np.ndarray) -> np.ndarray:
        """Correlation of zb with every template (rows), 'same' alignment: one forward
        FFT of zb, the templates' spectra cached per FFT length."""
        glen = max(t.g.size for t in self.templates)
        nfft = int(2 ** np.ceil(np.log2(zb.size + glen)))
        spec = self._bank_spec.get(nfft)
        if spec is None:
            # correlation = convolution with the reversed template
            spec = np.array([np.fft.rfft(t.g[::-1], nfft) for t in self.templates])
            self._bank_spec[nfft] = spec
        full = np.fft.irfft(np.fft.rfft(zb, nfft)[None, :] * spec, nfft, axis=1)
        out = np.empty((len(self.templates), zb.size))
        for k, t in enumerate(self.templates):
            h = t.g.size // 2
            out[k] = full[k, h:h + zb.size]
        return out

    # ---------------------------------------------------------------- input
    def add(self, x_m: np.ndarray, left_m: np.ndarray, right_m: np.ndarray) -> list[dict]:
        """Consecutive grid points (x increasing by dx). Returns defects that became final."""
        if x_m.size == 0:
            return []
        if self._x0 is None:
            self._x0 = float(x_m[0])
            c = self.cfg
            self._judged_to = self._x0 + c.margin_m
            self._next_end = (np.floor((self._x0 + c.window_m) / c.hop_m) + 1) * c.hop_m
        for rail, z in (("left", left_m), ("right", right_m)):
            self._buf[rail] = np.concatenate([self._buf[rail], np.asarray(z, float)])
        out: list[dict] = []
        while self._x_end() >= self._next_end:
            out += self._analyse(self._next_end, final=False)
            self._next_end += self.cfg.hop_m
        return out

    def finish(self) -> list[dict]:
        """End of data: judge what is left (to the last point)."""
        if self._x0 is None or self._buf["left"].size < 3:
            return []
        return self._analyse(self._x_end(), final=True)

    def _x_end(self) -> float:
        return self._x0 + (self._buf["left"].size - 1) * self.dx if self._x0 is not None else -np.inf

    # ------------------------------------------------------------- analysis
    def _analyse(self, end_m: float, final: bool) -> list[dict]:
        c = self.cfg
        dx = self.dx
        i_end = int(round((end_m - self._x0) / dx)) + 1
        i_start = max(0, i_end - int(round(c.window_m / dx)))
        lo = self._judged_to
        hi = end_m - c.margin_m       # the filter's edge: the last margin is never judged
        found = []
        if hi > lo and i_end - i_start > 3 * max(t.g.size for t in self.templates):
            x = self._x0 + np.arange(i_start, i_end) * dx
            for rail in ("left", "right"):
                found += self._detect(rail, x, self._buf[rail][i_start:i_end], lo, hi)
        self._judged_to = max(lo, hi)
        # drop what no later window needs
        keep_from = max(0, i_end - int(round(c.window_m / dx)) + int(round(c.hop_m / dx)))
        if not final and keep_from > 0:
            for rail in self._buf:
                self._buf[rail] = self._buf[rail][keep_from:]
            self._x0 += keep_from * dx
        found.sort(key=lambda d: d["chainage_m"])
        self.defects += found
        return found

    def _template(self, kind: str, length_m: float, w: np.ndarray | None = None) -> _Template:
        """The band-passed, whitened unit-depth template (curvature-whitened ones cached)."""
        key = (kind, round(length_m, 6))
        if w is None and key in self._cache:
            return self._cache[key]
        t = self._make_template(kind, length_m, w)
        if w is None:
            self._cache[key] = t
        return t

    def _make_template(self, kind: str, length_m: float, w: np.ndarray | None) -> _Template:
        c = self.cfg
        h = _shape(kind, length_m, self.dx)
        pad = int(4 * c.band_m[1] / self.dx)
        g = self._bandpass(np.r_[np.zeros(pad), h, np.zeros(pad)], w)
        g = g[pad - int(length_m / self.dx): pad + h.size + int(length_m / self.dx)]
        if g.size % 2 == 0:
            g = g[:-1]
        return _Template(kind, length_m, g, float(g @ g))

    def _project(self, zb: np.ndarray, t: _Template, i: int) -> tuple[float, float]:
        """(explained energy c²/E, depth c/E) of template t centred at sample i."""
        cc = _corr_at(zb, t.g, i)
        return cc * cc / t.energy, cc / t.energy

    def _refine(self, zb: np.ndarray, j: int, i: int, zw: np.ndarray, w: np.ndarray
                ) -> tuple[_Template, int, float]:
        """Length on a 5× finer grid between the bank's neighbours and centre within ±2
        samples, the pair explaining most energy of the curvature-whitened window ``zb``;
        then the depth (m) by least squares on the AR-whitened window ``zw`` (the
        background's own spectrum, so the rail's 1–3 m roughness biases it least).
        Returns (template, centre index, depth)."""
        t0 = self.templates[j]
        same = sorted(t.length_m for t in self.templates if t.kind == t0.kind)
        k = same.index(t0.length_m)
        lo, hi = same[max(0, k - 1)], same[min(len(same) - 1, k + 1)]
        best = (self._project(zb, t0, i)[0], t0, i)
        for L in np.linspace(lo, hi, 11):
            t = t0 if np.isclose(L, t0.length_m) else self._template(t0.kind, float(L))
            for ii in range(max(0, i - 2), min(zb.size, i + 3)):
                e = self._project(zb, t, ii)[0]
                if e > best[0]:
                    best = (e, t, ii)
        _, t, ii = best
        return t, ii, self._project(zw, self._template(t.kind, t.length_m, w), ii)[1]

    def _detect(self, rail: str, x: np.ndarray, z: np.ndarray, lo: float, hi: float) -> list[dict]:
        c = self.cfg
        zb0 = self._filtfilt(z)
        zb = self._bandpass(zb0, prefiltered=True)
        corr = self._correlate_bank(zb)
        energy = np.array([t.energy for t in self.templates])[:, None]
        sub = corr[:, ::3]                         # the robust level from every third sample: as good, 3x cheaper
        mad = np.median(np.abs(sub - np.median(sub, axis=1, keepdims=True)), axis=1, keepdims=True)
        S = np.abs(corr) / np.where(mad > 0, 1.4826 * mad, np.inf)
        P = corr ** 2 / energy                     # energy the scaled template explains
        s = S.max(axis=0)
        sep = max(1, int(round(c.separation_m / self.dx)))
        local_max = s == _running_max(s, sep)
        cand = np.flatnonzero(local_max & (s >= c.threshold) & (x >= lo) & (x < hi))
        out = []
        if cand.size:
            w_ar = self._ar_whitener(zb0)
            zw = self._bandpass(zb0, w_ar, prefiltered=True)
        for i0 in cand:
            # the shape: the template explaining most energy near the peak (GLRT for an
            # unknown depth), among those that detect it; its own peak gives the centre
            w = slice(max(0, i0 - sep // 2), min(x.size, i0 + sep // 2 + 1))
            ok = S[:, i0] >= 0.5 * c.threshold
            Pw = np.where(ok[:, None], P[:, w], -np.inf)
            j, di = np.unravel_index(int(np.argmax(Pw)), Pw.shape)
            i = w.start + int(di)
            t, i, beta = self._refine(zb, j, i, zw, w_ar)
            a_mm = beta * 1e3                               # the template is a unit dip: depth > 0
            if abs(a_mm) < c.min_amplitude_mm:
                continue
            # sub-grid centre: a parabola through the score peak
            xi = x[i]
            if 0 < i < x.size - 1:
                y0, y1, y2 = (self._project(zb, t, k)[0] for k in (i - 1, i, i + 1))
                den = y0 - 2 * y1 + y2
                if den < 0:
                    xi += 0.5 * (y0 - y2) / den * self.dx
            # fit: the share of the local band-passed energy the scaled template explains
            h = t.g.size // 2
            a0, a1 = max(0, i - h), min(x.size, i + h + 1)
            seg, gg = zb[a0:a1], t.g[h - (i - a0): h + (a1 - i)]
            fit = float(beta ** 2 * (gg @ gg) / max(seg @ seg, 1e-300))
            kind = t.kind if fit >= c.min_fit else "unknown"
            if kind == "unknown" and s[i0] < c.unknown_factor * c.threshold:
                continue                                   # no shape fits: it must stand out more
            if any(d["rail"] == rail and abs(d["chainage_m"] - xi) < c.separation_m
                   for d in self.defects[-20:] + out):
                continue                                   # reported by the neighbour window already
            out.append({"chainage_m": float(xi), "rail": rail, "kind": kind, "amplitude_mm": a_mm,
                        "length_m": float(t.length_m), "score": float(s[i0]), "fit": fit,
                        "level": "ERROR" if abs(a_mm) >= c.alarm_mm else "WARN"})
        return out


def _corr_at(zb: np.ndarray, g: np.ndarray, i: int) -> float:
    """Σ zb(i + u) g(u), g centred (odd length), zero outside zb."""
    h = g.size // 2
    a0, a1 = max(0, i - h), min(zb.size, i + h + 1)
    return float(zb[a0:a1] @ g[h - (i - a0): h + (a1 - i)])


def _running_max(s: np.ndarray, half: int) -> np.ndarray:
    """max of s over [i − half, i + half] (scipy's maximum filter)."""
    from scipy.ndimage import maximum_filter1d
    return maximum_filter1d(s, size=2 * half + 1, mode="nearest")
