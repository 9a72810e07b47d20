"""Sensor health per channel: is each of the eight accelerometers still to be trusted?

The four wheels of a rail run over the same rail, so once their roughness
estimates are mapped to (corrected) chainage they must agree. Channel j's
estimate r_j scales with its accelerometer's sensitivity (the inverse model
is linear and each axle-box channel is dominated by its own wheel), so

    s_j = <Δr_j, Δr_ref> / <Δr_ref, Δr_ref>                  (relative sensitivity)
    n_j = ‖Δr_j − s_j Δr_ref‖ / ‖Δr_ref‖                     (disagreement: the noise floor)

with Δr(x) = r(x) − 2 r(x − h) + r(x − 2h), h = ``diff_m`` (a band-pass peaking at
1 m wavelength, where the estimate is sharp; a locally linear drift cancels) and r_ref the
mean of the other wheels of the rail that are not suspect. Sums are taken per
fixed chainage segment (``segment_m``) and carried with a forgetting factor
(``forget`` per segment, a memory of ~segment / (1 − forget)). From the raw
accelerations: the bias (mean), the RMS and the clipped samples per channel: those
within ``clip_fraction`` of the saturation level, and those at or beyond it, which the
intake made missing (``intake.Segment.clipped``, ``add_clipped``).

Decisions depend on the data only, not on when the driver hands it over: the raw
samples (and the clipped values) are kept by stamp, and a segment closes with those
stamped at or before the moment its successor's first point became final (the last
wheel's sample there, ``fusion_weights``'s ``final_ns``). Every sample up to that stamp
has come by then, whatever the interleaving of odometry and samples or the block size;
later ones wait for the next close. (``report`` counts every sample that has come.)

A channel is suspect when |s_j − 1| > ``max_gain_error`` + ``gain_per_noise`` × n_j
(5 % on a channel that agrees with its rail in shape; it is cleared below
``clear_gain_error`` + the same), when n_j > ``max_noise_ratio`` (noisy), when its
bias exceeds ``max_bias_ratio`` × its RMS, when it clips (more than
``max_clip_fraction`` of its recent samples, with the same forgetting, and more than
``clip_peer_ratio`` times the median of its rail's other channels: a deep weld clips every
wheel of its rail, a clipping sensor only itself), or when it is dead
(missing: the intake's dead and silent channels). A suspect channel is left
out of its rail's fusion from the next segment on (its weight 0; if every wheel
of a rail is suspect, all four vote again): decisions change only at segment
boundaries, so ``estimate`` and the node fuse alike.

``fitted_gains`` gives the run's relative gains (``tune --calibrate`` writes
them to params.yaml as ``channel_gains``; the estimator divides each channel by
its gain before the filter).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..detection.filters import median        # np.median without its import of numpy.ma


RAW_HOLD_NS = 60_000_000_000      # raw samples wait for a segment's close at most this long (60 s of data)


@dataclass
class HealthConfig:
    enabled: bool = True
    segment_m: float = 25.0          # decisions change at these chainage boundaries
    diff_m: float = 0.5              # the compared signal: r(x) − 2 r(x − h) + r(x − 2h), h = diff_m
    forget: float = 0.7              # weight of the past per segment
    max_gain_error: float = 0.05     # |s − 1| above this: suspect (left out)
    clear_gain_error: float = 0.04   # … and back in below this
    # both widened by this × the channel's disagreement n: a shape that differs from the rail's by a relative
    # RMS n (the model's error: S6 reads a bogie's trailing wheels 8 % low at n = 0.2-0.35) leaves its gain
    # defined to about n only; a gain fault keeps the shape (T3, T4: n = 0.01-0.03)
    gain_per_noise: float = 0.25
    max_noise_ratio: float = 0.5     # disagreement with the rail above this: noisy
    max_bias_ratio: float = 0.5      # |mean| / RMS of the raw channel above this: biased
    clip_fraction: float = 0.98      # |a| at this fraction of the saturation level: clipped
    max_clip_fraction: float = 0.01  # clipped share of a channel's recent samples above this: clipping ...
    clip_peer_ratio: float = 4.0     # ... if also this many times the median share of its rail's others
    min_valid: float = 0.5           # measured fraction of a segment below this: dead


class SensorHealth:
    """Per-channel sensitivity, noise, bias, clipping; fusion weights that leave suspect channels out."""

    def __init__(self, channels: list[str], wheel_rail: list[str], dx_m: float, saturation_mps2: float,
                 config: HealthConfig | None = None):
        self.cfg = config or HealthConfig()
        self.names = list(channels)
        n = len(self.names)
        self.rail_cols = {r: [j for j, rr in enumerate(wheel_rail) if rr == r] for r in dict.fromkeys(wheel_rail)}
        self.rail_of = list(wheel_rail)
        self._others = [(cols, [[k for k in cols if k != j] for j in cols]) for cols in self.rail_cols.values()]
        self.seg_pts = max(2, int(round(self.cfg.segment_m / dx_m)))
        self.lag_pts = max(1, int(round(self.cfg.diff_m / dx_m)))
        self.dx = dx_m
        self.clip_level = self.cfg.clip_fraction * saturation_mps2
        self.weight = np.ones(n)
        self._all_in = True                          # every weight 1 (no channel left out)
        self.suspect = np.zeros(n, bool)
        self.faulty = np.zeros(n, bool)              # suspect for a reason other than its sensitivity
        self.reasons: list[str] = [""] * n
        self.first_flagged_m: list[float | None] = [None] * n
        self.flagged_segments = np.zeros(n, np.int64)  # segments closed with the channel suspect
        # profile sums (with forgetting) and the current segment's
        self._S = np.zeros((3, n))                   # Σ d r, Σ r r, Σ d d
        self._seg = np.zeros((3, n))
        self._seg_valid = np.zeros(n)
        self._seg_count = 0
        self._seg_index: int | None = None
        self._prev: tuple[np.ndarray, np.ndarray] | None = None
        self._pending: list[tuple[np.ndarray, np.ndarray]] = []   # points not learnt from yet (``_learn``)
        self.segments = 0
        self.valid_frac = np.ones(n)
        # raw-signal sums (whole run)
        self.raw_n = np.zeros(n)
        self.raw_sum = np.zeros(n)
        self.raw_sq = np.zeros(n)
        self.clipped = np.zeros(n, np.int64)
        self._clip = np.zeros((2, n))                # clipped, offered samples (with forgetting)
        self._seg_clip = np.zeros((2, n))            # … and the current segment's
        # what the decisions have seen: Σ measured, Σ a, Σ a² of the raw samples stamped up to the
        # last close's cutoff; the later ones wait (stamps, values, finite or None, near the level)
        self._dec = np.zeros((3, n))
        # (stamps, values, finite or None, near the level, and the block's own sums: measured, Σ a, Σ a²,
        # near: added as they are where a close takes the whole block)
        self._raw_due: list[tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray, tuple | None]] = []
        self._clip_due: list[tuple[np.ndarray, np.ndarray]] = []   # (stamps, counts per row) clipped
        self.run_sums = np.zeros((2, n))             # Σ d r, Σ r r over the run (the fitted gains)

    # ------------------------------------------------------------ inputs
    def add_raw(self, accel: np.ndarray, stamps_ns: np.ndarray) -> None:
        """Raw accelerations as they come (L × 8, m/s²; NaN where missing), at their stamps (L, ns)."""
        ok = np.isfinite(accel)
        if ok.all():                                     # (the usual block: nothing to zero)
            a = np.array(accel, float)                   # (kept until a close takes it: a copy)
            n_ok = accel.shape[0]
            ok = None
        else:
            a = np.where(ok, accel, 0.0)
            n_ok = ok.sum(axis=0)
        near = np.abs(a) >= self.clip_level
        sums = (n_ok, a.sum(axis=0), (a * a).sum(axis=0), near.sum(axis=0))
        self.raw_n += sums[0]
        self.raw_sum += sums[1]
        self.raw_sq += sums[2]
        self.clipped += sums[3]
        st = np.asarray(stamps_ns, np.int64)
        self._raw_due.append((st, a, ok, near, sums))
        if st.size and self._raw_due[0][0][0] < st[-1] - RAW_HOLD_NS:   # no point final for so long (standing,
            self._take_raw(int(st[-1] - RAW_HOLD_NS))                   # no odometry): bounded, taken by age

    def add_clipped(self, counts: np.ndarray, stamps_ns: np.ndarray | None = None,
                    saturated: np.ndarray | None = None) -> None:
        """Values at or beyond the saturation level per channel (the intake's, made missing
        there: ``add_raw`` sees them as NaN), given before the samples that hold them: a
        segment's ``stamps_ns`` and the rows of those it marked (``saturated``, L × 8); the
        rest (in a stretch left missing) count at its first stamp. Without stamps: at once."""
        counts = np.asarray(counts, np.int64)
        self.clipped += counts
        if stamps_ns is None or not len(stamps_ns):
            self._seg_clip[0] += counts
            return
        st = np.asarray(stamps_ns, np.int64)
        rest = counts
        if saturated is not None and saturated.any():
            rows = np.flatnonzero(saturated.any(axis=1))
            self._clip_due.append((st[rows], saturated[rows].astype(np.int64)))
            rest = counts - saturated.sum(axis=0)
        if rest.any():
            self._clip_due.append((st[:1], rest[None, :]))

    def clip_share(self) -> np.ndarray:
        """Each channel's clipped share of its recent samples (with forgetting)."""
        return self._clip[0] / np.maximum(self._clip[1], 1.0)

    def fusion_weights(self, x_m: np.ndarray, r: np.ndarray, valid: np.ndarray,
                       final_ns: np.ndarray | None = None) -> np.ndarray:
        """Weights (points × wheels) for the fusion of these grid points (increasing), then learn from them.

        A point's weights are the decisions made before its segment started. ``final_ns``: the
        stamp at which each point became final; a segment closes with the raw samples up to its
        successor's first (without: with every sample given so far)."""
        m = self.fusion_mask(x_m, r, valid, final_ns)
        return np.ones_like(r) if m is None else m.astype(r.dtype)

    def fusion_mask(self, x_m: np.ndarray, r: np.ndarray, valid: np.ndarray,
                    final_ns: np.ndarray | None = None) -> np.ndarray | None:
        """``fusion_weights`` > 0 (points × wheels), or None where every weight is 1 (the usual block:
        nothing to make)."""
        if not self.cfg.enabled or not x_m.size:
            return None
        first, last = round(float(x_m[0]) / self.dx) // self.seg_pts, round(float(x_m[-1]) / self.dx) // self.seg_pts
        if first == last:                                # one segment (x increasing: the grid's points)
            if self._seg_index is not None and first != self._seg_index:
                self._close_segment(None if final_ns is None else int(final_ns[0]))
            self._seg_index = first
            self._learn(r, valid)
            return None if self._all_in else np.broadcast_to(self.weight > 0, r.shape)
        out = self._weights_by_segment(x_m, r, valid, final_ns)
        return None if out.all() else out > 0

    def _weights_by_segment(self, x_m: np.ndarray, r: np.ndarray, valid: np.ndarray,
                            final_ns: np.ndarray | None) -> np.ndarray:
        """``fusion_weights`` of points across segment boundaries, closing each segment in turn."""
        out = np.ones_like(r)
        seg = np.round(x_m / self.dx).astype(np.int64) // self.seg_pts
        cuts = np.flatnonzero(seg[1:] != seg[:-1]) + 1
        for a, b in zip([0, *cuts.tolist()], [*cuts.tolist(), seg.size]):
            if self._seg_index is not None and seg[a] != self._seg_index:
                self._close_segment(None if final_ns is None else int(final_ns[a]))
            self._seg_index = int(seg[a])
            out[a:b] = self.weight
            self._learn(r[a:b], valid[a:b])
        return out

    # ------------------------------------------------------------ outputs
    def sensitivity(self) -> np.ndarray:
        S = self._S
        return np.where(S[1] > 0, S[0] / np.where(S[1] > 0, S[1], 1.0), np.nan)

    def noise_ratio(self, s: np.ndarray | None = None) -> np.ndarray:
        """n_j (module docstring); ``s``: ``sensitivity()`` when the caller has it already."""
        S = self._S
        s = self.sensitivity() if s is None else s
        res = S[2] - 2 * s * S[0] + s * s * S[1]
        return np.where(S[1] > 0, np.sqrt(np.maximum(res, 0) / np.where(S[1] > 0, S[1], 1.0)), np.nan)

    def fitted_gains(self) -> np.ndarray:
        """Relative gains over the whole run, normalised to a median of 1 per rail."""
        g = np.where(self.run_sums[1] > 0, self.run_sums[0] / np.maximum(self.run_sums[1], 1e-300), 1.0)
        for cols in self.rail_cols.values():
            g[cols] = g[cols] / median(g[cols])
        return g

    def bias_mps2(self) -> np.ndarray:
        return self.raw_sum / np.maximum(self.raw_n, 1)

    def rms_mps2(self) -> np.ndarray:
        return np.sqrt(self.raw_sq / np.maximum(self.raw_n, 1))

    def report(self) -> dict:
        s, nr, b, rms = self.sensitivity(), self.noise_ratio(), self.bias_mps2(), self.rms_mps2()
        cs = self.clip_share()
        ch = {}
        for j, name in enumerate(self.names):
            ch[name] = {"sensitivity": _num(s[j]), "noise_ratio": _num(nr[j]), "bias_mps2": float(b[j]),
                        "rms_mps2": float(rms[j]), "clipped": int(self.clipped[j]),
                        "clipped_share": float(cs[j]),
                        "measured_fraction": float(self.valid_frac[j]), "suspect": bool(self.suspect[j]),
                        "reason": self.reasons[j], "in_fusion": bool(self.weight[j] > 0),
                        "first_flagged_at_m": self.first_flagged_m[j],
                        "flagged_segments": int(self.flagged_segments[j])}
        return {"channels": ch, "suspect": [n for j, n in enumerate(self.names) if self.suspect[j]],
                "segments": self.segments, "fitted_gains": [float(g) for g in self.fitted_gains()]}

    def restart(self) -> None:
        """The filter restarted: no second difference spans the restart (it is not a profile step)."""
        self._learn_pending()
        self._prev = None

    # ---------------------------------------------------------- internals
    def _learn(self, r: np.ndarray, valid: np.ndarray) -> None:
        """Points kept, learnt from in one go where the segment closes or the filter restarts
        (the node emits ≈ 10 points a call: the same sums, without their per-call cost)."""
        self._pending.append((r, valid))

    def _learn_pending(self) -> None:
        if not self._pending:
            return
        r, valid = (np.vstack(v) for v in zip(*self._pending))
        self._pending = []
        self._seg_valid += valid.sum(axis=0)
        self._seg_count += valid.shape[0]
        h = self.lag_pts
        if self._prev is not None:
            r = np.vstack([self._prev[0], r])
            valid = np.vstack([self._prev[1], valid])
        self._prev = (r[-2 * h:].copy(), valid[-2 * h:].copy())
        if r.shape[0] <= 2 * h:
            return
        # second difference over diff_m: a band-pass around 2·diff_m wavelength that cancels the
        # estimate's long-wavelength drift (locally linear) exactly
        d = r[2 * h:] - 2 * r[h:-h] + r[:-2 * h]
        ok = valid[2 * h:] & valid[h:-h] & valid[:-2 * h]
        every = bool(ok.all())                           # every point usable (the usual case): no selection
        refs = self._references()
        if every and len({len(o) for o in refs}) == 1 and refs[0]:
            # every channel's reference at once: one gather of (points × channels × others) and one
            # sum over the others (each row's sum as for one channel alone); the products are the
            # same contiguous dot products as below, each added once to its channel's column
            ref_all = np.add.reduce(d[:, np.array(refs)], axis=2) / len(refs[0])
            refT, dT = np.ascontiguousarray(ref_all.T), np.ascontiguousarray(d.T)
            self._seg += np.array([[dj @ rj for dj, rj in zip(dT, refT)], [rj @ rj for rj in refT],
                                   [dj @ dj for dj in dT]])
            return
        for cols in self.rail_cols.values():
            for j in cols:
                others = refs[j]
                # (the mean as np.mean makes it, without its cost: the sum, over the count)
                if every:
                    ref, dj = np.add.reduce(d[:, others], axis=1) / len(others), d[:, j].copy()   # (contiguous)
                else:
                    use = ok[:, j] & ok[:, others].all(axis=1)
                    if not use.any():
                        continue
                    ref = np.add.reduce(d[use][:, others], axis=1) / len(others)
                    dj = d[use, j]
                self._seg[:, j] += (dj @ ref, ref @ ref, dj @ dj)

    def _references(self) -> list[list[int]]:
        """Each channel's reference channels: the others of its rail not suspect; if none, those not
        out for a fault of their own (dead, noisy, biased, clipping: one such channel must not keep
        condemning its rail); if none either, all the others."""
        out: list[list[int]] = [[] for _ in self.names]
        for cols in self.rail_cols.values():
            for j in cols:
                out[j] = ([k for k in cols if k != j and not self.suspect[k]]
                          or [k for k in cols if k != j and not self.faulty[k]] or [k for k in cols if k != j])
        return out

    def _take_raw(self, until_ns: int | None) -> None:
        """The raw samples and clipped values stamped up to ``until_ns`` (None: all) into the decisions."""
        while self._raw_due:
            st, a, ok, near, sums = self._raw_due[0]
            k = st.size if until_ns is None or st[-1] <= until_ns else int(np.searchsorted(st, until_ns, "right"))
            if not k:
                break
            if k < st.size:                              # a block across the cutoff: its rows up to it
                self._raw_due[0] = (st[k:], a[k:], None if ok is None else ok[k:], near[k:], None)
                a, ok, near = a[:k], None if ok is None else ok[:k], near[:k]
                sums = None
            else:
                self._raw_due.pop(0)
            if sums is None:                             # (else the whole block's, as add_raw summed it)
                sums = (k if ok is None else ok.sum(axis=0), a.sum(axis=0), (a * a).sum(axis=0), near.sum(axis=0))
            self._dec[0] += sums[0]
            self._dec[1] += sums[1]
            self._dec[2] += sums[2]
            self._seg_clip[0] += sums[3]
            self._seg_clip[1] += k
            if k < st.size:
                break
        while self._clip_due:
            st, counts = self._clip_due[0]
            k = st.size if until_ns is None or st[-1] <= until_ns else int(np.searchsorted(st, until_ns, "right"))
            if not k:
                break
            self._seg_clip[0] += counts[:k].sum(axis=0)
            if k < st.size:
                self._clip_due[0] = (st[k:], counts[k:])
                break
            self._clip_due.pop(0)

    def _close_segment(self, until_ns: int | None = None) -> None:
        self._learn_pending()
        self._take_raw(until_ns)
        c = self.cfg
        self._S = c.forget * self._S + self._seg
        self.run_sums += self._seg[:2]
        self.valid_frac = self._seg_valid / max(self._seg_count, 1)
        self._seg[:] = 0.0
        self._seg_valid[:] = 0.0
        self._seg_count = 0
        self.segments += 1
        s = self.sensitivity()
        nr = self.noise_ratio(s)
        n_dec = np.maximum(self._dec[0], 1)
        signed_bias = self._dec[1] / n_dec               # bias and RMS of the samples up to the cutoff
        rms = np.sqrt(self._dec[2] / n_dec)
        bias = np.abs(signed_bias)
        self._clip = c.forget * self._clip + self._seg_clip
        self._seg_clip[:] = 0.0
        clip = self.clip_share()
        clip_peer = np.zeros_like(clip)
        for cols, others in self._others:               # the median of each channel's rail's others
            clip_peer[cols] = _median_rows(clip[others])
        at_m = float((self._seg_index + 1) * self.seg_pts * self.dx)
        # as Python floats: the same doubles, without a NumPy scalar's cost per comparison
        s, nr, rms, bias, clip, clip_peer, valid_frac, signed_bias = (
            v.tolist() for v in (s, nr, rms, bias, clip, clip_peer, self.valid_frac, signed_bias))
        for j in range(len(self.names)):
            reasons = []
            limit = c.clear_gain_error if self.suspect[j] and "sensitivity" in self.reasons[j] else c.max_gain_error
            limit += c.gain_per_noise * (nr[j] if math.isfinite(nr[j]) else 0.0)
            if valid_frac[j] < c.min_valid:
                reasons.append("dead (no measurements)")
            elif math.isfinite(s[j]) and abs(s[j] - 1) > limit:
                reasons.append(f"sensitivity {100 * (s[j] - 1):+.1f} %")
            if math.isfinite(nr[j]) and nr[j] > c.max_noise_ratio:
                reasons.append(f"noisy (disagreement {100 * nr[j]:.0f} % of the rail's signal)")
            if rms[j] > 0 and bias[j] > c.max_bias_ratio * rms[j]:
                reasons.append(f"biased ({signed_bias[j]:+.3g} m/s^2)")
            if clip[j] > c.max_clip_fraction and clip[j] > c.clip_peer_ratio * clip_peer[j]:
                reasons.append(f"clipping ({100 * clip[j]:.1f} % of samples)")
            self.suspect[j] = bool(reasons)
            self.faulty[j] = any(not r.startswith("sensitivity") for r in reasons)
            self.reasons[j] = "; ".join(reasons)
            if reasons and self.first_flagged_m[j] is None:
                self.first_flagged_m[j] = at_m
        self.flagged_segments += self.suspect
        self.weight = np.where(self.suspect, 0.0, 1.0)
        for cols in self.rail_cols.values():           # a rail whose every wheel is suspect: all vote
            if not self.weight[cols].any():
                self.weight[cols] = 1.0
        self._all_in = bool(self.weight.all())


def _median_rows(a: np.ndarray) -> np.ndarray:
    """``np.median(a, axis=1)`` for finite values (the middle one, or the mean of the two middle
    ones), without np.median's cost (≈ 200 µs a call)."""
    k = a.shape[1]
    if k == 0:
        return np.full(a.shape[0], np.nan)
    srt = np.sort(a, axis=1)
    return srt[:, k // 2] if k % 2 else (srt[:, k // 2 - 1] + srt[:, k // 2]) / 2.0


def _num(v: float) -> float | None:
    return float(v) if np.isfinite(v) else None
