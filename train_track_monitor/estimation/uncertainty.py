"""σ that means what it says: the uncertainty of the fused profile in the band it claims.

The DKF's posterior (≈ 5e-8 m) only says how well the filter knows its own
input given its own model; the real error of the profile in the scored band
(1–70 m) is ~100 µm. Measured against the truth on S0–S6, F1–F6 and T1–T4
(bench/coverage.py), that error has two parts, and σ has a term for each:

1. The drift high-pass's own error (fusion.py). The published profile is
   p = H r̄, H the causal 2nd-order high-pass at λ_c = 1000 m, so its error
   in the band holds −BP((1 − H) r̄): a causal high-pass turns the phase of
   every wave by ≈ √2 λ/λ_c (7 % at 50 m, 2.5 % at 18 m), which is 90 % of the
   band error's variance on every scenario (against the high-passed truth
   the error is 0.1–3 % of the band's RMS, against the truth 5–7 %). It is
   known: u = r̄ − p is what the high-pass took away, and σ_hp² its local power in the band.
   BP(u) is taken as b̄ − BP(p), b̄ = Σ ŵ_j BP(r_j) the wheels' consensus in the
   band (below): the same while the fusion weights stay, and where they change
   (a channel leaves or returns: the level is carried over, streaming.py, but
   the wheels' drift slopes differ) it also holds the transient the switch
   leaves in the band (S6, seed 2: 375 µm over 100 m).
2. The wheels' disagreement, once aligned: errors of their own (sensor noise,
   a wheel's dynamics, a misaligned chainage). Each wheel's band-passed
   estimate b_j = BP(r_j), their fused value b̄ = Σ ŵ_j b_j (ŵ the fusion's
   normalised weights), and with n wheels in the fusion
   s² = Σ_j (b_j − b̄)² / (n − 1)   (the unbiased variance of one wheel), of
   which the fused profile carries s² Σ_j ŵ_j² (s² / n with equal weights). Band-passing each wheel before
   differencing keeps a change of the fusion weights (a channel leaving)
   from showing as a step.

    σ² = MS_E(½(g² + (g′/k)²)) + MS_W(s² Σ ŵ_j²) + ``floor_m``²,   g = BP(u),
                                           k² = MS_L(g′²) / MS_L(g²)

The first term is the local power of g = BP(u) taken from its envelope: for
a wave A sin(kx), g² + (g′/k)² = A² at every point, where g² alone drops to
zero twice a wave. k is g's RMS wavenumber over L = ``hp_window_m`` (40 m),
g′ its backward difference. So the mean can be short, E = ``envelope_window_m``
(15 m), and σ follows the error's envelope with less lag than a 40 m mean of
g², the term before: on seed 1 that read 1.14–1.25× the high-pass's error
(RMS), which the estimator's own long-wave error used up on S2 and T1 but
not on T2, where it is a chainage registration of 16–39 mm (200–500 m) that
cancels part of the high-pass's error: coverage 0.996, now 0.983.

Common errors that neither term sees (the model's: a contact stiffness or a
track off by 20–40 % reads 15–25 % off in the 1–3 m band, but that band holds
< 1 % of the 1–70 m variance) are not added: on every scenario they stay
below what 2σ already covers (bench/coverage.py's table, docs/evaluation.md).

BP is a causal 4th-order Butterworth band-pass over the band, one pass: the
scoring's band edges with the smallest delay a causal filter can have there
(σ has to come out with the point; a second pass, the scoring's |B|², doubles
the delay to ≈ 90 m at 40 m wavelengths and σ then arrives after the error
it should cover). MS are means along the chainage (exponential, ``_Mean``),
the spread's over W = ``window_m`` (10 m, 250 points, 3 degrees of freedom
each: ≈ 750 for s²); after a (re)start each is the plain mean of what has
come until the window is full (no start value to forget). Causal, so the
node publishes σ with the profile, and the same as ``estimate``.

Coverage (what σ is for, evaluation/coverage.py): |BP₀(estimate − truth)| ≤ 2σ,
BP₀ the scoring's zero-phase 1–70 m band-pass, for 90–99 % of the points.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..detection import iir as signal   # scipy.signal's filters without importing it (start-up)
from .fusion import wheel_sum

_TINY = 1e-300


class _Filter:
    """scipy's sosfilt along the points of rows, in place: x signals × points, z signals × sections × 2
    (C-contiguous float64): scipy's compiled kernel itself (iir.kernel: bit for bit ``sosfilt``, without
    its argument handling), so σ is the same however the points come (the node's ≈ 10-point blocks
    or estimate's long ones); 1.6 µs for 10 signals of 10 points (a product with the block's impulse
    responses, which this replaced: 3.7 µs, and 1e-15 apart from the kernel)."""

    def __init__(self, sos: np.ndarray):
        self.sos = np.ascontiguousarray(sos, dtype=float)
        self.m = 2 * self.sos.shape[0]

    def __call__(self, x: np.ndarray, z: np.ndarray) -> None:
        """x (…, points), z (…, sections, 2): any leading shape (a stack of signals), C-contiguous."""
        n = x.shape[-1]
        signal.kernel()(self.sos, x.reshape(-1, n), z.reshape(-1, self.m // 2, 2))   # (views: in place)


@dataclass
class UncertaintyConfig:
    enabled: bool = True
    band_m: tuple[float, float] = (1.0, 70.0)   # the band σ claims (the scored bands' union)
    band_order: int = 4                        # Butterworth order of the band-pass (the scoring's)
    window_m: float = 10.0                     # averaging length of the wheels' spread
    hp_window_m: float = 40.0                  # averaging length of the high-pass error's wavenumber
    envelope_window_m: float = 15.0            # averaging length of the high-pass error's envelope
    floor_m: float = 1e-7                      # below any real error
    # a 200 m segment's D1 standard deviation: the D1 gain (std ratio) is within ±3 % on
    # S0–S6, F1–F6, T1–T4 (bench/field.py, bench/trust.py); its ± is twice that
    sd_rel: float = 0.03
    history_m: float = 400.0                   # σ kept behind the newest point, for defects found late
    # a defect's depth: the detected amplitudes' relative error is 2–9 % on S5, T1–T4, F6 (bench/coverage.py
    # --defects); its ± is twice the root sum of this fraction of the depth and the wheels' spread there
    depth_rel: float = 0.05


class _Mean:
    """Means along the chainage of rows of signals, row i over ``n_points[i]`` points: the plain
    mean of what has come for its first n points after a reset, an exponential mean (weight
    a = 1/n) after, y_j = a x_j + (1 − a) y_{j−1}; state kept between blocks. The exponential mean
    is scipy's sosfilt kernel on that one section (lfilter([a], [1, a − 1])), one call per run of
    rows of one weight: the same however the points come (``_Filter``)."""

    def __init__(self, n_points: list[float]):
        self.a = np.minimum(1.0, 1.0 / np.asarray(n_points, float))
        self.n0 = np.ceil(1.0 / self.a).astype(int)
        self._grown = int(self.n0.max())                   # points after which every row is exponential
        self.k, self.m = 0, np.zeros(self.a.size)
        self._sos = [np.array([[a, 0.0, 0.0, 1.0, -(1.0 - a), 0.0]]) for a in self.a]
        # runs of consecutive rows of one weight: one kernel call each (the kernel runs row by row)
        edges = [0] + [i for i in range(1, self.a.size) if self.a[i] != self.a[i - 1]] + [self.a.size]
        self._runs = [(lo, hi, self._sos[lo]) for lo, hi in zip(edges[:-1], edges[1:])]
        self._c = 1.0 - self.a

    def __call__(self, v: np.ndarray) -> np.ndarray:
        """v (rows × points), C-contiguous, is overwritten with its means and returned."""
        n = v.shape[1]
        if self.k < self._grown:                          # a row still in its growing window
            for i in range(self.a.size):
                self._row(i, v[i:i + 1])
        else:
            z = np.zeros((self.a.size, 1, 2))
            z[:, 0, 0] = self._c * self.m                 # the section's state after the last mean: (1 − a) m
            kernel = signal.kernel()
            for lo, hi, sos in self._runs:
                kernel(sos, v[lo:hi], z[lo:hi])
        self.m, self.k = v[:, -1].copy(), self.k + n
        return v

    def _row(self, i: int, v: np.ndarray) -> None:
        n, k = v.shape[1], self.k
        j = min(max(int(self.n0[i]) - k, 0), n)            # points still in the growing window
        if j:
            v[0, :j] = (self.m[i] * k + np.cumsum(v[0, :j])) / (k + np.arange(1, j + 1))
            self.m[i] = v[0, j - 1]
        if j < n:
            w = np.ascontiguousarray(v[:, j:])
            self._ema(i, w)
            v[0, j:] = w[0]

    def _ema(self, i: int, v: np.ndarray) -> None:
        """Rows i, i + 1, … of one weight (v: as many rows, C-contiguous), in place."""
        z = np.zeros((v.shape[0], 1, 2))
        z[:, 0, 0] = (1.0 - self.a[i]) * self.m[i:i + v.shape[0]]
        signal.kernel()(self._sos[i], v, z)


class _History:
    """The spread term of σ (one column per rail) of the points within ``history_m`` behind the
    newest, for defects found late. Rows go into a preallocated array and, while the chainage
    increases, the old ones leave from its front: no copy of the whole history per block. Where
    a block steps back (a stretch restarted behind), the points before the newest − history_m
    are dropped by their chainage, as always."""

    def __init__(self, rails: list[str], capacity: int = 16384):
        self.rails = rails
        self._a = np.zeros((capacity, 1 + len(rails)))
        self.lo = self.hi = 0
        self._sorted = True                                 # the chainage never decreases along the rows

    def add(self, x_m: np.ndarray, spread: dict[str, np.ndarray], history_m: float) -> None:
        live = self._a[self.lo:self.hi]
        if self._sorted:                                   # keep x ≥ newest − history_m: a prefix leaves
            self.lo += int(np.searchsorted(live[:, 0], x_m[-1] - history_m, side="left"))
        else:
            kept = live[live[:, 0] >= x_m[-1] - history_m]
            self._a[:kept.shape[0]] = kept
            self.lo, self.hi = 0, kept.shape[0]
            self._sorted = bool(np.all(np.diff(kept[:, 0]) >= 0))
        if self.hi > self.lo and x_m[0] < self._a[self.hi - 1, 0]:
            self._sorted = False
        k, live_n = x_m.size, self.hi - self.lo
        if self.hi + k > self._a.shape[0]:                # full: the live rows to the front, or grow
            a = np.zeros((max(self._a.shape[0], 2 * (live_n + k)), self._a.shape[1]))
            a[:live_n] = self._a[self.lo:self.hi]
            self._a, self.lo, self.hi = a, 0, live_n
        self._a[self.hi:self.hi + k, 0] = x_m
        for i, rail in enumerate(self.rails):
            self._a[self.hi:self.hi + k, 1 + i] = spread[rail]
        self.hi += k

    def arrays(self) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        live = self._a[self.lo:self.hi]
        return live[:, 0], {rail: live[:, 1 + i] for i, rail in enumerate(self.rails)}


class BandSigma:
    """Per rail: wheels' estimates (aligned), their fusion weights and the published profile in;
    σ of the published profile in the band out (module docstring)."""

    def __init__(self, dx_m: float, rail_cols: dict[str, list[int]], config: UncertaintyConfig | None = None):
        self.cfg = config or UncertaintyConfig()
        c = self.cfg
        self.dx_m = dx_m
        self.band = _Filter(signal.butter(c.band_order, [1.0 / c.band_m[1], 1.0 / c.band_m[0]], btype="bandpass",
                                          fs=1.0 / dx_m, output="sos"))
        self._zi = signal.sosfilt_zi(self.band.sos)                                  # sections × 2, a unit step's
        self.rail_cols = rail_cols
        self._rows: dict[bytes, tuple] = {}          # sigma_rails' same_rows: the weights' forms by their bytes
        self.reset()

    def reset(self) -> None:
        """A new stretch: the filters and means start afresh (the history of σ stays)."""
        self._state: dict[str, dict] = {}
        self._spread = {rail: np.zeros(0) for rail in self.rail_cols}
        if not hasattr(self, "_hist"):
            self._hist = _History(list(self.rail_cols))

    def _start(self, first: np.ndarray) -> dict:
        """Rails' filters in steady state at their first values (rails × (wheels, then the published
        profile)); their means, quantity after quantity (``sigma_rails``' q)."""
        c, dx = self.cfg, self.dx_m
        R = first.shape[0]
        return {"z": np.ascontiguousarray(first[:, :, None, None] * self._zi[None, None]), "g": None,
                "means": _Mean([c.hp_window_m / dx] * (2 * R) + [c.window_m / dx] * R),
                "env": _Mean([c.envelope_window_m / dx] * R)}

    def sigma(self, rail: str, r: np.ndarray, weights: np.ndarray, published: np.ndarray) -> np.ndarray:
        """σ (m) at each point of a rail's block: r (points × wheels of the rail), the fusion's
        weights (0 for a wheel left out), the published (fused, high-passed) profile."""
        return self.sigma_rails((rail,), [r], [weights], [published])[0]

    def sigma_rails(self, rails: tuple[str, ...], r: list[np.ndarray], weights: list[np.ndarray],
                    published: list[np.ndarray], same_rows: bool = False) -> list[np.ndarray]:
        """``sigma`` of several rails' blocks of the same points at once (one stack of signals:
        each rail's σ as ``sigma`` gives it; the rails always come together, their state is one).
        ``same_rows``: each rail's weights are the same at every point (the fusion's usual case: the
        normalised weights made from its first row, the same numbers)."""
        n = published[0].size
        if not n:
            return [np.zeros(0) for _ in rails]
        nw = r[0].shape[1]
        if len(rails) > 1 and any(x.shape[1] != nw for x in r):   # rails of unequal wheel counts: one by one
            return [self.sigma_rails((rl,), [x], [w], [p], same_rows)[0]
                    for rl, x, w, p in zip(rails, r, weights, published)]
        R = len(rails)
        work = np.empty((R, nw + 1, n))                  # rails × signals × points: the kernel's layout, in place
        for i in range(R):
            work[i, :nw] = r[i].T
            work[i, nw] = published[i]
        st = self._state.get(rails)
        if st is None:
            st = self._state[rails] = self._start(work[:, :, 0].copy())
        self.band(work, st["z"])                                                # b_j = BP(r_j), BP(p)
        b, bp = work[:, :nw], work[:, nw]
        if same_rows:                    # one row of weights a rail: its normalised weights made once for it
            key = b"".join(np.asarray(w[:1], float).tobytes() for w in weights)
            made = self._rows.get(key)
            if made is None:
                if len(self._rows) > 16:
                    self._rows.clear()
                W = np.array([w[:1] for w in weights], dtype=float)                 # rails × 1 × wheels
                wn = W.transpose(0, 2, 1) / wheel_sum(W)[:, None, :]
                made = self._rows[key] = (W, wn, bool(W.all()), (wn * wn).sum(axis=1))
            W, wn, all_in, wn2 = made
        else:
            W = np.array(weights, dtype=float)                                      # rails × points × wheels
            wn = W.transpose(0, 2, 1) / wheel_sum(W)[:, None, :]
            all_in, wn2 = bool(W.all()), None
        bbar = (wn * b).sum(axis=1)                                                     # b̄ = Σ ŵ_j b_j
        g = bbar - bp                       # = BP(u) while the weights stay, and the switch's transient
        q = np.empty((3, R, n))                                 # g², g′², s² Σ ŵ_j² (× rails × points)
        np.multiply(g, g, out=q[0])
        q[1, :, 0] = g[:, 0] - (g[:, 0] if st["g"] is None else st["g"])
        np.subtract(g[:, 1:], g[:, :-1], out=q[1, :, 1:])
        q[1] *= q[1] / self.dx_m ** 2
        st["g"] = g[:, -1].copy()
        d2 = (b - bbar[:, None, :]) ** 2                                                # (b_j − b̄)²
        if all_in:                                              # every wheel in (the same sums, fewer steps)
            s2 = d2.sum(axis=1) / max(nw - 1, 1)                                        # s²
            q[2] = s2 * ((wn * wn).sum(axis=1) if wn2 is None else wn2)
        else:
            use = W.transpose(0, 2, 1) > 0
            s2 = (d2 * use).sum(axis=1) / np.maximum(use.sum(axis=1) - 1, 1)
            q[2] = s2 * (wn * wn * use).sum(axis=1)             # var(Σ ŵ_j e_j) = s² Σ ŵ_j² (s²/n, equal weights)
        ms = st["means"](q.reshape(3 * R, n).copy()).reshape(3, R, n)   # MS_L(g²), MS_L(g′²): k² their ratio; MS_W
        env = 0.5 * (q[0] + q[1] * (ms[0] / np.maximum(ms[1], _TINY)))                 # ½(g² + (g′/k)²)
        spread2 = ms[2] + self.cfg.floor_m ** 2
        spread = np.sqrt(spread2)
        for i, rail in enumerate(rails):
            self._spread[rail] = spread[i]                       # the defects' depth σ (``bounds``)
        return list(np.sqrt(st["env"](env) + spread2))

    def bounds(self, x_m: np.ndarray, defects: list[dict], quality: list[dict], chainage_sigma_m
               ) -> tuple[list[dict], list[dict]]:
        """A block's defects and quality segments with their ± (``defect_bounds``, ``quality_bounds``);
        the spread's σ of this block's points (from ``sigma``) is kept for ``history_m``."""
        if x_m.size:
            self._hist.add(x_m, self._spread, self.cfg.history_m)
        if not (defects or quality):                        # (most blocks)
            return defects, quality
        hx, hs = self._hist.arrays()
        return (defect_bounds(defects, hx, hs, chainage_sigma_m, self.dx_m, self.cfg.depth_rel),
                quality_bounds(quality, self.cfg.sd_rel))


def defect_bounds(defects: list[dict], x_m: np.ndarray, spread_m: dict[str, np.ndarray],
                  chainage_sigma_m, dx_m: float, depth_rel: float) -> list[dict]:
    """Each defect with ``depth_pm_mm`` and ``location_pm_m`` (≈ 95 %, 2σ) added.

    Depth: the detector measures a dip against its own surroundings, so the long waves'
    error (the high-pass term of σ) does not reach it; what does is the wheels' own errors
    (the spread term of σ at the defect, its rail, interpolated) and the estimate's gain
    error at short waves, ``depth_rel`` × |depth|: twice their root sum. Location: twice the
    root sum of the chainage's own σ there (``chainage_sigma_m(x)``, from the odometry
    fusion: the last fix's and the speed's) and the detector's grid (dx/√12, a uniform rounding)."""
    out = []
    for d in defects:
        s = float(np.interp(d["chainage_m"], x_m, spread_m[d["rail"]])) if x_m.size else float("nan")
        depth = float(np.hypot(1e3 * s, depth_rel * abs(d["amplitude_mm"])))
        loc = float(np.hypot(chainage_sigma_m(d["chainage_m"]), dx_m / np.sqrt(12.0)))
        out.append({**d, "depth_pm_mm": 2.0 * depth, "location_pm_m": 2.0 * loc})
    return out


def quality_bounds(segments: list[dict], sd_rel: float) -> list[dict]:
    """Each 200 m quality segment with ``left_sd_pm_mm`` / ``right_sd_pm_mm`` (≈ 95 %): the D1
    standard deviation carries the D1 gain's relative error (``UncertaintyConfig.sd_rel``), twice that."""
    return [{**q, "left_sd_pm_mm": 2 * sd_rel * q["left_sd_mm"],
             "right_sd_pm_mm": 2 * sd_rel * q["right_sd_mm"]} for q in segments]
