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
  (``saturated``, set to NaN) make their row prediction-only (short runs are
  interpolated; ``InputConditioner`` then sets a saturated value to the limit with
  its sign, at least what it was, and marks it: ``Segment.saturated``; per
  channel, ``Segment.clipped`` counts them, also those a dead stretch left
  missing, for the sensor health's clip rule);
- a channel that has given no finite, varying value for ``silent_s`` is
  reported ``silent`` and its values from then on are treated as missing
  (``silenced``): the filter predicts that channel, fusion leaves the wheel out.

``ImuAligner`` groups single-channel Imu samples into rows by stamp (the
eight samples of one instant carry one stamp) and releases a row when it is
complete or ``timeout_s`` older than the newest stamp seen (missing channels
NaN; ``late`` counts samples whose row was already released).

``GapRepair`` then interpolates short gaps and cuts the stream where the
filter must restart; ``InputConditioner`` chains the two for both drivers.

Stamps that cannot be right are not allowed to stop the stream
(``FaultLimits``): samples stamped more than ``max_stamp_jump_s`` after the
last accepted one are held back (``future``) until ``resync_samples`` rows
continue from them (then they are a real jump: a long gap, the filter
restarts) or the stream goes on from before them (then they are dropped);
``resync_samples`` consecutive rows behind the last accepted one, increasing
among themselves, mean that stamp was wrong or the source restarted: the
intake resynchronises to them (``resyncs``). ``OdometryGate`` does the same
for odometry, and also rejects non-finite values, implausible speeds and
chainage jumps beyond speed × Δt plus a tolerance (outliers); a jump that
persists for ``relocalise_after`` consistent messages is a re-localisation:
the profile restarts at the new chainage.

No rclpy here: the node only calls these and publishes the counters.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from itertools import islice

import numpy as np

from .rows import Rows


RECENT = 10000          # accepted stamps remembered to tell duplicates from out-of-order samples


@dataclass
class FaultLimits:
    """Bounds on what one message may do; the same in the node and ``estimate``."""

    max_stamp_jump_s: float = 2.0     # a stamp further ahead is held until the stream confirms it
    resync_samples: int = 200         # consecutive consistent rows that confirm a stamp jump or a restart
    max_speed_mps: float = 150.0      # odometry speed beyond this is not believed
    chainage_tolerance_m: float = 5.0  # |s − (s_last + v Δt)| allowed beyond 10 % of v Δt and 1 m/s² Δt²
    relocalise_after: int = 5         # consecutive consistent odometry messages that confirm a jump
    max_odom_gap_s: float = 60.0      # odometry further apart is a jump (the dt^2 tolerance means little beyond)
    min_speed_mps: float = 2.0        # slower (standstill, creeping, reversing) is not mapped
    max_gap_mapped_m: float = 5.0     # mapped samples further apart in chainage are not bridged
    max_unmapped_s: float = 30.0      # samples waiting for odometry beyond this are dropped (oldest first)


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
    future: int = 0            # rows stamped too far ahead and proven wrong by the stream
    jumps: int = 0             # stamp jumps ahead confirmed by the stream
    resyncs: int = 0           # streams behind the last stamp adopted (a wrong stamp, a source restart)

    @property
    def rejected(self) -> int:
        return self.duplicated + self.out_of_order + self.nonfinite + self.late + self.future


def _signature(a: np.ndarray, finite: bool = False) -> np.ndarray:
    """A number per row that tells a repeated row from another row with the same stamp
    (``finite``: the caller knows every value is finite, and nan_to_num would change none)."""
    w = _SIGNATURE_WEIGHTS.get(a.shape[1])
    if w is None:
        w = _SIGNATURE_WEIGHTS[a.shape[1]] = 1.0 + np.arange(a.shape[1]) / 7.0
    return (a if finite else np.nan_to_num(a, nan=1e300, posinf=2e300, neginf=-2e300)) @ w


_SIGNATURE_WEIGHTS: dict[int, np.ndarray] = {}       # per number of channels


class _Recent(Rows):
    """The last ``size`` accepted stamps and their rows' signatures (``_signature``): a
    ``Rows`` of one column whose oldest rows leave beyond ``size``."""

    def __init__(self, size: int = RECENT):
        super().__init__(1, 2 * size)
        self.size = size

    def add(self, t: np.ndarray, sig: np.ndarray) -> None:
        if t.size >= self.size:
            t, sig = t[-self.size:], sig[-self.size:]
            self.clear()
        self.append(t, sig)
        self.drop(max(0, len(self) - self.size))

    @property
    def sig(self) -> np.ndarray:
        return self.f[:, 0]


@dataclass
class IntakeConfig:
    """Input conditioning before the estimator, the same in both drivers."""

    saturation_mps2: float = 490.0   # |a| at or beyond this is missing (a 50 g sensor's range)
    max_fill_s: float = 0.01         # holes up to this long are interpolated; longer ones restart the filter
    silent_s: float = 0.2            # a channel without a changing finite value this long is silent


class SampleIntake:
    """Blocks of (stamps ns, L×n m/s²) in, a clean uniformly sampled stream out."""

    def __init__(self, fs_Hz: float, n_channels: int = 8, saturation_mps2: float = IntakeConfig.saturation_mps2,
                 max_fill_s: float = IntakeConfig.max_fill_s, silent_s: float = IntakeConfig.silent_s,
                 limits: FaultLimits | None = None):
        if not fs_Hz > 0:
            raise ValueError(f"sample rate must be positive, got {fs_Hz}")
        self.limits = limits or FaultLimits()
        self._held_t = np.zeros(0, np.int64)          # rows stamped too far ahead, waiting for confirmation
        self._held_a = np.zeros((0, n_channels))
        self._behind_t = np.zeros(0, np.int64)        # consecutive rows behind the last accepted one
        self._behind_a = np.zeros((0, n_channels))
        self.dt_ns = 1e9 / fs_Hz
        self.n = n_channels
        self.saturation = saturation_mps2
        self.max_fill_ns = max_fill_s * 1e9
        self.silent_ns = silent_s * 1e9
        self.last_ns: int | None = None
        self.count = IntakeCounters()
        self._alive_ns = np.full(n_channels, np.iinfo(np.int64).min // 2, dtype=np.int64)
        self._prev = np.full(n_channels, np.nan)
        self._recent = _Recent()                    # the last accepted stamps and their values' signatures

    def silent_channels(self) -> list[int]:
        """Channels without a finite, changing value in the last ``silent_s`` of stream time."""
        return [] if self.last_ns is None else self._silent_at(self.last_ns)

    def _silent_at(self, stamp_ns: int) -> list[int]:
        return np.flatnonzero(stamp_ns - self._alive_ns > self.silent_ns).tolist()

    def add(self, stamps_ns: np.ndarray, accel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = np.asarray(stamps_ns, dtype=np.int64)
        a = np.array(accel, dtype=float, copy=True).reshape(t.size, self.n)
        self.count.received += t.size
        t, a = self._stamp_faults(t, a)
        return self._accept(t, a)

    def _consistent(self, t: np.ndarray) -> bool:
        """Rows increasing at about the sample rate (no hole beyond max_fill_s): one stream."""
        d = np.diff(t)
        return bool(t.size and np.all(d > 0) and np.all(d <= max(self.max_fill_ns, 1.5 * self.dt_ns)))

    def _stamp_faults(self, t: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rows the stream confirms (see the module docstring): future stamps held, a stream
        behind the last stamp adopted once it has ``resync_samples`` consistent rows."""
        if self.last_ns is None or t.size == 0:
            return t, a
        far = self.last_ns + self.limits.max_stamp_jump_s * 1e9
        if not self._held_t.size and not self._behind_t.size and t[0] > self.last_ns and not t.max() > far:
            return t, a                                        # the usual block
        ahead = t > far
        cuts = np.r_[0, np.flatnonzero(np.diff(ahead.astype(np.int8))) + 1, t.size]
        parts = [self._ahead(t[i:j], a[i:j]) if ahead[i] else self._behind(t[i:j], a[i:j])
                 for i, j in zip(cuts[:-1], cuts[1:])]
        return np.concatenate([p[0] for p in parts]), np.vstack([p[1] for p in parts])

    def _ahead(self, t: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rows far ahead of the last accepted stamp: held until ``resync_samples`` of them
        continue each other (a real jump: passed on, a long gap follows)."""
        R = self.limits.resync_samples
        cand_t, cand_a = np.concatenate([self._held_t, t]), np.vstack([self._held_a, a])
        if not self._consistent(cand_t):
            cand_t, cand_a = t, a
        if cand_t.size >= R and self._consistent(cand_t):
            self.count.jumps += 1
            self._held_t, self._held_a = self._held_t[:0], self._held_a[:0]
            return cand_t, cand_a
        self._held_t, self._held_a = cand_t[-R:], cand_a[-R:]
        return t[:0], a[:0]

    def _behind(self, t: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rows near the stream: they prove held rows wrong; ``resync_samples`` consecutive
        rows behind the last accepted one (not repeats of accepted rows) are adopted."""
        if self._held_t.size and np.any(t > self.last_ns):
            self.count.future += self._held_t.size             # the stream went on from before them
            self._held_t, self._held_a = self._held_t[:0], self._held_a[:0]
        behind = (t <= self.last_ns) & ~self._repeats(t, a)
        if not behind.any() or not behind[-1]:
            self._behind_t, self._behind_a = self._behind_t[:0], self._behind_a[:0]
            return t, a
        run_t, run_a = np.concatenate([self._behind_t, t[behind]]), np.vstack([self._behind_a, a[behind]])
        if not self._consistent(run_t):
            run_t, run_a = t[behind], a[behind]
            if not self._consistent(run_t):
                self._behind_t, self._behind_a = self._behind_t[:0], self._behind_a[:0]
                return t, a
        if run_t.size < self.limits.resync_samples:
            self._behind_t, self._behind_a = run_t, run_a
            return t, a
        # the last accepted stamp was wrong, or the source restarted: adopt the stream
        self.count.out_of_order = max(0, self.count.out_of_order - (run_t.size - int(behind.sum())))
        self._behind_t, self._behind_a = self._behind_t[:0], self._behind_a[:0]
        self.count.resyncs += 1
        self.last_ns = int(run_t[0]) - 1
        self._recent.clear()
        self._alive_ns[:] = run_t[0]                           # liveness starts again with the stream
        return run_t, run_a

    def _repeats(self, t: np.ndarray, a: np.ndarray) -> np.ndarray:
        """Rows that repeat an accepted row: the same stamp and the same values."""
        recent, sig = self._recent.t, self._recent.sig
        if not recent.size:
            return np.zeros(t.size, bool)
        i = np.clip(np.searchsorted(recent, t), 0, recent.size - 1)
        return (recent[i] == t) & (sig[i] == _signature(a))

    def _accept(self, t: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # strictly increasing stamps, after the last accepted one: a stamp seen
        # before is a duplicate, any other stamp not after the latest is out of order
        if not (t.size and (self.last_ns is None or t[0] > self.last_ns) and not np.count_nonzero(t[1:] <= t[:-1])):
            before = np.concatenate([[self.last_ns if self.last_ns is not None else np.iinfo(np.int64).min],
                                     t[:-1]])
            keep = t > np.maximum.accumulate(before)
            if not keep.all():
                dup = self._repeats(t[~keep], a[~keep]) | np.isin(t[~keep], t[keep])
                self.count.duplicated += int(dup.sum())
                self.count.out_of_order += int((~dup).sum())
            t, a = t[keep], a[keep]                    # (else: every row kept, as they are)
        finite = np.isfinite(a)
        all_finite = bool(finite.all())
        self._recent.add(t, _signature(a, all_finite))
        if t.size == 0:
            return t, a
        # values: saturation → NaN; NaN/Inf rows counted
        sat = np.abs(a) >= self.saturation            # (NaN compares False, silently)
        if not all_finite:
            sat &= finite
        n_sat = int(np.count_nonzero(sat))
        if n_sat:
            self.count.saturated += n_sat
            a[sat] = np.nan
            finite &= ~sat
        if n_sat or not all_finite:
            bad_rows = ~np.all(finite, axis=1)
            self.count.nonfinite += int((bad_rows & ~sat.any(axis=1)).sum())
        # liveness per channel: a finite value that differs from the one before
        live = np.empty(a.shape, bool)
        np.not_equal(a[0], self._prev, out=live[0])
        np.not_equal(a[1:], a[:-1], out=live[1:])
        if n_sat or not all_finite:
            live &= finite
        every_live = bool(live[-1].all())
        if every_live:
            self._alive_ns[:] = t[-1]
        else:
            ch = np.flatnonzero(live.any(axis=0))      # each channel's last live row
            self._alive_ns[ch] = t[t.size - 1 - np.argmax(live[::-1, ch], axis=0)]
        if self.last_ns is None:
            self._alive_ns = np.maximum(self._alive_ns, t[0])   # grace from the first sample
        self._prev = a[-1].copy()
        # a silent channel's values (a dead sensor's constant) are not measurements: the
        # filter then predicts that channel and fusion leaves its wheel out
        # (every channel live at the last row: none silent)
        dead = [] if every_live and self.silent_ns >= 0 else self._silent_at(int(t[-1]))
        if dead:
            rows = t[:, None] - self._alive_ns[None, dead] > self.silent_ns
            self.count.silenced += int(rows.sum())
            a[:, dead] = np.where(rows, np.nan, a[:, dead])
        # holes → NaN rows at the sample rate
        first = t[0] - (self.last_ns if self.last_ns is not None else t[0] - round(self.dt_ns))
        self.count.accepted += t.size
        last_ns, self.last_ns = self.last_ns, int(t[-1])
        if first <= 1.5 * self.dt_ns and (t.size == 1 or (t[1:] - t[:-1]).max() <= 1.5 * self.dt_ns):   # (np.diff)
            return t, a                                 # no hole (the usual block)
        full_t = np.concatenate([[last_ns if last_ns is not None else t[0] - round(self.dt_ns)], t])
        d = np.diff(full_t)
        holes = np.flatnonzero(d > 1.5 * self.dt_ns)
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
    max_jump_s: float = FaultLimits.max_stamp_jump_s   # a stamp further ahead of the newest is held back
    resync: int = FaultLimits.resync_samples            # instants of a stream ahead or behind that confirm it
    future: int = 0                                     # samples stamped too far ahead, dropped
    resyncs: int = 0
    _odd: list = field(default_factory=list)            # consecutive samples far ahead or behind

    def add(self, channel: int, stamp_ns: int, value: float) -> None:
        ahead = self._newest_ns is not None and stamp_ns > self._newest_ns + self.max_jump_s * 1e9
        behind = self._released_ns is not None and stamp_ns <= self._released_ns
        if ahead or behind:
            # one wrong stamp must not hold the alignment (or stop it): such samples wait until
            # resync x channels of them continue each other (a jump, a restarted source)
            if self._odd and not (0 < stamp_ns - self._odd[-1][1] <= self.max_jump_s * 1e9 or
                                  stamp_ns == self._odd[-1][1]):
                self._odd.clear()
            self._odd.append((channel, stamp_ns, value))
            if len(self._odd) < self.resync * self.n_channels:
                if ahead:
                    self.future += 1
                else:
                    self.late += 1
                return
            odd, self._odd = self._odd, []
            self._rows.clear()
            self._newest_ns = self._released_ns = None
            self.resyncs += 1
            for c, st, v in odd:
                self.add(c, st, v)
            return
        self._odd.clear()
        row = self._rows.get(stamp_ns)
        if row is None:
            row = self._rows[stamp_ns] = [np.full(self.n_channels, np.nan), np.zeros(self.n_channels, bool)]
        row[0][channel] = value
        row[1][channel] = True
        if self._newest_ns is None or stamp_ns > self._newest_ns:
            self._newest_ns = stamp_ns

    def add_instants(self, stamps_ns: np.ndarray) -> bool:
        """Whole instants at once (every channel, stamps increasing) while nothing else waits: whether
        ``add`` of each value and ``pop_ready`` would release exactly them, complete and in order (then
        the state is as after that, and the caller takes the rows as they are; else nothing changed)."""
        if self._rows or self._odd or not stamps_ns.size:
            return False
        newest = self._newest_ns if self._newest_ns is not None else int(stamps_ns[0])
        before = np.concatenate(([newest], stamps_ns[:-1]))           # the newest stamp before each one
        if (np.any(stamps_ns <= before if self._newest_ns is not None else np.diff(stamps_ns) <= 0)
                or np.any(stamps_ns > before + self.max_jump_s * 1e9)
                or (self._released_ns is not None and stamps_ns[0] <= self._released_ns)):
            return False
        self._newest_ns = self._released_ns = int(stamps_ns[-1])
        return True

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
        t, a = np.asarray(stamps_ns, np.int64), np.asarray(accel, float).reshape(-1, self.n)
        if self._t.size:
            t, a = np.concatenate([self._t, t]), np.vstack([self._a, a])
        self._t, self._a = t, a
        return self._release(final=False)

    def finish(self) -> list[tuple[bool, np.ndarray, np.ndarray]]:
        return self._release(final=True)

    def _release(self, final: bool) -> list[tuple[bool, np.ndarray, np.ndarray]]:
        t, a = self._t, self._a
        N = t.size
        if N == 0:
            return []
        finite = np.isfinite(a)
        bad_cols = np.zeros(0, np.int64) if finite.all() else np.flatnonzero(~finite.all(axis=0))
        dead = None                                     # per row: channel inside a dead stretch (None: none)
        hold = N                                        # rows from here wait for more data
        if bad_cols.size:
            a = a.copy()                                # (else nothing is written: the rows as they came)
            dead = np.zeros((N, self.n), bool)
        for j in bad_cols.tolist():
            bad = ~finite[:, j]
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
        t, a = t[:hold], a[:hold]
        if dead is not None:
            dead = dead[:hold]
            a[dead] = np.nan
        # segments: cut where the dead set changes or the stamps jump (a hole)
        prev_t = self._last_t
        step0 = t[0] - prev_t if prev_t is not None else round(self.dt_ns)
        steps = t[1:] - t[:-1]                          # (np.diff, without its wrapper's cost)
        out = []
        if dead is None and not self.dead.any() and 0 < step0 <= 1.5 * self.dt_ns and \
                (hold == 1 or (steps.min() > 0 and steps.max() <= 1.5 * self.dt_ns)):
            out.append((False, t, a))                   # one segment, nothing dead, no jump (the usual block)
            prev_t = int(t[-1])
            self._last_a = a[-1].copy()                 # (every value finite)
        else:
            step = np.r_[step0, steps]
            jump = (step > 1.5 * self.dt_ns) | (step <= 0)      # a hole, or a resynchronised stream behind
            if dead is None:
                dead = np.zeros((hold, self.n), bool)
            change = np.r_[np.any(dead[0] != self.dead), np.any(dead[1:] != dead[:-1], axis=1)]
            cuts = np.flatnonzero(jump | change)
            bounds = np.unique(np.r_[0, cuts, hold])
            for b0, b1 in zip(bounds[:-1], bounds[1:]):
                restart = prev_t is not None and bool(jump[b0] or change[b0])
                seg_dead = dead[b0]
                self.dead = seg_dead.copy()
                if not seg_dead.all():                  # rows with every channel dead are dropped
                    out.append((restart, t[b0:b1], a[b0:b1]))
                prev_t = int(t[b1 - 1])
            fa = np.isfinite(a)                         # each channel's last finite value
            last = np.where(fa.any(axis=0), a[hold - 1 - np.argmax(fa[::-1], axis=0), np.arange(self.n)], np.nan)
            self._last_a = np.where(np.isfinite(last), last, self._last_a)
        self._last_t = prev_t
        self._t, self._a = (self._t[hold:].copy(), self._a[hold:].copy()) if hold < N else (t[:0], a[:0])
        return out


class Segment(tuple):
    """(restart_before, stamps, accel) as ``GapRepair`` gives it, and ``saturated``: which of its
    values were at or beyond the saturation limit (L×n bool; filled with the limit, sign kept),
    so that the estimator can mark what depends on them (streaming.py); ``clipped``: per channel,
    how many of its rows' values were at or beyond the limit, also those left missing in a dead
    stretch (n ints: what the sensor health counts as clipping, health.py)."""

    def __new__(cls, seg: tuple, saturated: np.ndarray, clipped: np.ndarray | None = None) -> "Segment":
        out = super().__new__(cls, seg)
        out.saturated = saturated
        out.clipped = saturated.sum(axis=0) if clipped is None else clipped
        return out


class InputConditioner:
    """``SampleIntake`` then ``GapRepair``: what both drivers of the streaming estimator
    (the node and ``estimate``) put between the data and it, so that they treat
    faulty input alike. ``add``/``finish`` give [(restart_before, stamps, accel)]
    (``Segment``s: with the saturated values' mask)."""

    def __init__(self, fs_Hz: float, n_channels: int = 8, saturation_mps2: float = IntakeConfig.saturation_mps2,
                 max_fill_s: float = IntakeConfig.max_fill_s, silent_s: float = IntakeConfig.silent_s,
                 limits: FaultLimits | None = None):
        self.intake = SampleIntake(fs_Hz, n_channels, saturation_mps2, max_fill_s, silent_s, limits)
        self.repair = GapRepair(fs_Hz, n_channels, max_fill=max(0, int(round(max_fill_s * fs_Hz))))
        self._sat_t = np.zeros(0, np.int64)          # stamps of rows with a saturated value, not yet released
        self._sat_m = np.zeros((0, n_channels), np.int8)   # and the sign of each saturated value (0: not)

    @classmethod
    def from_config(cls, fs_Hz: float, n_channels: int, cfg: IntakeConfig, limits: FaultLimits | None = None
                    ) -> "InputConditioner":
        return cls(fs_Hz, n_channels, cfg.saturation_mps2, cfg.max_fill_s, cfg.silent_s, limits)

    @property
    def count(self) -> IntakeCounters:
        return self.intake.count

    def add(self, stamps_ns: np.ndarray, accel: np.ndarray) -> list[tuple[bool, np.ndarray, np.ndarray]]:
        a = np.asarray(accel, float)
        sat = np.abs(a) >= self.intake.saturation          # (NaN compares False, silently)
        if sat.any():
            sat &= np.isfinite(a)
            rows = np.flatnonzero(sat.any(axis=1))
            self._sat_t = np.concatenate([self._sat_t, np.asarray(stamps_ns, np.int64)[rows]])
            self._sat_m = np.vstack([self._sat_m, (np.sign(a[rows]) * sat[rows]).astype(np.int8)])
        st, a = self.intake.add(stamps_ns, accel)
        return self._marked(self.repair.add(st, a)) if st.size else []

    def finish(self) -> list[tuple[bool, np.ndarray, np.ndarray]]:
        return self._marked(self.repair.finish())

    def _marked(self, segments: list[tuple[bool, np.ndarray, np.ndarray]]) -> list[Segment]:
        """Each segment with its saturated values (looked up by stamp) set to the limit with their
        sign and marked; released stamps forgotten."""
        out = []
        for seg in segments:
            st, a = seg[1], seg[2]
            if not self._sat_t.size:                   # nothing saturated waits (the usual block)
                out.append(Segment(seg, np.zeros(a.shape, bool), np.zeros(self.repair.n, np.int64)))
                continue
            sign = np.zeros((st.size, self.repair.n), np.int8)
            if self._sat_t.size and st.size:
                hit = np.isin(st, self._sat_t)
                if hit.any():
                    order = np.argsort(self._sat_t, kind="stable")
                    k = order[np.searchsorted(self._sat_t, st[hit], sorter=order)]
                    sign[hit] = self._sat_m[k]
                keep = self._sat_t > st[-1]
                self._sat_t, self._sat_m = self._sat_t[keep], self._sat_m[keep]
            mask = (sign != 0) & np.isfinite(a)          # a dead channel's (left NaN) is not the filter's input
            if mask.any():
                # a saturated value was at least the limit: the limit is closer to it than the
                # interpolation between its smaller neighbours, and the DKF's undamped modes keep
                # any input error (GapRepair): S2 seed 1, a weld past 50 g at 499 m, interpolated,
                # read a weld 53 m on 35 % deep, a false 4.6 m `other` and a joint as `other`
                a = a.copy()
                a[mask] = sign[mask] * np.maximum(np.abs(a[mask]), self.intake.saturation)
                seg = (seg[0], st, a)
            out.append(Segment(seg, mask, (sign != 0).sum(axis=0)))
        return out


ODOM_ACCEPT, ODOM_REJECT, ODOM_ADOPT = "accept", "reject", "adopt"
BEHIND_RUNS = 4          # a stream behind the last stamp needs this many times relocalise_after messages
RECENT_ODOM = 1000       # believed odometry stamps remembered to tell repeats


@dataclass
class OdometryCounters:
    received: int = 0
    accepted: int = 0
    nonfinite: int = 0          # NaN/Inf chainage or speed
    implausible_speed: int = 0  # |v| beyond max_speed_mps
    stale: int = 0              # stamp not after the last accepted one
    jumps: int = 0              # chainage or stamp beyond the plausible range of the last one
    relocalisations: int = 0    # a jump confirmed by the following messages: the profile restarts
    last_reason: str = ""

    @property
    def rejected(self) -> int:
        return self.nonfinite + self.implausible_speed + self.stale + self.jumps


class OdometryGate:
    """Which odometry messages to believe (see the module docstring).

    ``check(stamp, s, v)`` gives (verdict, messages): ``accept`` [this one],
    ``reject`` [], or ``adopt`` [the confirming run]: the stream moved (a
    re-localisation, a wrong earlier stamp, a source restart) and the profile
    restarts at the new chainage with these messages."""

    def __init__(self, limits: FaultLimits | None = None):
        self.limits = limits or FaultLimits()
        self.count = OdometryCounters()
        self.last: tuple[int, float, float] | None = None
        self._run: list[tuple[int, float, float]] = []     # consecutive rejected but self-consistent
        self._behind: list[tuple[int, float, float]] = []  # consecutive ones behind the last, self-consistent
        self._recent: dict[int, float] = {}                # believed stamps → chainage (repeats)

    def plausible(self, a: tuple[int, float, float], b: tuple[int, float, float]) -> str:
        """'' if message b can follow a, else why not."""
        lim = self.limits
        dt = (b[0] - a[0]) * 1e-9
        if dt <= 0:
            return "stamp not after the last one"
        if dt > lim.max_odom_gap_s:
            return f"stamp {dt:.3g} s after the last one"
        ds = b[1] - (a[1] + 0.5 * (a[2] + b[2]) * dt)
        tol = lim.chainage_tolerance_m + 0.1 * abs(a[2]) * dt + 1.0 * dt * dt
        return "" if abs(ds) <= tol else f"chainage jump of {ds:+.3g} m"

    def check(self, stamp_ns: int, chainage_m: float, speed_mps: float
              ) -> tuple[str, list[tuple[int, float, float]]]:
        c = self.count
        c.received += 1
        if not (np.isfinite(chainage_m) and np.isfinite(speed_mps)):
            c.nonfinite += 1
            c.last_reason = "chainage or speed not finite"
            return ODOM_REJECT, []
        if abs(speed_mps) > self.limits.max_speed_mps:
            c.implausible_speed += 1
            c.last_reason = f"speed {speed_mps:.4g} m/s beyond {self.limits.max_speed_mps:g} m/s"
            return ODOM_REJECT, []
        msg = (int(stamp_ns), float(chainage_m), float(speed_mps))
        why = "" if self.last is None else self.plausible(self.last, msg)
        if not why:
            self.last = msg
            self._run.clear()
            self._behind.clear()
            self._remember([msg])
            c.accepted += 1
            return ODOM_ACCEPT, [msg]
        if msg[0] <= self.last[0] and (msg[0] == self.last[0] or not self.plausible(msg, self.last)):
            c.stale += 1                 # a repeat, or a late message of the same stream
            c.last_reason = "stamp not after the last one"
            if self._recent.get(msg[0]) == msg[1]:
                return ODOM_REJECT, []   # a repeat of a believed message
            # many consecutive ones, continuing each other: the source restarted behind the last stamp
            if self._behind and self.plausible(self._behind[-1], msg):
                self._behind.clear()
            self._behind.append(msg)
            if len(self._behind) < BEHIND_RUNS * self.limits.relocalise_after:
                return ODOM_REJECT, []
            run, self._behind = self._behind, []
            c.stale -= min(c.stale, len(run))
            return self._adopt(run)
        c.jumps += 1
        c.last_reason = why
        if self._run and self.plausible(self._run[-1], msg):
            self._run.clear()
        self._run.append(msg)
        if len(self._run) < self.limits.relocalise_after:
            return ODOM_REJECT, []
        run, self._run = self._run, []
        c.jumps -= min(c.jumps, len(run))                  # confirmed: they were not outliers
        return self._adopt(run)

    def check_many(self, stamps_ns: np.ndarray, chainage_m: np.ndarray, speed_mps: np.ndarray
                   ) -> list[tuple[str, int, int, list[tuple[int, float, float]]]]:
        """``check`` of each message in turn, in one vectorised pass over every run of messages that
        are accepted as they are (each finite, plausible after the one before): the verdicts as
        (``accept``, i, j, []) for messages i…j − 1 accepted, (``adopt``, k, k + 1, run) where
        message k confirmed a run; rejected messages are left out."""
        lim, c = self.limits, self.count
        t, s, v = np.asarray(stamps_ns, np.int64), np.asarray(chainage_m, float), np.asarray(speed_mps, float)
        out: list[tuple[str, int, int, list[tuple[int, float, float]]]] = []
        i, n = 0, t.size
        while i < n:
            # each message plausible after the one before it (the first after the last believed one),
            # looking ahead a bounded stretch (many faults cost one pass each)
            e = min(n, i + 256)
            ts, ss, vs = t[i:e], s[i:e], v[i:e]
            ok = np.isfinite(ss) & np.isfinite(vs) & ~(np.abs(vs) > lim.max_speed_mps)
            if self.last is not None or e - i > 1:
                # (np.concatenate: np.r_ costs 4x that)
                a0 = np.concatenate(([self.last[0] if self.last is not None else ts[0]], ts[:-1]))
                a1 = np.concatenate(([self.last[1] if self.last is not None else ss[0]], ss[:-1]))
                a2 = np.concatenate(([self.last[2] if self.last is not None else vs[0]], vs[:-1]))
                dt = (ts - a0) * 1e-9
                ds = ss - (a1 + 0.5 * (a2 + vs) * dt)
                tol = lim.chainage_tolerance_m + 0.1 * np.abs(a2) * dt + 1.0 * dt * dt
                fine = (dt > 0) & ~(dt > lim.max_odom_gap_s) & (np.abs(ds) <= tol)
                if self.last is None:
                    fine[0] = True
                ok &= fine
            j = i + (int(np.argmin(ok)) if not ok.all() else ok.size)
            if j > i:                                        # i … j − 1: accepted
                c.received += j - i
                c.accepted += j - i
                self.last = (int(t[j - 1]), float(s[j - 1]), float(v[j - 1]))
                self._run.clear()
                self._behind.clear()
                k0 = max(i, j - RECENT_ODOM)
                self._remember(list(zip(t[k0:j].tolist(), s[k0:j].tolist(), v[k0:j].tolist())))
                out.append((ODOM_ACCEPT, i, j, []))
            if j == e:
                i = j
                continue
            if j < n:                                        # the one that is not: as ``check`` says
                verdict, msgs = self.check(int(t[j]), float(s[j]), float(v[j]))
                if verdict == ODOM_ACCEPT:
                    out.append((ODOM_ACCEPT, j, j + 1, []))
                elif verdict == ODOM_ADOPT:
                    out.append((ODOM_ADOPT, j, j + 1, msgs))
            i = j + 1
        return out

    def _adopt(self, run: list[tuple[int, float, float]]) -> tuple[str, list[tuple[int, float, float]]]:
        self.count.accepted += len(run)
        self.count.relocalisations += 1
        self.last = run[-1]
        self._run, self._behind = [], []
        self._recent = {}
        self._remember(run)
        return ODOM_ADOPT, run

    def _remember(self, msgs: list[tuple[int, float, float]]) -> None:
        recent = self._recent
        for t, s_, _ in msgs:
            recent[t] = s_
        excess = len(recent) - RECENT_ODOM
        if excess > 0:                        # the oldest leave, in one pass (a pop each rescans the holes)
            for t in list(islice(recent, excess)):
                del recent[t]


def drive(est, segments: list[tuple[bool, np.ndarray, np.ndarray]]) -> list:
    """Feed conditioned segments to a StreamingEstimator (restarting where marked), and each
    segment's clipped values per channel to its sensor health (health.py), in stream order."""
    out = []
    for seg in segments:
        restart, st, a = seg
        if restart:
            out += est.restart()
        if getattr(est, "health", None) is not None and hasattr(seg, "clipped"):
            est.health.add_clipped(seg.clipped, st, getattr(seg, "saturated", None))
        out += est.add_samples(st, a, getattr(seg, "saturated", None))
    return out
