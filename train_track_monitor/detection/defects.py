"""Isolated defects (welds, dipped joints, squats, anything else) on each rail's fused profile, streaming.

Method: a matched-filter bank with matching pursuit, each candidate's shape then
fitted by generalised least squares. The profile z(x) (m, on the estimator's grid
dx) is band-passed (zero-phase 4th-order Butterworth in wavelength, 0.3–15 m by
default for welds and dipped joints — below 0.3 m the estimate's gain falls, 0.94
at 0.25–0.4 m and 0.85 at 0.15–0.25 m at 150 km/h and 1 kHz, which read a joint's
kinks, and so its depth, 8 % shallow with 0.2 m —, its own band reaching down to the
grid's resolution for squats) and pre-whitened by its second difference (the
background spectrum falls as Ω⁻⁴, so its curvature is about white); so is
every template of the bank, each in the band that holds it:

- cosine dips of unit depth, h(u) = −½(1 − cos 2πu/λ): welds λ = 0.3 … 1.5 m
  (vehicle.md), squats / wheel-burns λ = 20 … 80 mm where the grid resolves
  them (λ ≥ 4 dx, i.e. 10 kHz input at 150 km/h); on a coarser grid one
  *unresolved short dip* (λ = 2 dx) stands for them: such a detection is a
  ``squat`` with ``resolved = False``, its depth the grid's sample of the
  wheel's path (a lower bound) and its length at most 2 dx;
- V dips of unit depth over L = 1 … 5 m (dipped joints).

For each template g the correlation c(x) = Σ z_bp(x+u) g(u) gives the
least-squares depth â = c/‖g‖² of that shape centred at x, and its score
|c| / σ_c, with σ_c = 1.4826·MAD(c) over the analysis window: a robust noise
level of that filter's own output (coloured background roughness and
estimator noise both), so ``score`` reads as "robust standard deviations of
the matched filter" and ``threshold`` = 6 means a 6σ event.

The curvature is white only where the background falls as Ω⁻⁴; around a long
dip it is not (the rails' roughness is 0.2 mm RMS at 1–5 m, 0.6 mm at 5–15 m),
and there the curvature bank picks a joint's sharp centre kink with too short a
V (a 3.7 m, 1.1 mm joint read as 1.25 m, 0.33 mm). So each welds-and-joints
candidate is refitted by generalised least squares (``_refine_ar``): the window
whitened by its own band-passed profile's spectrum (``_whitener``: 1/√P of a
Welch estimate as a zero-phase FIR spanning the bank's longest shape, at most
``whiten_max_half`` taps each side), every kind and length of the bank on
a grid of relative step ``fine_step``, centres within ±½ of the length; the
shape explaining most whitened energy c²/E gives kind, length and centre; it
is taken only if its GLS statistic c/(σ_w‖g‖) reaches ``gls_threshold`` (σ_w
the whitened window's robust deviation): background bumps that pass the
curvature test fail this one. A dipped joint is a dip: only positive depths
fit it (welds may be raised).

Matching pursuit (overlapping defects): in each window and rail, squats first
(a squat is taken only where its wheel-envelope shape fits the raw profile
better than the shortest weld or a joint's kink), then the long band on their
residual, the highest score above ``threshold`` is taken, its shape refined (length on a 5× finer
grid, centre ±2 samples), its depth fitted, and its fitted contribution
subtracted from the band-passed window; the search repeats on the residual
(up to ``max_per_window`` times). A weld inside a dipped joint is then found
on the residual of the joint. All defects whose extents overlap are refitted
jointly (least squares on the whitened window), so a weld inside a dip
does not bias the dip's depth and vice versa. A new shape nearly collinear
with one already taken (normalised correlation > ``collinear``), or scoring
less than ``inside_ratio`` × the score of a defect whose extent holds it, is
that defect's misfit, not a new defect.

Depth: the least-squares depth after whitening by the spectrum of the
window's own background (``_whitener``), on the band that holds the template
(the wide band above; the simulated rails have no roughness below 1 m and are
far from Ω⁻⁴ there), fitted on the window less the group's first fit (the
background's whitener, not the defects'), the whitener's span that of the GLS
search (``whiten_span`` × the bank's longest shape, at most ``whiten_max_half``
taps each side). An AR(p) whitener (Yule–Walker) of that span read 1.2–1.35 m
welds up to 42 % deep and missed three of 59 on the bench (two of 67 joints):
it cannot follow the background's steep spectrum across the band. It is kept
where the grid is too fine for the FIR's taps to span the longest shape (10 kHz:
``ar_span``, at most ``ar_max_order``).

An ``other`` overlapping a fitted kind is dropped as that defect's misfit.

Kind and confidence: ``kind`` is the best template's kind; ``confidence`` the
posterior probability of that kind against the best other kind (equal priors,
Gaussian residual of the whitened window's robust variance; for welds and
joints the whitened fits of the GLS search, ``snr`` its statistic), and
``alt_kind`` the other kind when the confidence is below 0.9. ``other`` is
reported when the best template explains less than ``min_fit`` of the local
signal energy (welds and joints: in neither the GLS whitening nor the bank's
curvature whitening; the GLS whitener's long span alone diluted short welds
25 m apart with background) (and only above ``unknown_factor`` × the
threshold), with the best template's length.

Level: ``level`` is one of ``monitor`` (reported, below the alert depth),
``alert``, ``intervention``, ``immediate`` from the kind's depth limits
(config/limits.yaml through detection/limits.py); the ROS diagnostic level maps from it
(messages.defect_status).

Squats at 10 kHz (grid ≤ 20 mm): the axle box sees the wheel's path, the
envelope h(x) = max_ξ [z(ξ) + √(R² − (x − ξ)²)] − R, not the dip. The depth a
and length λ are those of the cosine dip whose envelope (wheel radius R of the
vehicle) fits the profile best (a grid of (a, λ), a sub-sample shift and a
straight line free): the geometric filtering is corrected; ``seen_mm`` keeps
the envelope's depth, what the wheel's path shows. At 1 kHz a squat is one
grid sample: ``resolved`` is false, ``amplitude_mm`` = ``seen_mm`` is that
sample's depth below the line through its neighbours (a lower bound of the
envelope's depth), ``length_m`` = 2 dx an upper bound.

Streaming and memory: analysis windows of ``window_m`` end on a fixed
chainage grid (every ``hop_m``); every defect of a window away from its filter
edges is fitted, and a window reports those whose centre lies in its final
region, its last hop short of the edge margin, so every chainage is judged by exactly one window,
whatever the chunking of the input, and a defect is out ``margin_m`` + one hop
after the profile passes it. The buffer holds one window per rail.
``finish`` judges the rest but the last ``margin_m``; the first ``margin_m``
of a run is not judged either (filter edges).

Cost: the stream screen (``_stream_screen``) correlates each sample once, where a window
judges it, with the banks' composite filters (band-pass, curvature and template in one FIR,
±``screen_half_m``; no window edges; all of them in one single-precision FFT), its noise σ_c
the robust deviation of those correlations over the window's span; a window and rail goes further only where it scores
``screen_factor`` × ``threshold`` within the longest shape and one separation of the centres
it reports (``_near``: a candidate farther away is the neighbour window's), about one window
and rail in eight on S5. Only those are screened as they came (``_screen``: band-pass,
curvature, the bank's correlations, their robust σ, the best score there, both rails at once)
and, where that reaches ``threshold``, judged by the matching pursuit over the whole judged
span as before. So the screen decides only which windows are looked at, with a margin (on S5
600 s no unflagged window scored more than 4.6 in its first pass, against 6): the defects are
those of judging every window whose reported neighbourhood holds a candidate. Within a window,
a filter, whitener or whitened template of bit-equal inputs is computed once (``_Memo``).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from . import iir as signal           # scipy.signal's filters without importing it (start-up)
from .iir import windows_of
from .limits import DefectLimits, load_limits
from .filters import ZeroPhase

KINDS = ("weld", "dipped_joint", "squat", "other")
SQUAT_RANGE_M = (0.02, 0.08)        # the squat / wheel-burn lengths the bank covers where resolved


@dataclass
class DetectorConfig:
    band_m: tuple[float, float] = (0.3, 15.0)         # analysis band, wavelengths (m)
    weld_lengths_m: tuple[float, ...] = (0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 1.0, 1.2, 1.5)
    joint_lengths_m: tuple[float, ...] = (1.0, 1.25, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0)
    squat_lengths_m: tuple[float, ...] = (0.02, 0.03, 0.04, 0.05, 0.06, 0.08)
    threshold: float = 6.0                            # score (robust σ of the filter output)
    min_amplitude_mm: float = 0.1                     # smaller estimated depths are not reported
    separation_m: float = 1.0                         # peak search: one candidate per ±separation
    min_fit: float = 0.5                              # fraction of local energy the template explains
    unknown_factor: float = 1.5                       # "other" shapes need this × threshold
    min_other_fit: float = 0.2                        # ... and to explain this share of the local energy
    squat_band_max_m: float = 0.3                     # the squats' band: 2.2 dx … this wavelength
    collinear: float = 0.8                            # a new shape this similar to a taken one: the same defect
    inside_ratio: float = 0.3                         # inside a taken defect, a new one needs this × its score
    max_per_window: int = 30                          # matching-pursuit steps per window, rail and band
    whiten_span: float = 1.0                          # long band's whitener: half-length this × the longest shape
    whiten_min_half: int = 16                         # ... taps each side, at least
    whiten_max_half: int = 128                        # ... and at most
    whiten_segment_m: float = 20.0                    # ... Welch segments of the window's spectrum
    whiten_floor: float = 1e-6                        # ... spectrum floored at this × its peak
    ar_span: float = 0.5                              # finer grids: AR(p) whitener, p this × the longest shape
    ar_max_order: int = 64                            # ... at most
    gls_threshold: float = 6.0                        # long band: the whitened fit's c/(σ‖g‖) needed
    max_misfit: float = 4.0                           # welds, joints: whitened residual / noise, at most
    fine_step: float = 0.03                          # long band: the length grid's relative step
    window_m: float = 80.0
    hop_m: float = 20.0
    margin_m: float = 20.0
    screen_factor: float = 0.7                        # stream screen: judge a window where it scores this × threshold
    screen_half_m: float = 12.0                       # ... its composite filters' half-length
    limits_file: str = ""                             # severity limits YAML; empty: config/limits.yaml


@dataclass
class _Template:
    kind: str
    length_m: float
    g: np.ndarray          # band-passed unit-depth template (odd length, centred)
    energy: float          # ‖g‖²
    resolved: bool = True


@lru_cache(maxsize=1024)
def _shape(kind: str, length_m: float, dx: float) -> np.ndarray:
    """The unit-depth shape of a kind and length on the dx grid, centred, odd length (cached:
    read-only)."""
    half = int(np.ceil(length_m / (2 * dx)))
    u = np.arange(-half, half + 1) * dx + length_m / 2
    inside = (u >= 0) & (u <= length_m)
    if kind == "dipped_joint":
        h = 1 - np.abs(2 * u / length_m - 1)
    else:
        h = 0.5 * (1 - np.cos(2 * np.pi * u / length_m))
    out = -np.where(inside, h, 0.0)
    out.flags.writeable = False
    return out


class _Bank:
    """Templates that share one analysis band: its zero-phase band-pass, the curvature
    pre-whitening, and the FFT correlation of a window with every template."""

    def __init__(self, dx_m: float, band_m: tuple[float, float], pad_m: float):
        nyq = 0.5 / dx_m
        lo, hi = 1.0 / band_m[1], min(1.0 / band_m[0], 0.9 * nyq)
        if lo >= hi:
            raise ValueError(f"the detection band {band_m} m needs a grid finer than {dx_m} m")
        self.dx, self.band, self.pad = dx_m, band_m, int(pad_m / dx_m)
        self.sos = signal.butter(4, [lo / nyq, hi / nyq], btype="bandpass", output="sos")
        self.filtfilt = ZeroPhase(self.sos)
        self.templates: list[_Template] = []
        self._cache: dict[tuple[str, float], _Template] = {}
        self._shapes: dict[tuple[str, float], np.ndarray] = {}    # band-passed unit shapes
        self._spec: dict[int, np.ndarray] = {}
        self._kern: dict = {}                  # the screen's composite filters (``kernels``), by half-length
        self.fine: list | None = None          # the GLS search's shapes (DefectDetector._fine_spectra)

    def whiten(self, zb: np.ndarray, w: np.ndarray | None = None, part: tuple[int, int] | None = None
               ) -> np.ndarray:
        """Pre-whiten a band-passed profile by the FIR ``w``, else by the second difference
        (curvature, 1/m): the background roughness falls as Ω⁻⁴ (vehicle.md), so its
        curvature is nearly white. ``part`` (a0, a1): only those samples of the result."""
        if w is None:
            out = np.convolve(zb, [1.0, -2.0, 1.0], mode="same") / self.dx ** 2
            return out if part is None else out[part[0]:part[1]]
        if part is None:
            return np.convolve(zb, w, mode="same")
        return _fir_part(zb, w, *part)

    def template(self, kind: str, length_m: float, w: np.ndarray | None = None, resolved: bool = True
                 ) -> _Template:
        """The band-passed, whitened unit-depth template (curvature-whitened ones cached)."""
        key = (kind, round(length_m, 6))
        if w is None and key in self._cache:
            return self._cache[key]
        h = _shape(kind, length_m, self.dx)
        self.shape(kind, length_m)
        n = max(int(length_m / self.dx), 0 if w is None else w.size)   # the whitener's spread kept
        m = 2 if w is None else w.size                     # whiten only what the crop needs
        a0 = max(0, self.pad - n - m)
        g = self.whiten(self._shapes[key][a0:self.pad + h.size + n + m], w,
                        (self.pad - n - a0, self.pad + h.size + n - a0))
        if g.size % 2 == 0:
            g = g[:-1]
        t = _Template(kind, length_m, g, float(g @ g), resolved)
        if w is None:
            self._cache[key] = t
        return t

    def shape(self, kind: str, length_m: float) -> np.ndarray:
        """The band-passed unit-depth shape, ``pad`` samples of zeros either side before filtering (cached)."""
        key = (kind, round(length_m, 6))
        if key not in self._shapes:
            self._shapes[key] = self.filtfilt(np.r_[np.zeros(self.pad), _shape(kind, length_m, self.dx),
                                                    np.zeros(self.pad)])
        return self._shapes[key]

    def kernels(self, half: int) -> np.ndarray:
        """The screen's composite filters q_k = D²·BP ∗ g_k (band-pass, curvature, template k: all
        linear and, away from a window's edges, shift-invariant), truncated to ±half samples:
        Σ_v z(i+v) q_k(v) is the bank's correlation of a long profile z at i (cached)."""
        if half not in self._kern:
            n = max(self.pad, half + max(t.g.size for t in self.templates)) + half
            imp = np.zeros(2 * n + 1)
            imp[n] = 1.0
            s = self.whiten(self.filtfilt(imp))                 # D²·BP of a unit impulse (symmetric)
            self._kern[half] = np.array([np.convolve(s, t.g, mode="same")[n - half:n + half + 1]
                                         for t in self.templates])
        return self._kern[half]

    def correlate(self, zb: np.ndarray) -> np.ndarray:
        """Correlation of zb with every template, 'same' alignment: (templates, samples) for
        one profile, (profiles, templates, samples) for rows of profiles of one length. One
        forward FFT per profile, the templates' spectra cached per FFT length, every template
        of a row in one inverse FFT; a bank of one short template (the unresolved squat,
        7 taps at 1 kHz) directly."""
        rows = np.atleast_2d(zb)
        n = rows.shape[-1]
        if len(self.templates) == 1 and self.templates[0].g.size <= 31:
            out = np.array([np.correlate(r, self.templates[0].g, mode="same") for r in rows])[:, None, :]
            return out if zb.ndim > 1 else out[0]
        # the 'same' part of a linear correlation needs no more than zb and half a template
        nfft = _fft_length(n + max(t.g.size for t in self.templates) // 2)
        spec = self._spec.get(nfft)
        if spec is None:
            # correlation = convolution with the reversed template
            spec = np.array([np.fft.rfft(t.g[::-1], nfft) for t in self.templates])
            self._spec[nfft] = spec
        out = np.empty((rows.shape[0], len(self.templates), n))
        for q, r in enumerate(rows):       # a row at a time: two rows' spectra at once took 1.8x as long
            full = np.fft.irfft(np.fft.rfft(r, nfft)[None, :] * spec, nfft, axis=-1)
            for k, t in enumerate(self.templates):
                h = t.g.size // 2
                out[q, k] = full[k, h:h + n]
        return out if zb.ndim > 1 else out[0]


class _ScreenFilters:
    """The stream screen's composite filters of every bank (``_Bank.kernels``, each bank's own
    half-length, zero-padded to the longest), rows in bank order: one FFT correlates a stretch
    of both rails with all of them, in single precision (the screen's correlations are an
    approximation of the first pass's anyway, their filters truncated and σ from the stream:
    float32's 1e-7 is far inside its margin, and its FFTs and MADs cost two-thirds)."""

    def __init__(self, banks: list[_Bank], half_m: float, dx_m: float):
        halves = [int(min(round(half_m / dx_m), bank.pad)) for bank in banks]
        self.half = h = max(halves)
        self.q = np.vstack([np.pad(bank.kernels(k), ((0, 0), (h - k, h - k))) for bank, k in zip(banks, halves)])
        self.squat = np.array([t.kind == "squat" for bank in banks for t in bank.templates])
        self._spec: dict[int, np.ndarray] = {}

    def correlate(self, Z: np.ndarray, o0: int, o1: int) -> np.ndarray:
        """The correlations (rows, filters, o1 − o0) of profiles Z (rows) at samples o0 … o1 − 1:
        one pass, no window edges inside (samples outside Z read as zeros)."""
        half = self.half
        a0, a1 = o0 - half, o1 + half
        seg = Z[:, max(0, a0):min(Z.shape[1], a1)]
        if a0 < 0 or a1 > Z.shape[1]:
            seg = np.pad(seg, ((0, 0), (max(0, -a0), max(0, a1 - Z.shape[1]))))
        nfft = _fft_length(seg.shape[1])
        spec = self._spec.get(nfft)
        if spec is None:                                         # correlation: convolution, reversed
            spec = self._spec[nfft] = np.fft.rfft(self.q[:, ::-1].astype(np.float32), nfft, axis=-1)
        full = np.fft.irfft(np.fft.rfft(seg.astype(np.float32), nfft, axis=-1)[:, None, :] * spec[None], nfft,
                            axis=-1)
        return full[:, :, 2 * half:2 * half + o1 - o0]


class DefectDetector:
    """Feed ``add(x, left, right)`` with consecutive profile points; read final defects."""

    def __init__(self, dx_m: float, config: DetectorConfig | None = None, wheel_radius_m: float = 0.46):
        self.cfg = c = config or DetectorConfig()
        self.dx = dx_m
        self.wheel_radius_m = wheel_radius_m          # the wheel's geometric filter of squats
        self.limits: DefectLimits = load_limits(c.limits_file or None)
        if 1.0 / c.band_m[1] >= 0.5 / dx_m:
            raise ValueError(f"the detection band {c.band_m} m needs a grid finer than {dx_m} m")
        long = _Bank(dx_m, c.band_m, 4 * c.band_m[1])
        for kind, lengths in (("weld", c.weld_lengths_m), ("dipped_joint", c.joint_lengths_m)):
            long.templates += [long.template(kind, L) for L in lengths if L >= 4 * dx_m]
        self.banks = [long]
        # the spectral whitener where its taps can span the longest shape, else AR (``_whitener``)
        self._spectral = round(c.whiten_span * max(c.joint_lengths_m + c.weld_lengths_m) / dx_m) <= c.whiten_max_half
        # squats need λ ≥ 4 dx; on a coarser grid one unresolved short dip (2 dx) stands for them
        self.squat_lengths = [L for L in c.squat_lengths_m if L >= 4 * dx_m]
        self.squats_resolved = bool(self.squat_lengths)
        if c.squat_lengths_m:
            short = _Bank(dx_m, (2.2 * dx_m, c.squat_band_max_m), 4 * c.squat_band_max_m)
            short.templates = ([short.template("squat", L) for L in self.squat_lengths] if self.squats_resolved
                               else [short.template("squat", 2 * dx_m, resolved=False)])
            self.banks.append(short)
        self.templates = [t for b in self.banks for t in b.templates]
        # the farthest a defect's centre can be from one it overlaps (longest shape, a sub-sample shift)
        self._reach = max(max(t.length_m for t in self.templates), *c.joint_lengths_m, *c.weld_lengths_m) + 2 * dx_m
        self._x0: float | None = None                 # chainage of buffer index 0
        self._buf = _Kept(0, np.zeros((2, 0)))        # the rails' profiles (left, right), appendable
        self._next_end: float | None = None           # end of the next analysis window
        self._judged_to: float | None = None          # chainage judged so far
        self._off = 0                                 # buffer samples no later window needs (dropped by add)
        self._x_first: float | None = None            # the first sample's chainage (the screen's grid index 0)
        self._filters: _ScreenFilters | None = None   # the stream screen's (made when first needed)
        self._kept: _Kept | None = None               # ... and the correlations it keeps
        self.defects: list[dict] = []
        self._depth_h: np.ndarray | None = None       # _sample_depths' FIR (``_depth_fir``)

    def _whitener(self, zb: np.ndarray, half: int) -> np.ndarray:
        """Whitening FIR of this window's band-passed profile ``zb``: 1/√P(f), P its Welch
        spectrum (``_welch``, ``whiten_segment_m`` segments, floored at
        ``whiten_floor`` × its peak: the band-pass leaves nothing outside the band), as a
        zero-phase FIR of 2·half + 1 taps (Hann-tapered). An AR(p) model by Yule–Walker
        with the same span cannot follow the background's steep spectrum across 0.3–15 m:
        on the bench's 126 welds and joints it read a 1.3 m weld up to 42 % deep. Where the
        grid is too fine for the FIR to span the longest shape within ``whiten_max_half``
        taps (10 kHz), its truncated response cannot whiten the long waves (41 false joints
        on a synthetic 300 m at 4 mm): there the AR(p) model is used, p = ``half``, whose
        recursion reaches past its taps."""
        c = self.cfg
        if not self._spectral:
            p = int(min(half, zb.size // 4))
            r = np.array([zb[: zb.size - k] @ zb[k:] for k in range(p + 1)]) / zb.size
            if not r[0] > 0 or p < 1:
                return np.array([1.0])
            from scipy import linalg                   # only on the finest grids (start-up)
            return np.r_[1.0, -linalg.solve_toeplitz(r[:p], r[1:p + 1])]
        nseg = min(zb.size, int(round(c.whiten_segment_m / self.dx)))
        f, P = signal.welch(zb, nperseg=nseg)          # iir's: scipy.signal.welch's value, batched FFTs
        peak = P.max()
        if not peak > 0:
            return np.array([1.0])
        P = np.maximum(P, c.whiten_floor * peak)
        nfft = max(nseg, 4 * half)
        freq, taper = _whitener_grid(nfft, half)
        h = np.fft.irfft(1.0 / np.sqrt(np.interp(freq, f, P)), nfft)
        out = np.empty(2 * half + 1)                   # np.roll(h, half)[:2·half + 1] × taper, in place
        np.multiply(h[nfft - half:], taper[:half], out=out[:half])
        np.multiply(h[:half + 1], taper[half:], out=out[half:])
        return out

    def _whiten_half(self, length_m: float) -> int:
        """The whitener's half-length (taps each side; the AR model's order) for shapes up to
        length_m."""
        c = self.cfg
        span = c.whiten_span if self._spectral else c.ar_span
        return int(np.clip(round(span * length_m / self.dx), c.whiten_min_half,
                           c.whiten_max_half if self._spectral else c.ar_max_order))

    # ---------------------------------------------------------------- input
    def add(self, x_m: np.ndarray, left_m: np.ndarray, right_m: np.ndarray) -> list[dict]:
        """Consecutive grid points (x increasing by dx). Returns defects that became final."""
        if x_m.size == 0:
            return []
        if self._x0 is None:
            self._x0 = float(x_m[0])
            self._x_first = self._x0
            c = self.cfg
            self._judged_to = self._x0 + c.margin_m
            self._next_end = (np.floor((self._x0 + c.window_m) / c.hop_m) + 1) * c.hop_m
        self._buf.append(np.array([left_m, right_m], float))   # no copy of what is kept (small calls)
        windows = []
        while self._x_end() >= self._next_end:
            windows.append(self._window(self._next_end, final=False))
            self._next_end += self.cfg.hop_m
        out = self._analyse(windows)
        if self._off:                                  # what no later window needs
            self._buf.drop_before(self._buf.g_begin + self._off)
            self._off = 0
        return out

    def finish(self) -> list[dict]:
        """End of data: judge what is left (to the last point)."""
        if self._x0 is None or self._buf.size < 3:
            return []
        return self._analyse([self._window(self._x_end(), final=True)])

    @property
    def judged_to_m(self) -> float:
        """Chainage up to which every defect has been reported (none will come before it)."""
        return self._judged_to if self._x0 is not None else -np.inf

    def _x_end(self) -> float:
        return (self._x0 + (self._buf.size - self._off - 1) * self.dx if self._x0 is not None
                else -np.inf)

    # ------------------------------------------------------------- analysis
    def _window(self, end_m: float, final: bool) -> tuple | None:
        """The analysis window ending at end_m: (x, {rail: z}, lo, hi, Z) to judge [lo, hi), Z the
        rails' rows (views of the buffer, left then right), or None
        when it judges nothing; the chainage judged so far advances to hi, and the samples no
        later window needs are marked dropped (``_off``; ``add`` drops them after its windows)."""
        c = self.cfg
        dx = self.dx
        i_end = int(round((end_m - self._x0) / dx)) + 1
        i_start = max(0, i_end - int(round(c.window_m / dx)))
        lo = self._judged_to
        hi = end_m - c.margin_m       # the filter's edge: the last margin is never judged
        win = None
        if hi > lo and i_end - i_start > 3 * max(t.g.size for t in self.templates):
            x = self._x0 + np.arange(i_start, i_end) * dx
            Z = self._buf.C[:, self._off + i_start:self._off + i_end]          # a view (rails, samples)
            win = (x, {"left": Z[0], "right": Z[1]}, lo, hi, Z)
        self._judged_to = max(lo, hi)
        keep_from = max(0, i_end - int(round(c.window_m / dx)) + int(round(c.hop_m / dx)))
        if not final and keep_from > 0:
            self._off += keep_from
            self._x0 += keep_from * dx
        return win

    def _analyse(self, windows: list) -> list[dict]:
        """Judge the windows in order; each window's first pass (the profile as it came, both rails
        at once: ``_screen``) tells which rails have a candidate: a rail none of whose banks scores
        ``threshold`` there has nothing to report. (Screening several windows in one pass is no
        cheaper: the arrays outgrow the cache.)"""
        out: list[dict] = []
        for x, zs, lo, hi, Z in (w for w in windows if w is not None):
            o0, o1 = self._gate(x, lo, hi)
            rails = tuple(r for r, hit in zip(zs, self._stream_screen(x, Z, o0, o1)) if hit)
            if not rails:
                continue
            gate = np.zeros(x.size, bool)
            gate[o0:o1] = True
            pre = self._screen(np.array([zs[r] for r in rails]), np.array([gate] * len(rails)))
            found = []
            for rail, row in zip(rails, pre):
                if any(p["top"] >= self.cfg.threshold for p in row):
                    found += self._detect(rail, x, zs[rail], lo, hi, row)
            found.sort(key=lambda d: d["chainage_m"])
            self.defects += found
            out += found
        return out

    def _judged(self, x: np.ndarray, hi: float) -> np.ndarray:
        """Where a window fits defects: away from its filter edges (every defect there is fitted,
        so none biases another), up to half a margin past hi (a defect just beyond it must not
        pass for another inside); those whose centre lies in [lo, hi) are the window's to report."""
        c = self.cfg
        return (x >= x[0] + c.margin_m) & (x < max(hi, x[-1] - 0.5 * c.margin_m))

    def _near(self, x: np.ndarray, lo: float, hi: float) -> np.ndarray:
        """Where a candidate makes a window worth judging: within ``_reach`` (the longest shape)
        and one separation of [lo, hi), the centres it reports (a defect there can be reported
        or overlap a reported one). A window whose candidates all lie farther away reports
        nothing of them (they are the neighbour's): so a defect sends ~1.5 windows to the
        matching pursuit, not every window whose judged span holds it (2.5 with 80 m / 20 m)."""
        r = self._reach + self.cfg.separation_m
        return (x >= lo - r) & (x < hi + r)

    def _gate(self, x: np.ndarray, lo: float, hi: float) -> tuple[int, int]:
        """``_judged(x, hi) & _near(x, lo, hi)`` as the index range [o0, o1) it is (both are
        stretches of the increasing x; the same comparisons)."""
        c = self.cfg
        r = self._reach + c.separation_m
        a = max(x[0] + c.margin_m, lo - r)
        b = min(max(hi, x[-1] - 0.5 * c.margin_m), hi + r)
        o0, o1 = (int(k) for k in np.searchsorted(x, [a, b], side="left"))
        return o0, max(o0, o1)

    def _stream_screen(self, x: np.ndarray, Z: np.ndarray, o0: int, o1: int) -> list[bool]:
        """Per rail, whether the window can hold a defect to fit: a bank scores at least
        ``screen_factor`` × ``threshold`` at a judged sample. Each sample is correlated once, by
        every bank's composite filters in one FFT (``_ScreenFilters``, where the window judges, not
        again in the next window), and the noise σ_c is 1.4826·MAD of those correlations over the
        window's span so far (kept per rail and filter, ``_Kept``; every sixth grid sample); only
        a window that passes is screened as it came (``_screen``) and judged, so the screen's
        approximations (truncated filters, no window edges, σ from the stream, single precision)
        decide only which windows are looked at, with a margin. Z: the window's rails (rows);
        [o0, o1): the judged samples near the reported centres (``_gate``)."""
        c = self.cfg
        if o1 <= o0:
            return [False] * Z.shape[0]
        g0 = int(round((x[0] - self._x_first) / self.dx))          # the window's first grid index
        if self._filters is None:
            self._filters = _ScreenFilters(self.banks, c.screen_half_m, self.dx)
        f, kept = self._filters, self._kept
        if kept is None or kept.g_end < g0 + o0:                     # nothing kept, or a gap: afresh
            kept = self._kept = _Kept(g0 + o0, f.correlate(Z, o0, o1))
        else:                                                        # the samples not yet correlated
            new = kept.g_end - g0
            kept.drop_before(g0)                                     # only the window's span is kept
            if new < o1:
                kept.append(f.correlate(Z, new, o1))
        g_begin, C = kept.g_begin, kept.C
        sub = C[:, :, (-g_begin) % 6::6]               # every sixth grid sample (0.24 m at 1 kHz): a screen's σ
        mad = _mad_rows(sub)
        sigma = np.where(mad > 0, 1.4826 * mad, np.inf)
        span = C[:, :, g0 + o0 - g_begin:g0 + o1 - g_begin]
        limit = c.screen_factor * c.threshold
        # each rail and filter's best score: |c| / σ rounds monotonically, so the largest |c|
        # gives the largest score, to the last bit
        # (max |c| as the larger of max c and −min c: no |c| array; the same value)
        up = np.maximum(span.max(axis=-1), -span.min(axis=-1)) / sigma[..., 0] >= limit
        hit = up[:, ~f.squat].any(axis=1)
        check = ~hit & up[:, f.squat].any(axis=1)                   # squats alone: their depths decide
        if check.any():
            score = (np.abs(span[check][:, f.squat]) / sigma[check][:, f.squat]).max(axis=1)
            k1 = self._depth_fir().size // 2 + 1                     # the depth FIR's reach (samples)
            n0 = max(0, o0 - k1)
            dep = np.array([self._sample_depths(z[n0:o1 + k1]) for z in Z[check]])[:, o0 - n0:o1 - n0]
            # no deeper than reportable: none
            hit[check] = ((score >= limit) & (np.abs(dep) * 1e3 >= c.min_amplitude_mm)).any(axis=1)
        return list(hit)

    def _screen(self, Z: np.ndarray, judged: np.ndarray) -> list[list[dict]]:
        """Each bank's first pass over profiles Z (rows, one length) as ``_detect`` makes it on a
        window as it came: band-passed zbp, curvature-whitened zb, correlations and their robust
        noise σ_c, the squats' shallow mask, and the best judged score |c|/σ_c, ``top``; per row,
        a dict per bank. Squats are looked for only where the profile is deeper than the
        reportable depth (``_sample_depths``): a row with no such judged sample has ``top`` 0
        and the rest of that bank's pass is left to ``_detect``, if it needs it."""
        c = self.cfg
        out: list[list[dict]] = [[] for _ in Z]
        for bank in self.banks:
            # squats: where the profile is no deeper than the reportable depth, none (cheap test)
            shallow = (np.array([np.abs(self._sample_depths(r)) * 1e3 < c.min_amplitude_mm for r in Z])
                       if bank.templates[0].kind == "squat" else np.zeros(Z.shape, bool))
            on = judged & ~shallow
            rows = np.flatnonzero(on.any(axis=1))
            for q in range(Z.shape[0]):
                out[q].append({"shallow": shallow[q], "top": 0.0})
            if rows.size == 0:
                continue
            zbp = bank.filtfilt(Z[rows])
            zb = np.array([bank.whiten(r) for r in zbp])
            corr = bank.correlate(zb)
            sub = corr[:, :, ::3]              # every third sample: as good, 3x cheaper
            mad = _mad_rows(sub)
            sigma = np.where(mad > 0, 1.4826 * mad, np.inf)
            # the best score where judged, over the judged span only (one contiguous range a row)
            on = on[rows]
            a0, a1 = int(np.argmax(on.any(axis=0))), Z.shape[1] - int(np.argmax(on.any(axis=0)[::-1]))
            A = np.abs(corr[:, :, a0:a1])
            np.divide(A, sigma, out=A)
            s = A.max(axis=1)
            s[~on[:, a0:a1]] = 0.0
            for k, q in enumerate(rows):
                out[q][-1].update(zbp=zbp[k], zb=zb[k], corr=corr[k], sigma=sigma[k], top=float(s[k].max()))
        return out

    @staticmethod
    def _project(zb: np.ndarray, t: _Template, i: int) -> tuple[float, float]:
        """(explained energy c²/E, depth c/E) of template t centred at sample i."""
        cc = _corr_at(zb, t.g, i)
        return cc * cc / t.energy, cc / t.energy

    def _refine(self, bank: _Bank, zb: np.ndarray, t0: _Template, i: int) -> tuple[_Template, int, float]:
        """Length on a 5× finer grid between the bank's neighbours and centre within ±2
        samples, the pair explaining most energy of the curvature-whitened window ``zb``.
        Returns (template, centre index, explained energy)."""
        same = sorted(t.length_m for t in bank.templates if t.kind == t0.kind)
        k = same.index(t0.length_m)
        lo, hi = same[max(0, k - 1)], same[min(len(same) - 1, k + 1)]
        best = (self._project(zb, t0, i)[0], t0, i)
        lengths = np.linspace(lo, hi, 11) if t0.resolved else [t0.length_m]
        for L in lengths:
            t = t0 if np.isclose(L, t0.length_m) else bank.template(t0.kind, float(L))
            for ii in range(max(0, i - 2), min(zb.size, i + 3)):
                e = self._project(zb, t, ii)[0]
                if e > best[0]:
                    best = (e, t, ii)
        e, t, ii = best
        return t, ii, e

    def _refine_ar(self, bank: _Bank, zw: np.ndarray, w: np.ndarray, i: int, var: float, cache: dict
                   ) -> tuple[_Template, int, float, float, str | None]:
        """The long band's shape by generalised least squares: every kind and length of the
        bank on a fine grid (``fine_step``), centres within ±½ of the length around i, each
        template band-passed and whitened by the window's whitener ``w`` like the window
        ``zw``; the pair explaining most whitened energy c²/E wins. Confidence: P(kind) of
        the best kind against the best of the other (equal priors, log-likelihood ratio
        Δ(c²/E) / 2σ² with σ² the whitened window's robust variance). Returns (template,
        centre index, explained energy, confidence, other kind). One matrix product per
        kind: the whitened templates (rows, ``_whitened_bank``) against the window's
        samples around i (``cache`` keeps them for the window, and each search's result: a
        candidate left as a misfit can send the pursuit to the same centre of the same
        whitened window again)."""
        done = cache.setdefault("searched", {})            # i: (zw, var, result); w is the cache's
        if i in done and done[i][0] is zw and done[i][1] == var:
            return done[i][2]
        r = done[i] = (zw, var, self._gls_search(bank, zw, w, i, var, cache))
        return r[2]

    def _gls_search(self, bank: _Bank, zw: np.ndarray, w: np.ndarray, i: int, var: float, cache: dict
                    ) -> tuple[_Template, int, float, float, str | None]:
        """``_refine_ar``'s search itself."""
        best: dict[str, tuple[float, float, int]] = {}
        for kind, lengths, G, E, reach in self._whitened_bank(bank, w, cache):
            h, s = G.shape[1] // 2, int(reach.max())
            a0, a1 = i - s - h, i + s + h + 1
            seg = zw[max(0, a0):min(zw.size, a1)]
            if a0 < 0 or a1 > zw.size:
                seg = np.pad(seg, (max(0, -a0), max(0, a1 - zw.size)))
            C = np.ascontiguousarray(windows_of(seg, G.shape[1])) @ G.T             # BLAS
            e = C * C
            e /= E
            e[_far(s, reach)] = 0.0                          # centres within ±½ of each length
            if kind == "dipped_joint":                       # a joint dips (c > 0: a positive depth)
                e[C <= 0] = 0.0                              # welds may be raised
            k, j = np.unravel_index(int(np.argmax(e)), e.shape)
            best[kind] = (float(e[k, j]), lengths[j], i - s + int(k))
        kind = max(best, key=lambda k: best[k][0])
        e, L, ii = best[kind]
        others = [(v[0], k) for k, v in best.items() if k != kind]
        if not others:
            return bank.template(kind, L), ii, e, 1.0, None
        e2, other = max(others)
        llr = (e - e2) / (2 * max(var, 1e-300))
        return bank.template(kind, L), ii, e, float(1.0 / (1.0 + np.exp(-np.clip(llr, -50, 50)))), other

    def _whitened_bank(self, bank: _Bank, w: np.ndarray, cache: dict) -> list:
        """Per kind of the bank: (lengths, whitened templates G (rows, a common odd support
        centred), their energies E, each length's half-reach ½L in samples), whitened by
        ``w`` in one batched FFT of the band-passed unit shapes (``_fine_spectra``)."""
        if "bank" not in cache:
            out = []
            for kind, lengths, spec, nfft, n, m in self._fine_spectra(bank):
                full = np.fft.irfft(spec * np.fft.rfft(w, nfft)[None, :], nfft, axis=1)
                k0 = (w.size - 1) // 2 + m                                # 'same' alignment, inner n
                G = np.ascontiguousarray(full[:, k0:k0 + n])                 # for BLAS
                out.append((kind, lengths, G, (G * G).sum(axis=1)[None, :],
                            np.array([max(2, int(0.5 * L / self.dx)) for L in lengths])))
            cache["bank"] = out
        return cache["bank"]

    def _fine_lengths(self, bank: _Bank) -> list[tuple[str, list[float]]]:
        """Each kind's lengths of the bank on a grid of ``fine_step`` × the length."""
        out = []
        for kind in dict.fromkeys(t.kind for t in bank.templates):
            ls = sorted(t.length_m for t in bank.templates if t.kind == kind)
            n = max(2, int(np.ceil(np.log(ls[-1] / ls[0]) / np.log1p(self.cfg.fine_step))) + 1)
            out.append((kind, [round(float(v), 4) for v in np.geomspace(ls[0], ls[-1], n)]))
        return out

    def _fine_spectra(self, bank: _Bank) -> list:
        """Per kind: the fine length grid, the spectra (nfft) of the band-passed unit shapes
        on a common support n (the longest shape and its own length either side, plus the
        whitener's span) padded by that span m each side, nfft, n and m (kept on the bank)."""
        if bank.fine is not None:
            return bank.fine
        out = []
        m = self._whiten_half(max(t.length_m for t in bank.templates)) + 1     # the whitener's reach
        for kind, lengths in self._fine_lengths(bank):
            half = int(np.ceil(1.5 * max(lengths) / self.dx)) + m
            n = 2 * half + 1
            rows = []
            for L in lengths:
                bp = bank.shape(kind, L)
                c = bank.pad + _shape(kind, L, self.dx).size // 2
                rows.append(np.pad(bp, half + m)[c: c + 2 * half + 2 * m + 1])
            nfft = _fft_length(n + 3 * m)                      # the whitened rows' linear convolution
            out.append((kind, lengths, np.fft.rfft(np.array(rows), nfft, axis=1), nfft, n, m))
        bank.fine = out
        return out

    def _kind_confidence(self, bank: _Bank, zb: np.ndarray, t: _Template, i: int, e_best: float, var: float
                         ) -> tuple[float, str | None]:
        """P(kind | data) of the best template's kind against the best other kind of the
        bank (equal priors; the explained-energy difference over twice the whitened
        noise variance is the log-likelihood ratio), and that other kind. A bank of one
        kind (squats) gives the share of the local energy the shape explains."""
        best_other, other = -np.inf, None
        for u in bank.templates:
            if u.kind == t.kind:
                continue
            for ii in range(max(0, i - 2), min(zb.size, i + 3)):
                e = self._project(zb, u, ii)[0]
                if e > best_other:
                    best_other, other = e, u.kind
        if other is None:
            return _fit(zb, t, i), None
        llr = (e_best - best_other) / (2 * max(var, 1e-300))
        return float(1.0 / (1.0 + np.exp(-np.clip(llr, -50, 50)))), other

    def _detect(self, rail: str, x: np.ndarray, z: np.ndarray, lo: float, hi: float,
                pre: list[dict]) -> list[dict]:
        """Matching pursuit on one rail's window z; ``pre``: each bank's ``_screen`` of z."""
        c = self.cfg
        sep = max(1, int(round(c.separation_m / self.dx)))
        judged = self._judged(x, hi)
        self._memo = _Memo()                       # this window's filters, whiteners and templates
        taken: list[dict] = []                     # {bank, t, i, score, beta, ...} in this window
        # peaks resolved as misfits, per template (a shape too shallow there leaves the others)
        blocked = [np.zeros((len(bank.templates), x.size), bool) for bank in self.banks]
        resid = z
        for b in range(len(self.banks) - 1, -1, -1):   # squats first, the long band on their residual
            bank = self.banks[b]
            sigma = var_w = seen = w_ar = zw = score_of = None
            long_band = bank.templates[0].kind != "squat"
            energy = np.array([t.energy for t in bank.templates])[:, None]
            ar_bank: dict = {}                      # whitened templates of this window
            for _ in range(3 * c.max_per_window):
                if sum(d["bank"] == b for d in taken) >= c.max_per_window:
                    break
                if seen is None and resid is z and "zbp" in pre[b]:     # the window as it came: screened
                    p = pre[b]
                    zbp, zb, corr, shallow, seen = p["zbp"], p["zb"], p["corr"], p["shallow"], resid
                    self._memo.put(bank.filtfilt, (z,), zbp)   # the refit band-passes z again: this
                    zw = None
                    sigma = p["sigma"]
                    var_w = None if long_band else _robust_var(zb)
                elif seen is not resid:             # the residual changed: correlate it again
                    zbp = bank.filtfilt(resid)
                    zb = bank.whiten(zbp)
                    corr = bank.correlate(zb)
                    seen = resid
                    zw = None                       # long band: whitened when a candidate needs it
                    # squats: where the profile is no deeper than the reportable depth, none (cheap test)
                    shallow = (np.abs(self._sample_depths(resid)) * 1e3 < c.min_amplitude_mm
                               if bank.templates[0].kind == "squat" else np.zeros(x.size, bool))
                if sigma is None:                   # the noise level of the window as it came
                    sub = corr[:, ::3]              # every third sample: as good, 3x cheaper
                    mad = _mad_rows(sub)
                    sigma = np.where(mad > 0, 1.4826 * mad, np.inf)
                    var_w = None if long_band else _robust_var(zb)
                if score_of is not corr:            # |c| / σ_c of this correlation (kept while it lasts)
                    score_of, A = corr, np.abs(corr) / sigma
                S = np.where(blocked[b], 0.0, A) if blocked[b].any() else A
                s = S.max(axis=0)
                s[~judged | shallow] = 0.0
                i0 = int(np.argmax(s))
                if s[i0] < c.threshold:
                    break
                score = float(s[i0])
                # the shape: the template explaining most energy near the peak (GLRT for an
                # unknown depth), among those that detect it; its own peak gives the centre
                w = slice(max(0, i0 - sep // 2), min(x.size, i0 + sep // 2 + 1))
                ok = S[:, i0] >= 0.5 * c.threshold
                P = np.where(ok[:, None], corr[:, w] ** 2 / energy, -np.inf)
                j, di = np.unravel_index(int(np.argmax(P)), P.shape)
                if long_band:                       # shape, length, centre and kind by GLS
                    if zw is None:
                        if w_ar is None:            # the window's own background, as it came
                            w_ar = self._memo(self._whitener, zbp,
                                              self._whiten_half(max(t.length_m for t in bank.templates)))
                        zw = self._memo(bank.whiten, zbp, w_ar)
                        if var_w is None:
                            var_w = _robust_var(zw)
                    t, i, e, conf, alt = self._refine_ar(bank, zw, w_ar, w.start + int(di), var_w, ar_bank)
                else:
                    t, i, e = self._refine(bank, zb, bank.templates[j], w.start + int(di))
                if long_band and e < c.gls_threshold ** 2 * var_w:
                    # significant in the curvature but not once the window's own background is
                    # whitened: background roughness, not a defect
                    blocked[b][:, max(0, i0 - sep // 2):i0 + sep // 2 + 1] = True
                    continue
                inside = [d for d in taken if d["bank"] == b and abs(d["i"] - i) * self.dx
                          < 0.5 * (d["t"].length_m + t.length_m)]
                if any(_similar(t, i, d["t"], d["i"]) > c.collinear for d in inside) \
                        or any(score < c.inside_ratio * d["score"] for d in inside) \
                        or (t.kind == "squat" and not self._squat_explains(resid, i)):
                    blocked[b][:, max(0, i0 - sep // 2):i0 + sep // 2 + 1] = True
                    continue
                if not long_band:
                    conf, alt = self._kind_confidence(bank, zb, t, i, e, var_w)
                taken.append({"bank": b, "t": t, "i": i, "score": score, "conf": conf, "alt": alt, "w": w_ar,
                              "snr": float(np.sqrt(e / var_w)) if long_band else score, "var": var_w})
                trial = self._refit(z, taken)
                if abs(taken[-1]["beta"]) * 1e3 < c.min_amplitude_mm:
                    # significant but too shallow to report (a neighbour's misfit): never taken
                    taken.pop()
                    for d in taken:
                        d["contrib"], d["beta"], d["squat"] = d["prev"]
                    blocked[b][j, max(0, i0 - sep // 2):i0 + sep // 2 + 1] = True
                    continue
                resid = trial
        # only defects that can be reported ([lo, hi), a sub-sample shift of at most 1.5 dx) or can
        # overlap one there (half the sum of two lengths: at most the longest shape) are recorded
        reach = self._reach
        out = [d for d in (self._record(rail, x, z, resid, d) for d in taken
                           if lo - reach <= x[d["i"]] < hi + reach) if d is not None]
        # a shape no template fits, overlapping one that fits, is that defect's misfit
        typed = [d for d in out if d["kind"] != "other"]
        return [d for d in out if lo <= d["chainage_m"] < hi and (d["kind"] != "other" or not any(
            abs(d["chainage_m"] - e["chainage_m"]) < 0.5 * (d["length_m"] + e["length_m"]) for e in typed))]

    def _refit(self, z: np.ndarray, taken: list[dict]) -> np.ndarray:
        """Fit the newest taken defect together with those of its bank whose extents overlap
        it (the others keep their fits), each on the profile less every other defect's
        fitted contribution; returns the raw residual z − Σ contributions. Squats: the
        wheel-envelope fit (``_squat_fit``), one at a time; the rest: joint least squares
        on the bank's whitened window (span from the bank's longest shape)."""
        new = taken[-1]
        grp = [d for d in taken if d["bank"] == new["bank"] and abs(d["i"] - new["i"]) * self.dx
               < 0.5 * (d["t"].length_m + new["t"].length_m) + self.cfg.separation_m]
        for d in taken:
            d.setdefault("contrib", np.zeros(z.size))
            d["prev"] = (d["contrib"], d.get("beta", 0.0), d.get("squat"))
        total = sum((d["contrib"] for d in taken), np.zeros(z.size))
        bank = self.banks[new["bank"]]
        if new["t"].kind == "squat":
            for d in grp:
                own = z - (total - d["contrib"])
                if d["t"].resolved:
                    d["squat"] = self._squat_fit(own, d["i"])
                    a, L, sh, _ = d["squat"]
                    d["beta"], d["contrib"] = a, self._envelope_at(a, L, d["i"], sh, z.size)
                else:
                    d["beta"] = self._sample_depth(own, d["i"])
                    d["contrib"] = d["beta"] * self._raw(d["t"], d["i"], z.size)
                total = sum((e["contrib"] for e in taken), np.zeros(z.size))
            return z - total
        rest = z - (total - sum((d["contrib"] for d in grp), np.zeros(z.size)))
        zb0 = self._memo(bank.filtfilt, rest)
        half = self._whiten_half(max(t.length_m for t in bank.templates))   # as the GLS search's whitener
        # the whitener of the background, not of the defects: fitted on the window less the
        # group's fit, after a first fit with that of the window as it is
        bg = zb0
        for k in range(2):
            w_ar = self._memo(self._whitener, bg, half)
            cols = [self._placed(self._memo(bank.template, d["t"].kind, d["t"].length_m, w_ar), d["i"], z.size)
                    for d in grp]
            nz = [np.flatnonzero(col) for col in cols]
            a0, a1 = min(n[0] for n in nz), max(n[-1] for n in nz) + 1
            G = np.column_stack([col[a0:a1] for col in cols])
            zw = self._memo.get(bank.whiten, zb0, w_ar)          # the whole window's, if whitened already
            zw = zw[a0:a1] if zw is not None else bank.whiten(zb0, w_ar, (a0, a1))
            # near-collinear shapes cannot trade huge depths: singular values below 5 % dropped
            beta = np.linalg.lstsq(G, zw, rcond=0.05)[0]
            if k == 0:                                 # the background for the second fit's whitener
                fitted = sum((float(b) * self._raw(d["t"], d["i"], z.size) for d, b in zip(grp, beta)),
                             np.zeros(z.size))
                bg = self._memo(bank.filtfilt, rest - fitted)
        for d, b in zip(grp, beta):
            d["beta"] = float(b)
            d["contrib"] = d["beta"] * self._raw(d["t"], d["i"], z.size)
        return z - sum((d["contrib"] for d in taken), np.zeros(z.size))

    def _squat_explains(self, own: np.ndarray, i: int) -> bool:
        """Whether a squat explains the profile around sample i better than the shortest
        weld or a kink (a slope change within ±1 sample of i: a dipped joint's ends and
        centre), which also have energy in the squats' band: residuals of the
        least-squares fits, a straight line free, over ±0.25 m."""
        n = int(round(0.25 / self.dx))
        a0, a1 = max(0, i - n), min(own.size, i + n + 1)
        Q = np.linalg.qr(np.column_stack([np.ones(a1 - a0), np.arange(a1 - a0)]))[0]
        seg = own[a0:a1] - Q @ (Q.T @ own[a0:a1])

        def resid(m: np.ndarray) -> float:
            m = m - Q @ (Q.T @ m)
            return float(seg @ seg - (seg @ m) ** 2 / max(m @ m, 1e-300))
        c = self.cfg
        rivals = [self._raw(_Template("weld", min(c.weld_lengths_m), np.zeros(1), 1.0), i, own.size)[a0:a1]]
        u = np.arange(a0, a1) - i
        rivals += [np.maximum(0.0, u - k).astype(float) for k in (-1, 0, 1)]     # kinks at i - 1, i, i + 1
        if self.squats_resolved:
            a, L, sh, _ = self._squat_fit(own, i)
            squat = self._envelope_at(a, L, i, sh, own.size)[a0:a1]
        else:
            squat = np.zeros(a1 - a0)
            squat[i - a0] = -1.0
        return resid(squat) < min(resid(m) for m in rivals)

    def _sample_depths(self, own: np.ndarray) -> np.ndarray:
        """At every sample, the profile below the straight line through the samples 2–4 grid
        steps either side (on a grid that resolves squats, 40–60 mm either side): that line
        at the centre is the neighbours' mean (symmetric), so this is one FIR. An
        unresolved short dip's depth: the grid's sample of the wheel's path."""
        return np.convolve(own, self._depth_fir(), mode="same")

    def _depth_fir(self) -> np.ndarray:
        """``_sample_depths``' FIR: the neighbours' mean less the sample (made once)."""
        if self._depth_h is not None:
            return self._depth_h
        k0, k1 = (2, 5) if not self.squats_resolved else (int(0.04 / self.dx), int(0.06 / self.dx) + 1)
        h = np.zeros(2 * k1 - 1)
        h[k1 - 1 + np.r_[-np.arange(k0, k1), np.arange(k0, k1)]] = 1.0 / (2 * (k1 - k0))
        h[k1 - 1] -= 1.0
        h.flags.writeable = False
        self._depth_h = h
        return h

    def _sample_depth(self, own: np.ndarray, i: int) -> float:
        return float(self._sample_depths(own[max(0, i - 20):i + 21])[min(i, 20)])

    def _envelope_at(self, a_m: float, length_m: float, i: int, shift_m: float, n: int) -> np.ndarray:
        """The wheel envelope of a cosine dip (a, λ) centred at sample i + shift, n samples."""
        depth, length, u, table = _envelope_table(self.wheel_radius_m)
        k, j = int(np.argmin(np.abs(depth - a_m))), int(np.argmin(np.abs(length - length_m)))
        h = int(u[-1] / self.dx)
        a0, a1 = max(0, i - h), min(n, i + h + 1)
        out = np.zeros(n)
        out[a0:a1] = np.interp((np.arange(a0, a1) - i) * self.dx - shift_m, u, table[k, j])
        return out

    def _squat_fit(self, own: np.ndarray, i: int) -> tuple[float, float, float, float]:
        """A squat seen through the wheel: the cosine dip (depth a, length λ) whose wheel
        envelope (the path of a wheel of radius R over it, as the axle box sees it) best
        fits the profile within ±``SQUAT_FIT_HALF_M`` of sample i, a straight line and a
        sub-sample shift free. Returns (a m, λ m, centre offset m, envelope depth m)."""
        n = int(round(SQUAT_FIT_HALF_M / self.dx))
        a0, a1 = max(0, i - n), min(own.size, i + n + 1)
        xs = (np.arange(a0, a1) - i) * self.dx
        seg = own[a0:a1]
        depth, length, u, table = _envelope_table(self.wheel_radius_m)
        Q = np.linalg.qr(np.column_stack([np.ones_like(xs), xs]))[0]   # the local straight line
        d = seg - Q @ (Q.T @ seg)
        best = (np.inf, 0, 0.0)
        flat = table.reshape(-1, u.size)
        for sh in np.linspace(-1.5 * self.dx, 1.5 * self.dx, 13):
            q = np.clip((xs - sh - u[0]) / (u[1] - u[0]), 0, u.size - 1.001)     # linear interpolation
            k0 = q.astype(int)
            M = flat[:, k0] * (1 - (q - k0)) + flat[:, k0 + 1] * (q - k0)
            # ‖P(d − m)‖² with P = I − QQᵀ, elementwise (no BLAS call per model)
            r = ((d[None, :] - M) ** 2).sum(axis=1) - ((M * Q[:, 0]).sum(axis=1) ** 2
                                                       + (M * Q[:, 1]).sum(axis=1) ** 2)
            m = int(np.argmin(r))
            if r[m] < best[0]:
                best = (r[m], m, sh)
        _, m, sh = best
        k, j = divmod(m, length.size)
        return float(depth[k]), float(length[j]), float(sh), float(-flat[m].min())

    def _raw(self, t: _Template, i: int, n: int) -> np.ndarray:
        """The unit-depth shape of t centred at sample i, in an array of n."""
        h = _shape(t.kind, t.length_m, self.dx)
        out = np.zeros(n)
        k = h.size // 2
        a0, a1 = max(0, i - k), min(n, i + k + 1)
        out[a0:a1] = h[k - (i - a0): k + (a1 - i)]
        return out

    @staticmethod
    def _placed(t: _Template, i: int, n: int) -> np.ndarray:
        """Template t centred at sample i in an array of n (zero outside)."""
        out = np.zeros(n)
        h = t.g.size // 2
        a0, a1 = max(0, i - h), min(n, i + h + 1)
        out[a0:a1] = t.g[h - (i - a0): h + (a1 - i)]
        return out

    def _record(self, rail: str, x: np.ndarray, z: np.ndarray, resid: np.ndarray, d: dict) -> dict | None:
        c = self.cfg
        bank, t, i, beta = self.banks[d["bank"]], d["t"], d["i"], d["beta"]
        own_raw = resid + d["contrib"]                     # this defect's signal (others removed)
        a_mm = beta * 1e3                                   # the template is a unit dip: depth > 0
        if abs(a_mm) < c.min_amplitude_mm:
            return None
        w = d.get("w")                                      # the long band's whitener, else curvature
        zb_own = self._memo(bank.filtfilt, own_raw)
        own = self._memo(bank.whiten, zb_own, w)
        if w is not None:
            t = self._memo(bank.template, t.kind, t.length_m, w)
        # sub-grid centre: a parabola through the explained-energy peak
        xi = x[i]
        if 0 < i < x.size - 1:
            y0, y1, y2 = (self._project(own, t, k)[0] for k in (i - 1, i, i + 1))
            den = y0 - 2 * y1 + y2
            if den < 0:
                xi += float(np.clip(0.5 * (y0 - y2) / den, -1, 1)) * self.dx
        fit = _fit(own, t, i)
        if w is not None:
            # the shape test in the bank's curvature whitening too: the GLS whitener (zero-phase, spanning
            # the longest shape) spreads a short weld's energy over ±that span, where background dilutes it
            fit = max(fit, _fit(bank.whiten(zb_own), bank.template(t.kind, t.length_m), i))
            h = t.g.size // 2
            a0, a1 = max(0, i - h), min(own.size, i + h + 1)
            seg, gg = own[a0:a1], t.g[h - (i - a0): h + (a1 - i)]
            r = seg - (seg @ gg) / (gg @ gg) * gg
            d["chi"] = float(r @ r / (r.size * d["var"]))
        length_m, seen_mm = float(t.length_m), a_mm
        if d.get("squat"):                                  # the wheel envelope's fit
            _, length_m, shift, seen = d["squat"]
            xi, seen_mm = float(x[i] + shift), seen * 1e3
            fit = max(fit, c.min_fit)                       # the envelope, not the cosine, is its shape
        # no template's shape: too little of the local energy explained, or (welds and joints) a
        # whitened residual well above the window's noise (a step or kink, not a dip)
        kind = t.kind if fit >= c.min_fit and d.get("chi", 0.0) <= c.max_misfit else "other"
        if kind == "other" and (d["score"] < c.unknown_factor * c.threshold or fit < c.min_other_fit
                                or (w is not None and d["snr"] < c.unknown_factor * c.gls_threshold)):
            return None                                    # no shape fits: it must stand out more
        if any(e["rail"] == rail and abs(e["chainage_m"] - xi) < 0.5 * self.dx for e in self.defects[-20:]):
            return None                                    # reported by the neighbour window already
        conf = d["conf"] if kind != "other" else 0.0
        alt = (d["alt"] if conf < 0.9 else None) if kind != "other" else t.kind
        return {"chainage_m": float(xi), "rail": rail, "kind": kind, "amplitude_mm": a_mm,
                "length_m": length_m, "seen_mm": seen_mm, "score": d["score"], "fit": fit,
                "snr": d["snr"], "chi": d.get("chi", 0.0),
                "confidence": conf, "alt_kind": alt or "", "resolved": bool(t.resolved),
                "level": self.limits.level(kind, abs(a_mm))}


SQUAT_FIT_HALF_M = 0.06


@lru_cache(maxsize=4)
def _envelope_table(radius_m: float, step_m: float = 5e-4, half_m: float = 0.1
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Wheel envelopes of cosine dips on a (depth, length) grid: the grey dilation of the
    dip by the wheel's circle, h(x) = max_ξ [z(ξ) + √(R² − (x − ξ)²)] − R (rail/roughness.py
    draws squats the same way). Returns (depths m, lengths m, u m, table[depth, length, u] m)."""
    depth = np.geomspace(0.05e-3, 2.0e-3, 36)
    length = np.arange(0.015, 0.0901, 0.0025)
    u = np.arange(-int(half_m / step_m), int(half_m / step_m) + 1) * step_m
    off = np.arange(-int(0.05 / step_m), int(0.05 / step_m) + 1) * step_m   # ±50 mm of wheel: > 2 mm deep
    circle = np.sqrt(radius_m ** 2 - off ** 2) - radius_m
    from scipy.ndimage import grey_dilation           # only when a squat is fitted (start-up)
    table = np.empty((depth.size, length.size, u.size))
    for j, L in enumerate(length):
        shape = np.where(np.abs(u) < L / 2, -0.5 * (1 + np.cos(2 * np.pi * u / L)), 0.0)
        for k, a in enumerate(depth):
            table[k, j] = grey_dilation(a * shape, structure=circle, mode="constant", cval=0.0)
    return depth, length, u, table


def _far(s: int, reach: np.ndarray) -> np.ndarray:
    """Shifts −s … s (rows) beyond each length's half-reach (columns): the GLS search's excluded
    centres (one mask per kind, made once)."""
    key = (s, reach.tobytes())
    m = _FAR.get(key)
    if m is None:
        m = _FAR[key] = np.abs(np.arange(-s, s + 1)[:, None]) > reach[None, :]
    return m


_FAR: dict = {}


class _Kept:
    """Samples along the last axis from grid index ``g_begin`` on (the stream screen's
    correlations: rows, filters, samples; the profiles: rails, samples), in a buffer with room
    to append: the samples no later window needs are dropped by moving a start, and the kept
    ones are moved to a new buffer only when it is full (every few windows), not concatenated
    anew at every window or call. What was appended is never written again (views of it stay
    valid)."""

    def __init__(self, g_begin: int, C: np.ndarray):
        self.g_begin, self.buf, self.i0, self.i1 = g_begin, C, 0, C.shape[-1]

    @property
    def C(self) -> np.ndarray:
        return self.buf[..., self.i0:self.i1]

    @property
    def size(self) -> int:
        return self.i1 - self.i0

    @property
    def g_end(self) -> int:
        return self.g_begin + self.i1 - self.i0

    def drop_before(self, g: int) -> None:
        k = min(max(0, g - self.g_begin), self.i1 - self.i0)
        self.i0 += k
        self.g_begin += k

    def append(self, new: np.ndarray) -> None:
        n = new.shape[-1]
        if self.i1 + n > self.buf.shape[-1]:
            kept = self.i1 - self.i0
            buf = np.empty(self.buf.shape[:-1] + (4 * (kept + n),), self.buf.dtype)
            buf[..., :kept] = self.buf[..., self.i0:self.i1]
            self.buf, self.i0, self.i1 = buf, 0, kept
        self.buf[..., self.i1:self.i1 + n] = new
        self.i1 += n


class _Memo:
    """A function's results on one window, reused when it is called again with arguments equal to
    earlier ones (arrays: the same object or equal bit for bit; the rest: equal): the matching
    pursuit filters and whitens the same profile several times (a window with one defect: its
    refit's first whitener is that of the window as it came). Results are shared, never modified."""

    def __init__(self):
        self._items: list[tuple] = []

    def __call__(self, fn, *args):
        r = self.get(fn, *args)
        if r is None:
            r = fn(*args)
            self._items.append((fn, args, r))
        return r

    def put(self, fn, args: tuple, result) -> None:
        """fn(*args) is result (computed elsewhere, equal bit for bit)."""
        if self.get(fn, *args) is None:
            self._items.append((fn, args, result))

    def get(self, fn, *args):
        """fn's result on these arguments if it was computed, else None."""
        for f, a, r in self._items:
            if f == fn and len(a) == len(args) and all(_same(u, v) for u, v in zip(a, args)):
                return r
        return None


def _same(u, v) -> bool:
    if isinstance(u, np.ndarray) or isinstance(v, np.ndarray):
        return u is v or (isinstance(u, np.ndarray) and isinstance(v, np.ndarray) and u.shape == v.shape
                          and u.dtype == v.dtype and bool(np.array_equal(u, v)))
    return type(u) is type(v) and u == v


def _fir_part(z: np.ndarray, w: np.ndarray, a0: int, a1: int) -> np.ndarray:
    """``np.convolve(z, w, mode="same")[a0:a1]``, computing only those outputs where the FIR lies
    inside z (the same dot product per output as the whole convolution: equal bit for bit)."""
    k = w.size // 2
    if w.size % 2 and z.size >= w.size and k <= a0 < a1 <= z.size - k:
        return np.convolve(z[a0 - k:a1 + k], w, mode="valid")
    return np.convolve(z, w, mode="same")[a0:a1]


@lru_cache(maxsize=64)
def _whitener_grid(nfft: int, half: int) -> tuple[np.ndarray, np.ndarray]:
    """The whitener's frequency grid (cycles per sample, nfft) and its Hann taper (2·half + 1),
    read-only."""
    freq, taper = np.fft.rfftfreq(nfft), np.hanning(2 * half + 3)[1:-1]
    freq.flags.writeable = taper.flags.writeable = False
    return freq, taper


@lru_cache(maxsize=4096)
def _fft_length(n: int) -> int:
    """The smallest 2^a · 3^b ≥ n: an FFT length pocketfft does fast (a power of two
    alone can be nearly twice n)."""
    best = 1 << max(0, int(n - 1).bit_length())
    p3 = 1
    while p3 < best:
        p2 = p3 << max(0, int(np.ceil(np.log2(n / p3))))
        best = min(best, p2)
        p3 *= 3
    return best


def _median_rows(a: np.ndarray, scratch: bool = False) -> np.ndarray:
    """``np.median(a, axis=-1, keepdims=True)`` to the last bit (the middle element, or the
    mean of the two middle ones, of one partition), without np.median's overhead: the
    detector takes four medians of short windows per window and rail. One partition at the
    upper middle; the lower middle is the largest element below it. ``scratch``: a is a
    C-contiguous array of the caller's own, partitioned in place."""
    n = a.shape[-1]
    k = n // 2
    p = a if scratch else np.array(a, order="C")
    p.partition(k, axis=-1)
    if n % 2:
        return p[..., k:k + 1]
    return (p[..., :k].max(axis=-1, keepdims=True) + p[..., k:k + 1]) / 2


def _mad_rows(a: np.ndarray) -> np.ndarray:
    """MAD along the last axis, keepdims: ``_median_rows(np.abs(a - _median_rows(a)))``, the
    deviations made from the median's own contiguous, partitioned copy (a median does not
    depend on the order: the same values to the last bit) and partitioned in one scratch array."""
    p = np.array(a, order="C")
    d = p - _median_rows(p, scratch=True)
    np.abs(d, out=d)
    return _median_rows(d, scratch=True)


def _robust_var(z: np.ndarray) -> float:
    """(1.4826 · MAD)²: the variance of z's bulk, untouched by a few defects."""
    return float((1.4826 * _mad_rows(z)[0]) ** 2)


def _fit(zb: np.ndarray, t: _Template, i: int) -> float:
    """The share of the local (whitened, band-passed) energy the scaled template explains."""
    h = t.g.size // 2
    a0, a1 = max(0, i - h), min(zb.size, i + h + 1)
    seg, gg = zb[a0:a1], t.g[h - (i - a0): h + (a1 - i)]
    cc = float(seg @ gg)
    return float(cc * cc / (gg @ gg) / max(seg @ seg, 1e-300))


def _similar(t1: _Template, i1: int, t2: _Template, i2: int) -> float:
    """Normalised correlation |<g1, g2>| / (‖g1‖ ‖g2‖) of two placed templates."""
    n = t1.g.size + t2.g.size + abs(i1 - i2) + 2
    base = min(i1, i2) - t1.g.size // 2 - t2.g.size // 2 - 1
    a = DefectDetector._placed(t1, i1 - base, n)
    b = DefectDetector._placed(t2, i2 - base, n)
    return float(abs(a @ b) / np.sqrt(t1.energy * t2.energy))


def _corr_at(zb: np.ndarray, g: np.ndarray, i: int) -> float:
    """Σ zb(i + u) g(u), g centred (odd length), zero outside zb."""
    h = g.size // 2
    a0, a1 = max(0, i - h), min(zb.size, i + h + 1)
    return float(zb[a0:a1] @ g[h - (i - a0): h + (a1 - i)])
