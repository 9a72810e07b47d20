"""What a live input needs before the filter: one clean, uniformly sampled stream.

The estimator node receives samples from a network; they can come late, twice,
out of order, with holes, NaN, saturated, from a dead channel, or (Imu form)
one channel at a time. ``SampleIntake`` turns blocks of (stamps, 8 channels)
into the stream the DKF expects, and counts every fault for /diagnostics:

- samples whose stamp is not after the last accepted one are dropped
  (``duplicated`` when equal, ``out_of_order`` when earlier);
- a hole longer than 1.5 sample periods is filled with NaN rows at the
  sample rate (``missing``, interpolated by ``GapRepair``), up to
  ``max_fill_s``; a longer hole is not filled (``long_gaps``): the filter
  restarts after it (``GapRepair``);
- NaN/Inf values (``nonfinite``) and values at or beyond ±``saturation_mps2``
  (``saturated``, set to NaN) make their row prediction-only;
- a channel that has given no finite, varying value for ``silent_s`` is
  reported ``silent`` and its values from then on are treated as missing
  (``silenced``): the filter predicts that channel, fusion leaves the wheel out.

``ImuAligner`` groups single-channel Imu samples into rows by stamp (the
eight samples of one instant carry one stamp) and releases a row when it is
complete or ``timeout_s`` older than the newest stamp seen (missing channels
NaN; ``late`` counts samples whose row was already released).

``GapRepair`` then interpolates short gaps and cuts the stream where the
filter must restart; ``InputConditioner`` chains the two for both drivers.

No rclpy here: the node only calls these and publishes the counters.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


RECENT = 10000          # accepted stamps remembered to tell duplicates from out-of-order samples


@dataclass
class IntakeCounters:
    received: int = 0          # samples (rows) offered
    accepted: int = 0          # rows passed on (NaN rows of filled holes not included)
    duplicated: int = 0
    out_of_order: int = 0
    missing: int = 0           # NaN rows inserted for holes
    gaps: int = 0              # holes filled
    long_gaps: int = 0         # holes longer than max_fill_s
    nonfinite: int = 0         # rows with a NaN/Inf value
    saturated: int = 0         # values at or beyond the saturation limit
    late: int = 0              # Imu samples after their instant was released
    incomplete: int = 0        # Imu instants released with a channel missing
    silenced: int = 0          # values of silent channels treated as missing

    @property
    def rejected(self) -> int:
        return self.duplicated + self.out_of_order + self.nonfinite + self.late


@dataclass
class IntakeConfig:
    """Input conditioning before the estimator, the same in both drivers."""

    saturation_mps2: float = 490.0   # |a| at or beyond this is missing (a 50 g sensor's range)
    max_fill_s: float = 0.01         # holes up to this long are interpolated; longer ones restart the filter
    silent_s: float = 0.2            # a channel without a changing finite value this long is silent


class SampleIntake:
    """Blocks of (stamps ns, L×n m/s²) in, a clean uniformly sampled stream out."""

    def __init__(self, fs_Hz: float, n_channels: int = 8, saturation_mps2: float = IntakeConfig.saturation_mps2,
                 max_fill_s: float = IntakeConfig.max_fill_s, silent_s: float = IntakeConfig.silent_s):
        if not fs_Hz > 0:
            raise ValueError(f"sample rate must be positive, got {fs_Hz}")
        self.dt_ns = 1e9 / fs_Hz
        self.n = n_channels
        self.saturation = saturation_mps2
        self.max_fill_ns = max_fill_s * 1e9
        self.silent_ns = silent_s * 1e9
        self.last_ns: int | None = None
        self.count = IntakeCounters()
        self._alive_ns = np.full(n_channels, np.iinfo(np.int64).min // 2, dtype=np.int64)
        self._prev = np.full(n_channels, np.nan)
        self._recent = np.zeros(0, np.int64)        # the last accepted stamps (duplicate check)

    def silent_channels(self) -> list[int]:
        """Channels without a finite, changing value in the last ``silent_s`` of stream time."""
        return [] if self.last_ns is None else self._silent_at(self.last_ns)

    def _silent_at(self, stamp_ns: int) -> list[int]:
        return [j for j in range(self.n) if stamp_ns - self._alive_ns[j] > self.silent_ns]

    def add(self, stamps_ns: np.ndarray, accel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = np.asarray(stamps_ns, dtype=np.int64)
        a = np.array(accel, dtype=float, copy=True).reshape(t.size, self.n)
        self.count.received += t.size
        # strictly increasing stamps, after the last accepted one: a stamp seen
        # before is a duplicate, any other stamp not after the latest is out of order
        before = np.concatenate([[self.last_ns if self.last_ns is not None else np.iinfo(np.int64).min], t[:-1]])
        keep = t > np.maximum.accumulate(before)
        if not keep.all():
            dup = np.isin(t[~keep], self._recent) | np.isin(t[~keep], t[keep])
            self.count.duplicated += int(dup.sum())
            self.count.out_of_order += int((~dup).sum())
        self._recent = np.concatenate([self._recent, t[keep]])[-RECENT:]
        t, a = t[keep], a[keep]
        if t.size == 0:
            return t, a
        # values: saturation → NaN; NaN/Inf rows counted
        with np.errstate(invalid="ignore"):
            sat = np.isfinite(a) & (np.abs(a) >= self.saturation)
        self.count.saturated += int(sat.sum())
        a[sat] = np.nan
        bad_rows = ~np.all(np.isfinite(a), axis=1)
        self.count.nonfinite += int((bad_rows & ~sat.any(axis=1)).sum())
        # liveness per channel: a finite value that differs from the one before
        prev = np.vstack([self._prev[None, :], a[:-1]])
        live = np.isfinite(a) & (a != prev)
        for j in np.flatnonzero(live.any(axis=0)):
            self._alive_ns[j] = t[np.flatnonzero(live[:, j])[-1]]
        if self.last_ns is None:
            self._alive_ns = np.maximum(self._alive_ns, t[0])   # grace from the first sample
        self._prev = a[-1].copy()
        # a silent channel's values (a dead sensor's constant) are not measurements: the
        # filter then predicts that channel and fusion leaves its wheel out
        dead = self._silent_at(int(t[-1]))
        if dead:
            rows = t[:, None] - self._alive_ns[None, dead] > self.silent_ns
            self.count.silenced += int(rows.sum())
            a[:, dead] = np.where(rows, np.nan, a[:, dead])
        # holes → NaN rows at the sample rate
        full_t = np.concatenate([[self.last_ns if self.last_ns is not None else t[0] - round(self.dt_ns)], t])
        d = np.diff(full_t)
        holes = np.flatnonzero(d > 1.5 * self.dt_ns)
        self.count.accepted += t.size
        self.last_ns = int(t[-1])
        if holes.size == 0:
            return t, a
        ts, rows = [], []
        start = 0
        for h in holes:
            ts.append(t[start:h])
            rows.append(a[start:h])
            if d[h] > self.max_fill_ns:
                self.count.long_gaps += 1
            else:
                k = int(round(d[h] / self.dt_ns)) - 1
                if k > 0:
                    fill = full_t[h] + np.round(np.arange(1, k + 1) * (d[h] / (k + 1))).astype(np.int64)
                    ts.append(fill)
                    rows.append(np.full((k, self.n), np.nan))
                    self.count.missing += k
                    self.count.gaps += 1
            start = h
        ts.append(t[start:])
        rows.append(a[start:])
        return np.concatenate(ts), np.vstack(rows)


@dataclass
class ImuAligner:
    """Rows of eight channels from single-channel samples, aligned by stamp."""

    n_channels: int = 8
    timeout_s: float = 0.05
    _rows: dict = field(default_factory=dict)          # stamp → [values, mask]
    _released_ns: int | None = None
    _newest_ns: int | None = None
    late: int = 0
    incomplete: int = 0

    def add(self, channel: int, stamp_ns: int, value: float) -> None:
        if self._released_ns is not None and stamp_ns <= self._released_ns:
            self.late += 1
            return
        row = self._rows.get(stamp_ns)
        if row is None:
            row = self._rows[stamp_ns] = [np.full(self.n_channels, np.nan), np.zeros(self.n_channels, bool)]
        row[0][channel] = value
        row[1][channel] = True
        if self._newest_ns is None or stamp_ns > self._newest_ns:
            self._newest_ns = stamp_ns

    def pop_ready(self, flush: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Rows that are complete, or older than the timeout, in stamp order."""
        if not self._rows:
            return np.zeros(0, np.int64), np.zeros((0, self.n_channels))
        limit = self._newest_ns - self.timeout_s * 1e9
        out_t, out_v = [], []
        for s in sorted(self._rows):
            vals, mask = self._rows[s]
            if not (flush or mask.all() or s <= limit):
                break                                      # keep order: wait for this instant
            if not mask.all():
                self.incomplete += 1
            out_t.append(s)
            out_v.append(vals)
            del self._rows[s]
        if out_t:
            self._released_ns = out_t[-1]
        return (np.array(out_t, dtype=np.int64),
                np.array(out_v) if out_v else np.zeros((0, self.n_channels)))


class GapRepair:
    """The uniformly sampled stream (NaN where missing) into filter segments.

    The DKF's state update is inert here (the square feedthrough lets the
    input take the whole innovation), so the state is driven open loop by the
    estimated inputs: any stretch of prediction without data (a frozen input)
    leaves an error in the lightly and un-damped modes that never decays.
    Measured on S2: bridging a 5 ms hole by prediction costs the short band
    0.8 of correlation for the rest of the run. So:

    - a channel's NaN run of at most ``max_fill`` samples between finite
      values is interpolated linearly (the tail waits for its right neighbour);
    - a longer run makes the channel *dead*: its later values stay NaN (the
      filter predicts that channel, fusion leaves its wheel out), and the
      filter restarts where the set of dead channels changes, so each segment
      starts consistent with it;
    - a hole in the stamps longer than one sample period (``SampleIntake``
      leaves those it does not fill) restarts the filter too; rows where every
      channel is dead are dropped.

    ``add`` returns [(restart_before, stamps, accel)]; a cold restart costs
    the wheelbase of profile and settles within it (short band 0.998).
    """

    def __init__(self, fs_Hz: float, n_channels: int = 8, max_fill: int = 10):
        self.dt_ns = 1e9 / fs_Hz
        self.n = n_channels
        self.max_fill = max_fill
        self._t = np.zeros(0, np.int64)
        self._a = np.zeros((0, n_channels))
        self._last_t: int | None = None
        self._last_a = np.full(n_channels, np.nan)    # last released finite value per channel
        self.dead = np.zeros(n_channels, bool)
        self.interpolated = 0

    def add(self, stamps_ns: np.ndarray, accel: np.ndarray) -> list[tuple[bool, np.ndarray, np.ndarray]]:
        self._t = np.concatenate([self._t, np.asarray(stamps_ns, np.int64)])
        self._a = np.vstack([self._a, np.asarray(accel, float).reshape(-1, self.n)])
        return self._release(final=False)

    def finish(self) -> list[tuple[bool, np.ndarray, np.ndarray]]:
        return self._release(final=True)

    def _release(self, final: bool) -> list[tuple[bool, np.ndarray, np.ndarray]]:
        t, a = self._t, self._a.copy()
        N = t.size
        if N == 0:
            return []
        dead = np.zeros((N, self.n), bool)              # per row: channel inside a dead stretch
        hold = N                                        # rows from here wait for more data
        for j in range(self.n):
            bad = ~np.isfinite(a[:, j])
            if not bad.any():
                continue
            edges = np.diff(np.r_[0, bad.astype(np.int8), 0])
            for s, e in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)):
                continuing = s == 0 and self.dead[j]     # dead before this buffer and still NaN
                if continuing or e - s > self.max_fill:
                    dead[s:e, j] = True
                    continue
                if e == N and not final:
                    hold = min(hold, s)                 # it may grow, or its right neighbour is to come
                    continue
                left = a[s - 1, j] if s > 0 else self._last_a[j]
                right = a[e, j] if e < N else left
                if not np.isfinite(left):
                    left = right
                if np.isfinite(left):
                    a[s:e, j] = left + (right - left) * (np.arange(1, e - s + 1) / (e - s + 1))
                    self.interpolated += e - s
                else:
                    dead[s:e, j] = True                 # nothing to interpolate from
        if hold == 0:
            return []
        t, a, dead = t[:hold], a[:hold], dead[:hold]
        a[dead] = np.nan
        # segments: cut where the dead set changes or the stamps jump (a hole)
        prev_t = self._last_t
        jump = np.diff(np.r_[prev_t if prev_t is not None else t[0], t]) > 1.5 * self.dt_ns
        change = np.r_[np.any(dead[0] != self.dead), np.any(dead[1:] != dead[:-1], axis=1)]
        cuts = np.flatnonzero(jump | change)
        bounds = np.unique(np.r_[0, cuts, hold])
        out = []
        for b0, b1 in zip(bounds[:-1], bounds[1:]):
            restart = prev_t is not None and bool(jump[b0] or change[b0])
            seg_dead = dead[b0]
            self.dead = seg_dead.copy()
            if not seg_dead.all():                      # rows with every channel dead are dropped
                out.append((restart, t[b0:b1], a[b0:b1]))
            prev_t = int(t[b1 - 1])
        for j in range(self.n):
            f = np.flatnonzero(np.isfinite(a[:, j]))
            if f.size:
                self._last_a[j] = a[f[-1], j]
        self._last_t = prev_t
        self._t, self._a = self._t[hold:], self._a[hold:]
        return out


class InputConditioner:
    """``SampleIntake`` then ``GapRepair``: what both drivers of the streaming estimator
    (the node and ``estimate``) put between the data and it, so that they treat
    faulty input alike. ``add``/``finish`` give [(restart_before, stamps, accel)]."""

    def __init__(self, fs_Hz: float, n_channels: int = 8, saturation_mps2: float = IntakeConfig.saturation_mps2,
                 max_fill_s: float = IntakeConfig.max_fill_s, silent_s: float = IntakeConfig.silent_s):
        self.intake = SampleIntake(fs_Hz, n_channels, saturation_mps2, max_fill_s, silent_s)
        self.repair = GapRepair(fs_Hz, n_channels, max_fill=max(0, int(round(max_fill_s * fs_Hz))))

    @classmethod
    def from_config(cls, fs_Hz: float, n_channels: int, cfg: IntakeConfig) -> "InputConditioner":
        return cls(fs_Hz, n_channels, cfg.saturation_mps2, cfg.max_fill_s, cfg.silent_s)

    @property
    def count(self) -> IntakeCounters:
        return self.intake.count

    def add(self, stamps_ns: np.ndarray, accel: np.ndarray) -> list[tuple[bool, np.ndarray, np.ndarray]]:
        st, a = self.intake.add(stamps_ns, accel)
        return self.repair.add(st, a) if st.size else []

    def finish(self) -> list[tuple[bool, np.ndarray, np.ndarray]]:
        return self.repair.finish()


def drive(est, segments: list[tuple[bool, np.ndarray, np.ndarray]]) -> list:
    """Feed conditioned segments to a StreamingEstimator (restarting where marked)."""
    out = []
    for restart, st, a in segments:
        if restart:
            out += est.restart()
        out += est.add_samples(st, a)
    return out
