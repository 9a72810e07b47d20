"""Chainage from the data: the wheelbase as a ruler for the odometry.

The wheelsets of a rail run over the same rail at fixed distances d_j behind
the leading one (vehicle YAML). The rear wheel j of a pair meets at time t
the rail point the front wheel i met at t − τ, so

    ∫_{t−τ}^{t} v(t') dt' = d_j − d_i                                       (the ruler)

and the delay τ between the two wheels' roughness estimates, found by
cross-correlation in time, measures the train's mean speed over [t − τ, t]
whatever the odometry says. The true speed is smooth (a train's jerk is
bounded); a tachometer's is not (wheel slide and slip, a worn wheel's scale).

How:
- Signals: each wheel's roughness estimate r_j(t) (the DKF's, before any
  mapping), differenced over ``diff_samples`` (a band-pass: a sharp peak, no
  long-wavelength drift).
- Measurements: every ``measure_cells`` × ``cell_s`` of data, for each pair of wheels of a rail
  (six per rail on the reference car, baselines 2.5–19.9 m), the last
  ``window_s`` of the rear wheel is correlated (Pearson) with the front
  wheel's signal around the expected delay (d / v_odo ± ``search`` the first
  time, then ± ``track_samples`` around this pair's last delay); the peak is
  refined by a parabola (sub-sample). Peaks under ``min_corr`` are dropped, as
  are delays beyond ``max_delay_s`` (very low speed). A kept delay τ is a
  linear equation in the speed, piecewise constant on cells of ``cell_s``:
      d = (1/W) ∫_window ∫_{t−τ}^{t} v dt' dt = Σ_c a_c v_c,       σ = ``delay_sigma_m``
- Fusion with the odometry: each cell also has the odometry's mean speed
  v_odo,c, read as v_c ≈ v_odo,c / k̂ with σ = ``odom_sigma_rel`` · v (k̂ the
  odometry's scale, the median of v_odo / v over the last ``scale_cells``
  measured cells) and a Huber weight, so that a slide or slip — the odometry
  contradicted by the ruler — is outvoted, and where the ruler is silent
  (standstill, dead channels) the scaled odometry carries on. The speed is
  smooth: v_{c+1} − 2 v_c + v_{c−1} ~ N(0, ``smooth_mps``²).
- Solved as least squares in information form over a fixed lag (a Kalman
  smoother on [chainage, speed] in batch form): a cell is final once no later
  measurement can reach it (lag = window + ``max_delay_s``), then frozen.

Chainage: the odometry gives it at the start and at every fix (a message with
0 ≤ pose.covariance[0] < ``fix_variance_m2``: taken as it is); in between,
s(t) = s_fix + ∫_{t_fix}^{t} v dt. Corrected messages (stamp, s, v) are
released in stamp order once their cell is final: the corrected odometry lags
the data by about window + max delay (≈ 1.5 s). An odometry with covariance 0
everywhere (an exact one: every simulated bag before issue 13) is a fix at
every message and passes through unchanged; its scale is still measured.

Determinism: every step is triggered by the data time reached by both the
samples and the odometry, and uses only data up to that time, so the node and
``estimate`` release the same corrected odometry whatever the interleaving.
"""
from __future__ import annotations

import bisect
import math
from array import array
from dataclasses import dataclass

import numpy as np

from ..detection.filters import median        # np.median without its import of numpy.ma

SOLVE_EVERY = 2           # cells between two fits (cells are frozen in groups of this many, or per point)
WINDOW_POINTS = 16        # quadrature points of the window average


@dataclass
class ChainageConfig:
    enabled: bool = True
    fix_variance_m2: float = 0.01   # pose.covariance[0] below this (and ≥ 0): a position fix
    cell_s: float = 0.1             # speed cells
    measure_cells: int = 1          # a measurement point every this many cells (the ends of cells N, 2N, …)
    window_s: float = 0.4           # correlation window of the rear wheel
    max_delay_s: float = 1.0        # longest delay measured (the longest baseline down to ~72 km/h)
    search: float = 0.3             # first search: delay within d / v_odo × (1 ± search)
    track_samples: int = 6          # later searches: ± this around the pair's last delay
    diff_samples: int = 5           # the correlated signal: r(t) − r(t − diff)
    min_corr: float = 0.7           # Pearson correlation a peak needs
    delay_sigma_m: float = 0.003    # σ of one measured delay, as a distance
    odom_sigma_rel: float = 0.01    # σ of the odometry's speed after scaling, relative
    smooth_mps: float = 0.02        # σ of the speed's second difference per cell
    huber: float = 2.0              # Huber threshold of the odometry residuals (σ)
    scale_cells: int = 100          # cells of the running median scale k̂
    warn_scale: float = 0.005       # |scale error| above this: WARN
    slide_threshold: float = 0.02   # a cell whose odometry departs from the ruler by this: slide/slip
    min_speed_mps: float = 1.0      # below this the ruler is not used
    speed_sigma_rel: float = 2e-4   # relative error of the fused distance between fixes (T1, T2: < 1.5e-4)


def _after(first, x: np.ndarray) -> np.ndarray:
    """x shifted one on: each element's predecessor, ``first`` for the first."""
    return np.concatenate([np.array([first], x.dtype), x[:-1]])


class _Columns:
    """Parallel arrays appended at the end and dropped from the front, amortised O(1) a message
    (the odometry, the queue of messages to release, the wheels' signals); each column is an
    attribute. A column is a dtype, or (dtype, width) for rows of that many."""

    def __init__(self, **dtypes):
        self._names = list(dtypes)
        self._a = {k: np.zeros((64, *dt[1:]) if isinstance(dt, tuple) else 64, dt[0] if isinstance(dt, tuple) else dt)
                   for k, dt in dtypes.items()}
        self._lo = self._hi = 0
        self._views()

    def _views(self) -> None:
        for k, a in self._a.items():
            setattr(self, k, a[self._lo:self._hi])

    def __len__(self) -> int:
        return self._hi - self._lo

    def _room(self, n: int) -> None:
        if self._hi + n > self._a[self._names[0]].shape[0]:
            live = self._hi - self._lo
            for k, a in self._a.items():
                new = np.zeros((max(64, 2 * (live + n)), *a.shape[1:]), a.dtype)
                new[:live] = a[self._lo:self._hi]
                self._a[k] = new
            self._lo, self._hi = 0, live

    def extend(self, *cols) -> None:
        n = len(cols[0])
        self._room(n)
        for k, col in zip(self._names, cols):
            self._a[k][self._hi:self._hi + n] = col
        self._hi += n
        self._views()

    def append(self, *vals) -> None:
        self._room(1)
        for k, x in zip(self._names, vals):
            self._a[k][self._hi] = x
        self._hi += 1
        self._views()

    def drop(self, k: int) -> None:
        self._lo += k
        self._views()


class ChainageFusion:
    """Raw odometry and the wheels' roughness estimates in; corrected odometry out, in stamp order."""

    def __init__(self, wheel_delay_m: np.ndarray, wheel_rail: list[str], fs_Hz: float,
                 config: ChainageConfig | None = None):
        self.cfg = config or ChainageConfig()
        c = self.cfg
        self.fs = float(fs_Hz)
        self.delay = np.asarray(wheel_delay_m, float)
        self.pairs: list[tuple[int, int, float]] = []
        for rail in dict.fromkeys(wheel_rail):
            cols = sorted((j for j, r in enumerate(wheel_rail) if r == rail), key=lambda j: self.delay[j])
            for a in range(len(cols)):
                for b in range(a + 1, len(cols)):
                    self.pairs.append((cols[a], cols[b], float(self.delay[cols[b]] - self.delay[cols[a]])))
        # the pairs as arrays (front wheel, rear wheel, baseline m): every pair is searched in one pass
        self._pi = np.array([p[0] for p in self.pairs], np.int64)
        self._pj = np.array([p[1] for p in self.pairs], np.int64)
        self._pd = np.array([p[2] for p in self.pairs], float)
        self.n_wheels = self.delay.size
        self.n_win = int(round(c.window_s * self.fs))
        self.n_maxlag = int(round(c.max_delay_s * self.fs))
        self.lag_cells = int(np.ceil((c.window_s + c.max_delay_s) / c.cell_s)) + 1
        self._every = max(1, int(c.measure_cells))           # cells between two measurement points
        self._fit_points = max(1, SOLVE_EVERY // self._every)  # measurement points between two fits
        self.t0: int | None = None        # stamp of cell 0's start: the first odometry message
        # raw odometry: stamps (also as s·1e9 since t0, exact: ``_xi``'s abscissa) and ξ, the odometry
        # distance, continuous across fixes
        self._odo = _Columns(t=np.int64, tf=float, q=float)
        self._last_sv = (0.0, 0.0)
        # messages not yet released: stamp, chainage, speed, whether a fix
        self._queue = _Columns(t=np.int64, s=float, v=float, fix=bool)
        self._anchor: tuple[float, int] | None = None            # (s_fix, t_fix)
        # cells and normal equations of the open ones (information form)
        # the final cells, compact (8 bytes a cell and figure: an hour is 36 000 cells): the fused
        # speed and the odometry's mean speed over the cell
        self.cell_v_mps = array("d")
        self.cell_v_odo_mps = array("d")
        self._ratios = array("d")         # v_odo / v of the measured final cells (scale)
        self._recent: list[float] = []    # the last scale_cells of them, sorted (the fits' running median)
        self._cum = array("d", [0.0])     # ∫ v dt at the cells' starts
        self._lam = np.zeros((64, 64))
        self._eta = np.zeros(64)
        self._cnt = np.zeros(64, np.int64)
        self._top = -1
        self._next_point: int | None = None
        self._smooth: dict[tuple[int, int], tuple] = {}   # the smoothness prior's matrices per (open, prev) cells
        self._vo_kept = (0, 0, None)      # cells k0 … k1 − 1 whose odometry speeds one _measure_points keeps (or None)
        self._wpts = np.arange(WINDOW_POINTS) + 0.5
        self._steps = np.arange(self.n_win + self.n_maxlag + 1)
        self._steps_f, self._steps_nw = self._steps.astype(float), self._steps * self.n_wheels
        # the running sums of the signals and their squares: of the front wheels only (column _fcol[i])
        self._fronts = np.array(sorted(set(self._pi.tolist())), np.int64)   # np.unique's; it imports numpy.ma
        self._fcol = np.zeros(self.n_wheels, np.int64)
        self._fcol[self._fronts] = np.arange(self._fronts.size)
        self._steps_nf = self._steps * self._fronts.size
        self._fcol_l = self._fcol.tolist()
        self._csum = np.zeros((2, 0))
        self._sig_flat = self._win_flat = self._step_flat = np.zeros(0)
        self._win_row = 0
        self._sum_at: dict[tuple[int, int, int], np.ndarray] = {}
        self.measurements = 0
        self.rejected = 0
        self.fixes = 0
        self.max_correction_m = 0.0
        self.fix_residual_max_m: float | None = None   # largest |fix − corrected chainage|
        self.fix_log: list[tuple[float, float]] = []
        self.released_log: list | None = None   # set to a list to keep every corrected message (tests, bench)
        self.reset_signals()

    # ------------------------------------------------------------- inputs
    def reset_signals(self) -> None:
        """Forget the wheels' signals (a filter restart); odometry, cells and scale stay."""
        self._sig = _Columns(t=np.int64, r=(float, self.n_wheels), v=(bool, self.n_wheels))
        self._st, self._sr, self._sv = self._sig.t, self._sig.r, self._sig.v
        # each pair's track: whether its last search found the peak, that lag (samples) and its drift rate
        self._trk_has = [False] * len(self.pairs)
        self._trk_lag = [0.0] * len(self.pairs)
        self._trk_rate = [0.0] * len(self.pairs)

    def add_odometry(self, stamp_ns: int, chainage_m: float, speed_mps: float, variance_m2: float = 0.0
                     ) -> list[tuple[int, float, float]]:
        """One raw odometry message; returns the corrected messages now final (stamp, s, v)."""
        odo = self._odo
        if len(odo) and stamp_ns <= odo.t[-1]:
            return []
        fix = 0.0 <= variance_m2 < self.cfg.fix_variance_m2
        if not len(odo):
            q, fix = 0.0, True                              # the start gives the chainage
            if self.t0 is None:
                self.t0 = int(stamp_ns)
        else:
            ps, pv = self._last_sv
            if fix:                                         # a fix resets the odometer: bridge with the speeds
                q = float(odo.q[-1]) + 0.5 * (pv + speed_mps) * (int(stamp_ns) - int(odo.t[-1])) * 1e-9
            else:
                q = float(odo.q[-1]) + (chainage_m - ps)
        self._last_sv = (float(chainage_m), float(speed_mps))
        if fix and (not self.fix_log or variance_m2 > 0 or self.fix_log[-1][1] > 0):
            self.fix_log.append((float(chainage_m), max(float(variance_m2), 0.0)))
        odo.append(int(stamp_ns), float(int(stamp_ns) - self.t0), q)
        self._queue.append(int(stamp_ns), float(chainage_m), float(speed_mps), fix)
        self._advance()
        return self._release(final=False)

    def add_odometry_many(self, stamps_ns: np.ndarray, chainage_m: np.ndarray, speed_mps: np.ndarray,
                          variance_m2: np.ndarray | None = None) -> list[tuple[int, float, float]]:
        """Raw odometry messages in arrival order, as ``add_odometry`` one after the other would
        take them (the same corrected messages, in one vectorised pass where no measurement
        point falls between them); returns the corrected messages now final (stamp, s, v)."""
        st = np.asarray(stamps_ns, np.int64)
        s, v = np.asarray(chainage_m, float), np.asarray(speed_mps, float)
        var = np.zeros(st.size) if variance_m2 is None else np.asarray(variance_m2, float)
        if not st.size:
            return []
        prev = self._odo.t[-1] if self._odo.t.size else np.iinfo(np.int64).min
        keep = st > np.maximum.accumulate(_after(prev, st))         # not after the last one kept: ignored
        if not keep.all():
            st, s, v, var = st[keep], s[keep], v[keep], var[keep]
            if not st.size:
                return []
        fix = (0.0 <= var) & (var < self.cfg.fix_variance_m2)
        first = not self._odo.t.size
        if first:
            fix[0] = True                                   # the start gives the chainage
            if self.t0 is None:
                self.t0 = int(st[0])
        ps, pv = self._last_sv
        pt = st[0] if first else self._odo.t[-1]
        # ξ: a fix resets the odometer (bridged with the speeds), else the odometer's step
        step = np.where(fix, 0.5 * (_after(pv, v) + v) * (st - _after(pt, st)) * 1e-9, s - _after(ps, s))
        if first:
            step[0] = 0.0
        q = np.cumsum(np.concatenate([[0.0 if first else self._odo.q[-1]], step]))[1:]
        self._last_sv = (float(s[-1]), float(v[-1]))
        self._log_fixes(s[fix], var[fix])
        out: list[tuple[int, float, float]] = []
        i = 0
        while i < st.size:
            k = self._next_trigger(st, i)               # the message whose arrival runs a measurement point
            if k > i:                                   # the ones before it: nothing to measure
                self._append(st[i:k], q[i:k], s[i:k], v[i:k], fix[i:k])
                out += self._release(final=False)
            if k < st.size:
                self._append(st[k:k + 1], q[k:k + 1], s[k:k + 1], v[k:k + 1], fix[k:k + 1])
                self._advance()
                out += self._release(final=False)
            i = k + 1
        if self._head_ns() is not None:
            self._trim()
        return out

    def add_signals(self, stamps_ns: np.ndarray, r_m: np.ndarray, valid: np.ndarray
                    ) -> list[tuple[int, float, float]]:
        """Per-wheel roughness estimates (L × wheels, m) at their stamps; returns corrected odometry now final."""
        if np.size(stamps_ns):
            self._sig.extend(stamps_ns, r_m, valid)
            self._st, self._sr, self._sv = self._sig.t, self._sig.r, self._sig.v
            self._advance()
            if self.t0 is None:
                self._trim()
        return self._release(final=False)

    def flush(self) -> list[tuple[int, float, float]]:
        """End of data (or a restart): every waiting message, with the speed estimated so far."""
        self._solve(final_upto=None)
        return self._release(final=True)

    # ------------------------------------------------------------ outputs
    def scale(self, last: int | None = None) -> float:
        """k̂: the odometry's reading per true metre (median over measured final cells)."""
        ratios = self._ratios if last is None else self._ratios[-last:]
        if not ratios:
            return float("nan")
        return median(np.asarray(ratios, float))

    def scale_error(self) -> float:
        """ε: the odometry reads (1 + ε) × the distance run (median over the whole run so far)."""
        return self.scale() - 1.0

    def slides(self) -> list[dict]:
        """Stretches where the odometry departs from the ruler by more than slide_threshold."""
        k = self.scale()
        if not np.isfinite(k):
            return []
        v, v_odo = np.frombuffer(self.cell_v_mps), np.frombuffer(self.cell_v_odo_mps)
        moving = v > self.cfg.min_speed_mps
        with np.errstate(divide="ignore", invalid="ignore"):
            dev = np.where(moving, v_odo / (k * np.where(moving, v, 1.0)) - 1.0, 0.0)
        dev = np.where(np.isfinite(dev), dev, 0.0)
        off = np.abs(dev) > self.cfg.slide_threshold
        edges = np.flatnonzero(np.diff(np.r_[False, off, False].astype(np.int8)))
        out = []
        for a, b in zip(edges[::2].tolist(), edges[1::2].tolist()):      # runs of cells off the ruler
            peak = float(dev[a + int(np.argmax(np.abs(dev[a:b])))])
            out.append({"from_s": a * self.cfg.cell_s, "to_s": b * self.cfg.cell_s, "peak": peak})
        return [{"from_s": round(o["from_s"], 3), "to_s": round(o["to_s"], 3),
                 "peak_speed_error": float(o["peak"]), "kind": "slide" if o["peak"] < 0 else "slip"} for o in out]

    def chainage_sigma_m(self, chainage_m: float) -> float:
        """σ of the corrected chainage at a chainage: the last fix before it (its σ) plus the
        speed's relative error (``speed_sigma_rel``) over the distance run since."""
        before = [f for f in self.fix_log if f[0] <= chainage_m]
        s_fix, var = before[-1] if before else (self.fix_log[0] if self.fix_log else (chainage_m, 0.0))
        return float(np.hypot(np.sqrt(max(var, 0.0)), self.cfg.speed_sigma_rel * abs(chainage_m - s_fix)))

    def summary(self) -> dict:
        eps = self.scale_error()
        return {"odometry_scale_error": eps, "odometry_scale_error_recent": self.scale(self.cfg.scale_cells) - 1.0,
                "warn": bool(np.isfinite(eps) and abs(eps) > self.cfg.warn_scale),
                "measurements": self.measurements, "measurements_rejected": self.rejected,
                "fixes": self.fixes, "cells": len(self.cell_v_mps), "slides": self.slides(),
                "max_correction_m": self.max_correction_m,
                "fix_residual_max_m": self.fix_residual_max_m}

    # ---------------------------------------------------------- internals
    def _head_ns(self) -> int | None:
        """Data time both streams have reached."""
        if not self._odo.t.size or not self._st.size:
            return None
        return min(int(self._odo.t[-1]), int(self._st[-1]))

    def _cell_start(self, c: int) -> int:
        return self.t0 + int(round(c * self.cfg.cell_s * 1e9))

    def _cell_starts(self, c: np.ndarray) -> np.ndarray:
        """``_cell_start`` of many cells (the same rounding)."""
        return self.t0 + np.rint(c * self.cfg.cell_s * 1e9).astype(np.int64)

    def _xi(self, t_ns) -> np.ndarray:
        """ξ at the stamps, linear between messages (the stamps since t0 are whole in float64, so the
        interpolation is the same whatever the origin)."""
        return np.interp((np.asarray(t_ns, np.int64) - self.t0).astype(float), self._odo.tf, self._odo.q)

    def _append(self, st: np.ndarray, q: np.ndarray, s: np.ndarray, v: np.ndarray, fix: np.ndarray) -> None:
        """Messages kept: the raw odometry and the queue of those to release."""
        self._odo.extend(st, (st - self.t0).astype(float), q)
        self._queue.extend(st, s, v, fix)

    def _log_fixes(self, s: np.ndarray, var: np.ndarray) -> None:
        """The fixes' chainage and variance (``chainage_sigma_m``): every one with a variance, and
        of a run of exact ones (variance 0) only the first."""
        if not s.size:
            return
        prev_var = np.concatenate([[self.fix_log[-1][1] > 0 if self.fix_log else True], var[:-1] > 0])
        take = prev_var | (var > 0)
        self.fix_log += list(zip(s[take].tolist(), np.maximum(var[take], 0.0).tolist()))

    def _next_trigger(self, st: np.ndarray, i: int) -> int:
        """The first of the messages st[i:] whose arrival lets the data reach the next
        measurement point (st.size if none does)."""
        if not self._st.size:
            return st.size
        nxt = self._cell_start(self._next_point if self._next_point is not None else self._every)
        if int(self._st[-1]) < nxt:
            return st.size
        return i + int(np.searchsorted(st[i:], nxt))

    def _advance(self) -> None:
        """Run every measurement point (cell end) the data reach."""
        head = self._head_ns()
        if head is None:
            return
        if self._next_point is None:
            self._next_point = self._every
        if self._cell_start(self._next_point) <= head:
            self._measure_points(*self._points_upto(self._next_point, head))
        self._trim()

    def _points_upto(self, m0: int, head: int) -> tuple[np.ndarray, np.ndarray]:
        """The measurement points m0, m0 + N, … (N = ``measure_cells``) whose cell starts are at or
        before head, and those starts."""
        k = max((int((head - self.t0) * 1e-9 / self.cfg.cell_s) - m0) // self._every + 3, 1)
        while True:
            ms = m0 + self._every * np.arange(k)
            starts = self._cell_starts(ms)
            n = int(np.searchsorted(starts, head, side="right"))
            if n < k:
                return ms[:n], starts[:n]
            k *= 2

    def _measure_points(self, ms: np.ndarray, t_end: np.ndarray) -> None:
        """Measure at the points ms (cell starts t_end) in turn, fitting every SOLVE_EVERY cells (at
        every point when they are that far apart): what does
        not depend on the pairs' tracks (the windows, the odometry's speed, the signals' steps and
        running sums) for all of them at once."""
        c = self.cfg
        h = c.diff_samples
        st = self._st
        sig = self._sr[h:] - self._sr[:-h]                 # r(t) − r(t − h); sig[k] belongs to sample k + h
        ok = self._sv[h:] & self._sv[:-h]
        bad = None if ok.all() else np.vstack([np.zeros((1, ok.shape[1]), np.int64), np.cumsum(~ok, axis=0)])
        front = sig[:, self._fronts] if self._fronts.size < self.n_wheels else sig
        csum = np.zeros((2, sig.shape[0] + 1, front.shape[1]))
        np.cumsum(front, axis=0, out=csum[0, 1:])
        np.cumsum(front * front, axis=0, out=csum[1, 1:])
        self._csum = csum.reshape(2, -1)                   # [Σ x, Σ x²] from the first row, flat per row
        end = np.searchsorted(st, t_end, side="right") - 1
        a = end - self.n_win + 1
        full = (a >= 0) & (end > a) & (end < st.size)       # no full window: a slow rate, the start
        # the signals flat (row-major: sample, wheel), and over the rear windows from row r0 on their
        # steps sig[k + 1] − sig[k] (the rear's linear interpolation x0 + w·(x1 − x0) takes them as they are)
        self._sig_flat = sig.reshape(-1)
        if full.any():
            r0, r1 = max(int(a[full].min()) - h, 0), int(end[full].max()) + 1 - h     # (a − h < 0: no front)
            self._win_row = r0
            self._win_flat, self._step_flat = sig[r0:r1].reshape(-1), (sig[r0 + 1:r1] - sig[r0:r1 - 1]).reshape(-1)
        ai, ei = np.minimum(np.maximum(a, 0), st.size - 1), np.minimum(np.maximum(end, 0), st.size - 1)
        dt = (st[ei] - st[ai]) * 1e-9 / (end - a)
        full &= ~(np.abs(dt * self.fs - 1.0) > 0.01)       # a hole inside the window
        xi = self._xi(np.concatenate([st[ai], st[ei]]))
        with np.errstate(divide="ignore", invalid="ignore"):     # the points without a full window: unused
            v_odo = (xi[ms.size:] - xi[:ms.size]) / ((end - a) * dt)
        if bad is None:
            rear_ok = [[True] * self.n_wheels] * ms.size
        else:
            rear_ok = (bad[np.maximum(end + 1 - h, 0)] - bad[np.where(full, a - h, 0)] == 0).tolist()
        t_a, t_b = ((st[ai] - self.t0) * 1e-9).tolist(), ((st[ei] - self.t0) * 1e-9).tolist()
        # the odometry's mean speed over every cell this call's fits can reach (the open ones up to the
        # last point or the highest cell measured: no odometry comes in meanwhile), worked out once
        self._vo_kept = (len(self.cell_v_mps), max(int(ms[-1]), self._top) + 2, None)
        found = []                                         # measurements not yet in the normal equations
        for p, (m, full_p, a_p, end_p, dt_p, v_p) in enumerate(zip(ms.tolist(), full.tolist(), a.tolist(),
                                                                   end.tolist(), dt.tolist(), v_odo.tolist())):
            if full_p:
                found += self._measure(a_p, end_p, dt_p, v_p, rear_ok[p], sig.shape[0], bad, (t_a[p], t_b[p]))
            self._next_point = m + self._every
            if (m // self._every) % self._fit_points == 0:
                if found:
                    self._add_measurements(np.array(found))
                    found = []
                self._solve(final_upto=m - self.lag_cells)
        if found:
            self._add_measurements(np.array(found))
        self._vo_kept = (0, 0, None)

    def _measure(self, a: int, end: int, dt: float, v_odo: float, rear_ok: list, n_sig: int,
                 bad: np.ndarray | None, t_ab: tuple) -> list:
        """Correlate every pair over the rear window a…end (sample indices; ``n_sig``: the
        differenced signals' length, ``bad`` the running count of their invalid samples per wheel,
        None when all are valid; ``rear_ok`` whether each wheel is valid over the window, ``t_ab``
        its ends in s), all pairs in one pass; the measurements found (``_add_measurements``' rows)."""
        c = self.cfg
        h, ts, n_max_lag = c.diff_samples, c.track_samples, self.n_maxlag
        p_c = 0.5 * (a + end)                                  # window centre (sample index)
        has, lag0, rate0 = self._trk_has, self._trk_lag, self._trk_rate
        self._trk_has = [False] * len(has)                     # every track is taken: kept where found again
        slow = bool(v_odo < c.min_speed_mps)
        st, t0, ok_rear = self._st, self.t0, rear_ok
        # each pair's search: lags lo…hi (d / v_odo ± search the first time, then ± track_samples around
        # its last lag), and the rear window on the warped time u = p − rate·(p − p_c) (the delay drifts
        # across the window when the speed changes, braking: the rear sample p meets the front at
        # p − L − rate·(p − p_c); resampled once on u, the lags L are whole samples again)
        jobs, ints, geo = [], [], []
        nw, nf, fcol, rear0 = self.n_wheels, self._fronts.size, self._fcol_l, (a - h - self._win_row) * self.n_wheels
        for q, (i, j, d) in enumerate(self.pairs):
            if has[q]:
                r0 = round(lag0[q])
                lo_lag, hi_lag, rate = r0 - ts, r0 + ts, rate0[q]
            elif slow:
                continue
            else:
                lo_lag = math.floor(d / (v_odo * (1 + c.search)) / dt)
                hi_lag = math.ceil(d / (v_odo * max(1 - c.search, 0.1)) / dt)
                rate = 0.0
            if lo_lag < 1:
                lo_lag = 1
            if hi_lag > n_max_lag:
                hi_lag = n_max_lag
            if hi_lag - lo_lag < 2 or not ok_rear[j]:          # no window (standstill, a gap), an invalid rear
                continue
            k0, k1 = math.ceil(a - rate * (a - p_c)), math.floor(end - rate * (end - p_c))
            f0, f1 = k0 - hi_lag, k1 - lo_lag + 1
            s0, n = f0 - h, k1 - k0 + 1
            if n < 2 or s0 < 0 or f1 - h > n_sig or st[s0] < t0:
                continue
            if bad is not None and bad[f1 - h, i] - bad[s0, i] != 0:
                continue
            # the batch: per pair (q, lags hi … hi − span, the rear's length, its rate) and its numpy
            # columns: the rear's length and start in the flat signals, the front's start in them and
            # in their running sums, n·fronts; the rear's start u − p_c and 1 − rate
            jobs.append((q, hi_lag, hi_lag - lo_lag, n, rate))
            ints += (n, rear0 + j, s0 * nw + i, s0 * nf + fcol[i], n * nf)
            geo += (k0 - p_c, 1.0 - rate)
        if not jobs:
            return []
        span = jobs[0][2]
        if all(jb[2] == span for jb in jobs):
            return self._correlate(jobs, ints, geo, has, lag0, a, p_c, dt, t_ab)
        rows = []                                              # as many lags: one batch (the tracked pairs)
        for s_ in sorted({jb[2] for jb in jobs}):
            sel = [k for k, jb in enumerate(jobs) if jb[2] == s_]
            rows += self._correlate([jobs[k] for k in sel], [x for k in sel for x in ints[5 * k:5 * k + 5]],
                                    [x for k in sel for x in geo[2 * k:2 * k + 2]], has, lag0, a, p_c, dt, t_ab)
        rows.sort(key=lambda r: r[-1])
        return rows

    def _correlate(self, jobs: list, ints: list, geo: list, had: list, lags: list, a: int, p_c: float,
                   dt: float, t_ab: tuple) -> list:
        """Pearson correlation of a batch of pairs (``_measure``'s jobs: pair q, lags hi … hi − span,
        the rear's n samples from k0 on warped by its rate; ``ints``, ``geo``: their numpy columns,
        flat; ``had``, ``lags``: the tracks before) over as many lags: the peak, refined by a
        parabola, tracked and kept where it is clear (module docstring). The peaks kept as
        ``_add_measurements``' rows: the rear window's ends ``t_ab``, τ s, rate, baseline m (and the
        pair, last, where the batch is one of several)."""
        P, span = len(jobs), jobs[0][2]
        cols = np.array(ints, np.int64).reshape(P, 5)          # n, rear, front, front's sums, n·fronts
        g = np.array(geo).reshape(P, 2)                         # k0 − p_c, 1 − rate
        ns = [jb[3] for jb in jobs]
        n_min, n_max = min(ns), max(ns)
        nw = self.n_wheels
        sig = self._sig_flat
        # the rear at uk = k0…k1: sample position p = p_c + (uk − p_c) / (1 − rate), linear between
        # samples; p ≥ a up to rounding (k0 ≥ a − rate·(a − p_c)): the index truncated is ≥ 0
        pos = g[:, 0:1] + self._steps_f[:n_max]
        pos /= g[:, 1:2]
        pos += p_c
        pos -= a
        i0 = pos.astype(np.int64)
        np.minimum(i0, self.n_win - 2, out=i0)
        pos -= i0                                               # the weight of the next sample
        i0 *= nw
        i0 += cols[:, 1:2]
        rear = self._step_flat.take(i0)
        rear *= pos
        rear += self._win_flat.take(i0)
        if n_min == n_max:
            rear -= (rear.sum(axis=1) / n_max)[:, None]
        else:                                                  # shorter windows (a sample or two): zero beyond
            n = cols[:, 0]
            tail = rear[:, n_min:]
            beyond = self._steps[n_min:n_max] >= n[:, None]
            np.copyto(tail, 0.0, where=beyond)
            rear -= (rear.sum(axis=1) / n)[:, None]
            np.copyto(tail, 0.0, where=beyond)
        # the front, and its sums and sums of squares over each lag's window (running sums)
        at = cols[:, 2:3] + self._steps_nw[:n_max + span]
        if max(ints[2::5]) + (n_max + span - 1) * nw >= sig.size:      # past a shorter window's front: unused
            np.minimum(at, sig.size - 1, out=at)
        front = sig.take(at)
        view = np.ndarray((P, span + 1, n_max), float, front, 0, (front.strides[0], 8, 8))
        num = np.einsum("pkn,pn->pk", view, rear)                                  # index k ↔ lag hi − k
        at = cols[:, 3:4, None] + (self._sum_steps(span, n_min, n_max)[0] if n_min == n_max else
                                   self._sum_steps(span, n_min, n_max)[cols[:, 0] - n_min])
        f = self._csum.take(at, axis=1)                         # [Σ, Σ²], pair, [lo, hi], lag
        f = f[:, :, 1] - f[:, :, 0]
        var_f = f[1] - f[0] ** 2 / (n_max if n_min == n_max else n[:, None])
        rho = num / np.sqrt(np.maximum(var_f * np.einsum("pn,pn->p", rear, rear)[:, None], 1e-300))
        out = []
        c = self.cfg
        c_rate = self._every * c.cell_s * self.fs                 # samples between two measurement points
        min_corr, has, lag_now, rate_now, pairs = c.min_corr, self._trk_has, self._trk_lag, self._trk_rate, self.pairs
        t_a, t_b = t_ab
        for (q_, hi_, _, _, rate_), rr, k in zip(jobs, rho.tolist(), rho.argmax(axis=1).tolist()):
            y1 = rr[k]
            if y1 < min_corr or k == 0 or k == span:
                self.rejected += 1
                continue
            y0, y2 = rr[k - 1], rr[k + 1]
            den = y0 - 2 * y1 + y2
            frac = 0.5 * (y0 - y2) / den if den < 0 else 0.0
            lag = hi_ - k - frac
            rate_now[q_] = min(max((lag - lags[q_]) / c_rate, -0.1), 0.1) if had[q_] else 0.0
            has[q_], lag_now[q_] = True, lag
            out.append([t_a, t_b, lag * dt, rate_, pairs[q_][2], q_])
        return out

    def _sum_steps(self, span: int, n0: int, n1: int) -> np.ndarray:
        """The running sums' offsets of a front window of n0…n1 samples at lags 0…span: [its start,
        its end] × lag, per n (kept per span, n0 and n1)."""
        key = (span, n0, n1)
        if key not in self._sum_at:
            lo = self._steps_nf[:span + 1]
            self._sum_at[key] = np.stack([np.stack([lo, lo + n * self._fronts.size]) for n in range(n0, n1 + 1)])
        return self._sum_at[key]

    def _add_measurements(self, rows: np.ndarray) -> None:
        """Add the rows Σ_c a_c v_c = d (per row: its rear window [t_a, t_b], the delay τ at the
        window's centre, its drift rate s/s, the baseline d; then the pair, unused) to the normal equations."""
        c = self.cfg
        t_a, t_b = rows[:, 0:1], rows[:, 1:2]
        ts = t_a + self._wpts * ((t_b - t_a) / WINDOW_POINTS)                          # (rows, points)
        tau, rate, d = rows[:, 2:3], rows[:, 3:4], rows[:, 4]
        lo_t = ts - (tau + rate * (ts - 0.5 * (t_a + t_b)))
        c0 = int(np.floor(lo_t.min() / c.cell_s))
        c1 = int(np.floor(ts.max() / c.cell_s))
        edges = np.arange(c0, c1 + 2) * c.cell_s
        ov = np.minimum(ts.T[:, :, None], edges[1:]) - np.maximum(lo_t.T[:, :, None], edges[:-1])  # points, rows, cells
        np.maximum(ov, 0.0, out=ov)
        A = ov.sum(axis=0) / WINDOW_POINTS                                             # (rows, cells)
        first = len(self.cell_v_mps)
        if c0 < first:                                    # final cells are known: to the right-hand side
            k = min(first - c0, A.shape[1])
            known = np.frombuffer(self.cell_v_mps[max(c0, 0):max(c0 + k, 0)])
            if known.size < k:                            # before cell 0: no speed
                known = np.concatenate([np.zeros(k - known.size), known])
            d = d - A[:, :k] @ known
            A, c0 = A[:, k:], c0 + k
            if not A.shape[1]:
                return
        lo, n = c0 - first, A.shape[1]
        self._grow(lo + n)
        w = 1.0 / c.delay_sigma_m ** 2
        self._lam[lo:lo + n, lo:lo + n] += w * (A.T @ A)
        self._eta[lo:lo + n] += w * (A.T @ d)
        self._cnt[lo:lo + n] += (A > 0).sum(axis=0)
        self._top = max(self._top, c0 + n - 1)
        self.measurements += A.shape[0]

    def _grow(self, n: int) -> None:
        if n > self._lam.shape[0]:
            g = n - self._lam.shape[0] + 32
            self._lam = np.pad(self._lam, ((0, g), (0, g)))
            self._eta = np.pad(self._eta, (0, g))
            self._cnt = np.pad(self._cnt, (0, g))

    def _odom_speed(self, c0: int, n: int) -> np.ndarray:
        """The odometry's mean speed over cells c0 … c0 + n − 1 (m/s): of the cells ``_measure_points``
        worked out for its fits where they are among them (the same odometry, the same figures)."""
        k0, k1, kept = self._vo_kept
        if k0 <= c0 and c0 + n <= k1:
            if kept is None:                                   # the first fit of the batch works them out
                self._vo_kept = k0, k1, (kept := self._odom_speed_of(k0, k1 - k0))
            return kept[c0 - k0:c0 - k0 + n]
        return self._odom_speed_of(c0, n)

    def _odom_speed_of(self, c0: int, n: int) -> np.ndarray:
        """The odometry's mean speed over cells c0 … c0 + n − 1 (m/s), from the odometry."""
        edges = np.rint(np.arange(c0, c0 + n + 1) * self.cfg.cell_s * 1e9)    # _cell_starts − t0 (ns)
        tf = self._odo.tf
        q = np.interp(edges, tf, self._odo.q)
        v = np.diff(q) / (np.diff(edges) * 1e-9)
        return np.where((edges[1:] <= tf[-1]) & (edges[:-1] >= tf[0]), v, np.nan)

    def _smoothness(self, n: int, n_prev: int) -> tuple:
        """The speed's second differences over n_prev final cells and n open ones: their
        information matrix on the open cells, and the maps from the final cells' speeds to the
        right-hand side (the same for every fit of that size: kept)."""
        key = (n, n_prev)
        if key not in self._smooth:
            rows = n + n_prev
            D = (np.eye(rows, k=0) - 2 * np.eye(rows, k=1) + np.eye(rows, k=2))[:max(rows - 2, 0)]
            D_open = D[:, n_prev:]
            ws = np.full(D.shape[0], self.cfg.smooth_mps ** -2)
            self._smooth[key] = (D_open.T @ (D_open * ws[:, None]), D[:, :n_prev], D_open.T, ws)
        return self._smooth[key]

    def _solve(self, final_upto: int | None) -> None:
        """Fit the open cells; freeze cells up to ``final_upto`` (None: every cell the data reached)."""
        c = self.cfg
        first = len(self.cell_v_mps)
        if final_upto is None:
            head = self._head_ns()
            if head is None:
                head = int(self._odo.t[-1]) if len(self._odo) else None
            if head is None or self.t0 is None:
                return
            top = max(self._top, int(np.floor((max(head, int(self._odo.t[-1])) - self.t0) * 1e-9 / c.cell_s)))
        else:
            if final_upto < first:
                return
            top = max(final_upto, self._top)
        n = top - first + 1
        if n <= 0:
            return
        self._grow(n)
        v_odo = self._odom_speed(first, n)
        k_hat = self._recent_scale()
        prior = v_odo / k_hat                                  # the odometry, scaled
        sp = np.maximum(c.odom_sigma_rel * np.abs(prior), 0.05) ** -2
        known = np.isfinite(prior)                             # beyond the odometry: a faint pull to the last speed
        if not known.all():
            fill = self.cell_v_mps[-1] if first else float(np.nanmean(prior)) if known.any() else 0.0
            prior, sp = np.where(known, prior, fill), np.where(known, sp, 1e-6)
        # smoothness: second differences, the first ones against the last final cells
        prev = self.cell_v_mps[-2:].tolist()
        S, D_prev, D_open_T, ws = self._smoothness(n, len(prev))
        dz = -D_prev @ np.array(prev) if prev else np.zeros(D_prev.shape[0])
        lam_S = self._lam[:n, :n] + S
        rhs = self._eta[:n] + D_open_T @ (ws * dz)
        diag = lam_S.reshape(-1)[::n + 1]                       # a view of the diagonal
        lam_diag = diag.copy()
        M, wp, hub = lam_S, sp, None                           # the first pass: every Huber weight 1 (sp · 1)
        for _ in range(8):                                     # IRLS: Huber on the odometry residuals
            np.add(lam_diag, wp, out=diag)
            v = np.linalg.solve(M, rhs + wp * prior)
            res = np.abs(v - prior) * np.sqrt(sp)
            if hub is None:
                if not (res > c.huber).any():                  # every weight stays 1: converged
                    break
                hub = np.ones(n)
            new = np.where(res > c.huber, c.huber / np.maximum(res, 1e-12), 1.0)
            if np.all(np.abs(new - hub) <= 1e-6 + 1e-3 * np.abs(hub)):     # np.allclose(new, hub, 1e-3, 1e-6)
                break
            hub = new
            wp = sp * hub
        k = n if final_upto is None else final_upto - first + 1
        cum = self._cum[-1]
        for vi, vo, nm in zip(v[:k].tolist(), v_odo[:k].tolist(), self._cnt[:k].tolist()):
            self.cell_v_mps.append(vi)
            self.cell_v_odo_mps.append(vo)
            if nm > 0 and vi > c.min_speed_mps and math.isfinite(vo):
                self._ratios.append(vo / vi)                   # scale(): kept as the cells freeze
                self._keep_recent(vo / vi)
            cum = cum + vi * c.cell_s
            self._cum.append(cum)
        # the frozen cells leave the normal equations: their coupling goes to the right-hand side
        # (beyond the highest cell measured every entry is 0: only the block up to it moves)
        self._eta[k:] -= self._lam[k:, :k] @ v[:k]
        live = min(max(self._top - first + 1, k), self._lam.shape[0])
        self._lam[:live - k, :live - k] = self._lam[k:live, k:live]
        self._lam[live - k:live, :live], self._lam[:live, live - k:live] = 0.0, 0.0
        self._eta[:live - k], self._eta[live - k:live] = self._eta[k:live].copy(), 0.0
        self._cnt[:live - k], self._cnt[live - k:live] = self._cnt[k:live].copy(), 0

    def _keep_recent(self, ratio: float) -> None:
        """A new ratio into the sorted last ``scale_cells`` (the oldest leaves)."""
        n = self.cfg.scale_cells
        if n <= 0:
            return
        if len(self._recent) >= n:
            old = self._ratios[-n - 1]
            del self._recent[bisect.bisect_left(self._recent, old)]
        bisect.insort(self._recent, ratio)

    def _recent_scale(self) -> float:
        """``scale(scale_cells)`` from the running sorted window (the same median), 1 before any."""
        r, n = self._recent, len(self._recent)
        if self.cfg.scale_cells <= 0:
            k = self.scale(self.cfg.scale_cells)
            return 1.0 if not np.isfinite(k) else k
        if not n:
            return 1.0
        return r[n // 2] if n % 2 else (r[n // 2 - 1] + r[n // 2]) / 2.0

    def _distance(self, t_ns: np.ndarray) -> np.ndarray:
        """∫ v dt from cell 0's start to t over the final cells (the last one's speed beyond)."""
        x = (np.asarray(t_ns, np.int64) - self.t0) * 1e-9
        ci = np.floor(x / self.cfg.cell_s).astype(np.int64)
        v, cum = np.frombuffer(self.cell_v_mps), np.frombuffer(self._cum)
        nc = v.size
        cc = np.clip(ci, 0, nc - 1)
        inside = cum[cc] + v[cc] * (x - ci * self.cfg.cell_s)
        beyond = cum[nc] + v[-1] * (x - nc * self.cfg.cell_s)
        return np.where(ci < 0, x * v[0], np.where(ci < nc, inside, beyond))

    def _speed(self, t_ns: np.ndarray) -> np.ndarray:
        ci = np.floor((np.asarray(t_ns, np.int64) - self.t0) * 1e-9 / self.cfg.cell_s).astype(np.int64)
        return np.frombuffer(self.cell_v_mps)[np.clip(ci, 0, len(self.cell_v_mps) - 1)]

    def _release(self, final: bool) -> list[tuple[int, float, float]]:
        """The queue's messages now final, in order: a fix as it came (it anchors the chainage), the
        others at the anchor plus the fused distance since; the first one not final stops it."""
        if not len(self._queue):
            return []
        nc = len(self.cell_v_mps)
        if not final and not self._queue.fix[0] and not (nc > 0 and self._queue.t[0] < self._cell_start(nc)):
            return []                                  # the first one waits: all do
        if len(self._queue) <= 4:
            return self._release_few(final, nc)
        t, s, v, fix = self._queue.t, self._queue.s, self._queue.v, self._queue.fix
        in_final = (t < self._cell_start(nc)) if nc > 0 else np.zeros(t.size, bool)
        stop = np.flatnonzero(~fix & ~in_final) if not final else np.zeros(0, np.int64)
        L = int(stop[0]) if stop.size else t.size
        if L == 0:
            return []
        t, s, v, fix, in_final = t[:L], s[:L], v[:L], fix[:L], in_final[:L]
        # each message's anchor: the last fix before it (the one before the queue for the first ones)
        before = _after(-1, np.maximum.accumulate(np.where(fix, np.arange(L), -1)))
        s_out, v_out = s.copy(), v.copy()
        corrected = ~fix & (nc > 0)
        check = fix & in_final & ((before >= 0) | (self._anchor is not None))
        use = corrected | check
        if use.any():
            a_s0, a_t0 = self._anchor if self._anchor is not None else (0.0, 0)
            a_s = np.where(before >= 0, s[np.maximum(before, 0)], a_s0)[use]
            a_t = np.where(before >= 0, t[np.maximum(before, 0)], a_t0)[use]
            sc = np.full(L, np.nan)
            sc[use] = a_s + self._distance(t[use]) - self._distance(a_t)
            if check.any():
                r = float(np.max(np.abs(s[check] - sc[check])))
                self.fix_residual_max_m = r if self.fix_residual_max_m is None else max(self.fix_residual_max_m, r)
            if corrected.any():
                self.max_correction_m = max(self.max_correction_m, float(np.max(np.abs(sc[corrected] - s[corrected]))))
                s_out[corrected] = sc[corrected]
                v_out[corrected] = self._speed(t[corrected])
        last_fix = np.flatnonzero(fix)
        if last_fix.size:
            self._anchor = (float(s[last_fix[-1]]), int(t[last_fix[-1]]))
            self.fixes += last_fix.size
        self._queue.drop(L)
        out = list(zip(t.tolist(), s_out.tolist(), v_out.tolist()))
        if self.released_log is not None:
            self.released_log += out
        return out

    def _release_few(self, final: bool, nc: int) -> list[tuple[int, float, float]]:
        """``_release`` message by message (a short queue: the node's)."""
        out = []
        qu = self._queue
        t_final = self._cell_start(nc) if nc > 0 else None
        for t, s, v, fix in zip(qu.t.tolist(), qu.s.tolist(), qu.v.tolist(), qu.fix.tolist()):
            in_final = t_final is not None and t < t_final
            if fix:
                if self._anchor is not None and in_final:
                    r = abs(s - self._corrected1(t))
                    self.fix_residual_max_m = r if self.fix_residual_max_m is None else max(self.fix_residual_max_m, r)
                self._anchor = (s, t)
                self.fixes += 1
                out.append((t, s, v))
            elif in_final or (final and nc > 0):
                sc = self._corrected1(t)
                self.max_correction_m = max(self.max_correction_m, abs(sc - s))
                out.append((t, sc, float(self._speed(np.array([t]))[0])))
            elif final:                                        # nothing measured at all: as it came
                out.append((t, s, v))
            else:
                break
        qu.drop(len(out))
        if self.released_log is not None:
            self.released_log += out
        return out

    def _corrected1(self, t_ns: int) -> float:
        """The corrected chainage at one stamp (``_release``'s, for one message)."""
        s_fix, t_fix = self._anchor
        d = self._distance(np.array([t_ns, t_fix], np.int64))
        return float(s_fix + d[0] - d[1])

    def _trim(self) -> None:
        """Keep the samples the next measurement points need and the odometry the open cells need."""
        if self.t0 is None:                              # no odometry yet: only the newest can ever be used
            keep = self.n_win + self.n_maxlag + self.cfg.diff_samples + 8
            if self._st.size > keep:
                self._sig.drop(self._st.size - keep)
                self._st, self._sr, self._sv = self._sig.t, self._sig.r, self._sig.v
            return
        if self._next_point is None:
            return
        # samples older than the next measurement point's window and longest delay are not needed
        # (counted back from that point, not from the newest sample: samples may run ahead of the odometry)
        need = self.n_win + self.n_maxlag + self.cfg.diff_samples + 8
        first = int(self._st.searchsorted(self._cell_start(self._next_point), side="right")) - need
        drop = min(first, self._st.size)
        if drop > 0:
            self._sig.drop(drop)
            self._st, self._sr, self._sv = self._sig.t, self._sig.r, self._sig.v
        ot = self._odo.t
        if ot.size > 4:
            last = int(ot[-1])
            t_need = min(self._cell_start(len(self.cell_v_mps)), int(self._queue.t[0]) if len(self._queue) else last,
                         int(self._st[0]) if self._st.size else last)
            i = int(ot.searchsorted(t_need)) - 2
            if i > 0:
                self._odo.drop(i)
