"""What a live input needs before the filter: one clean, uniformly sampled stream.

The estimator node receives samples from a network; they can come late, twice,
out of order, with holes, NaN, saturated, from a dead channel, or (Imu form)
one channel at a time. ``SampleIntake`` turns blocks of (stamps, 8 channels)
into the stream the DKF expects, and counts every fault for /diagnostics:

- samples whose stamp is not after the last accepted one are dropped
  (``duplicated`` when equal, ``out_of_order`` when earlier);
- a hole longer than 1.5 sample periods is filled with NaN rows at the
  sample rate (the filter predicts through them: ``missing``), up to
  ``max_fill_s``; a longer hole is not filled (``long_gaps``) and the filter
  takes the next sample as the next step;
- NaN/Inf values (``nonfinite``) and values at or beyond ±``saturation_mps2``
  (``saturated``, set to NaN) make their row prediction-only;
- a channel that has given no finite, varying value for ``silent_s`` is
  reported ``silent``.

``ImuAligner`` groups single-channel Imu samples into rows by stamp (the
eight samples of one instant carry one stamp) and releases a row when it is
complete or ``timeout_s`` older than the newest stamp seen (missing channels
NaN; ``late`` counts samples whose row was already released).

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

    @property
    def rejected(self) -> int:
        return self.duplicated + self.out_of_order + self.nonfinite + self.late


class SampleIntake:
    """Blocks of (stamps ns, L×n m/s²) in, a clean uniformly sampled stream out."""

    def __init__(self, fs_Hz: float, n_channels: int = 8, saturation_mps2: float = 490.0,
                 max_fill_s: float = 2.0, silent_s: float = 0.2):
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
        if self.last_ns is None:
            return []
        return [j for j in range(self.n) if self.last_ns - self._alive_ns[j] > self.silent_ns]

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

    def add_batch(self, channel: int, stamps_ns: np.ndarray, values: np.ndarray) -> None:
        for s, v in zip(stamps_ns.tolist(), values.tolist()):
            self.add(channel, s, v)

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
