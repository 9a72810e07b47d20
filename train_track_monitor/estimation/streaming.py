"""The streaming estimator: blocks of samples and odometry in, final profile points out.

One object, two drivers: the ROS node feeds it from topics, ``estimate``
from a bag; for the same data their outputs are identical. It runs the
steady-state DKF on every block as it arrives (the filter needs no
chainage), maps each wheel's estimate r_j = p_j / kH to chainage
s(t) − d_j once odometry covers its stamp, and fuses the four wheels of each
rail with inverse-variance weights on a fixed chainage grid x_i = i·dx. A
grid point is final, and emitted, once every wheel (the last wheelset
included) has passed it. A wheel whose channel is missing (NaN: a dead
sensor) does not vote where it was missing. Defect detection and the
quality index run on the fused profile as it is emitted (``ProfileBlock``
carries what became final). Both drivers condition the input first
(``intake.InputConditioner``) and call ``restart`` where it says so; around
a restart the node maps the last samples with the odometry it has by then
(extrapolated), so there node and ``estimate`` can differ by that
extrapolation; everywhere else they agree to round-off.

Acceleration-only estimates drift at long wavelengths (the sensitivity falls
with ω²); the fused profile is passed through a causal 2nd-order Butterworth
high-pass in chainage (default cut-off wavelength 1000 m, outside every
scored band) so that the published profile stays near zero mean.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from ..detection.defects import DefectDetector
from ..detection.quality import QualityIndex
from .baselines import AugmentedKalmanFilter, DoubleIntegration
from .config import METHODS, EstimatorConfig
from .dkf import SteadyStateDKF
from .fusion import DriftHighpass, fuse_rail, fusion_weights
from ..model.statespace import DiscreteModel
from ..model.vehicle import Vehicle

__all__ = ["EstimatorConfig", "METHODS", "ProfileBlock", "StreamingEstimator"]   # the config re-exported


@dataclass
class ProfileBlock:
    """Final fused profile points (m) on the grid, both rails."""

    x_m: np.ndarray
    left_m: np.ndarray
    right_m: np.ndarray
    left_sigma_m: np.ndarray
    right_sigma_m: np.ndarray
    final_stamp_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    defects: list[dict] = field(default_factory=list)      # defects that became final with this block
    quality: list[dict] = field(default_factory=list)      # track-quality segments completed

    @staticmethod
    def concat(blocks: list["ProfileBlock"]) -> "ProfileBlock":
        if not blocks:
            z = np.zeros(0)
            return ProfileBlock(z, z, z, z, z, np.zeros(0, np.int64))
        out = ProfileBlock(*(np.concatenate([getattr(b, f) for b in blocks]) for f in
                             ("x_m", "left_m", "right_m", "left_sigma_m", "right_sigma_m", "final_stamp_ns")))
        out.defects = [d for b in blocks for d in b.defects]
        out.quality = [q for b in blocks for q in b.quality]
        return out


def hermite_chainage(t_ns: np.ndarray, odom_t_ns: np.ndarray, odom_s_m: np.ndarray,
                     odom_v_mps: np.ndarray) -> np.ndarray:
    """Chainage at stamps t from odometry (s, v) by cubic Hermite interpolation
    (exact for a constant acceleration); beyond the last message, s + v Δt."""
    to = (odom_t_ns - odom_t_ns[0]) * 1e-9
    t = (np.asarray(t_ns) - odom_t_ns[0]) * 1e-9
    if to.size == 1:
        return odom_s_m[0] + odom_v_mps[0] * t
    i = np.clip(np.searchsorted(to, t, side="right") - 1, 0, to.size - 2)
    h = to[i + 1] - to[i]
    u = (t - to[i]) / h
    h00, h10, h01, h11 = 2 * u**3 - 3 * u**2 + 1, u**3 - 2 * u**2 + u, -2 * u**3 + 3 * u**2, u**3 - u**2
    s = h00 * odom_s_m[i] + h10 * h * odom_v_mps[i] + h01 * odom_s_m[i + 1] + h11 * h * odom_v_mps[i + 1]
    s = np.where(t > to[-1], odom_s_m[-1] + odom_v_mps[-1] * (t - to[-1]), s)
    return np.where(t < 0, odom_s_m[0] + odom_v_mps[0] * t, s)


class StreamingEstimator:
    """Feed ``add_odometry`` and ``add_samples`` in any interleaving; read ``ProfileBlock``s."""

    def __init__(self, vehicle: Vehicle, model: DiscreteModel, config: EstimatorConfig | None = None,
                 gains: dict | None = None):
        self.cfg = config or EstimatorConfig()
        self._gains = gains                          # steady-state DKF gains, when given (estimation/cache.py)
        if not self.cfg.dx_m > 0:
            raise ValueError(f"grid step must be positive, got {self.cfg.dx_m}")
        self.kH = vehicle.kH_N_per_m
        self.delay = vehicle.wheel_delay_m.copy()
        self.wheel_radius_m = vehicle.wheel_radius_m         # the detector's squat envelopes
        rails = vehicle.rail_of_wheel()
        self.left = [j for j, r in enumerate(rails) if r == "left"]
        self.right = [j for j, r in enumerate(rails) if r == "right"]
        self.model = model
        self.filter = self._make_filter()
        self.sigma_r = self.filter.sigma_p / self.kH
        self._w = fusion_weights(self.sigma_r)        # 1/σ² (fusion.py)
        self._odom: list[tuple[int, float, float]] = []
        self._reset_stream()
        self.restarts = 0
        self.samples_in = 0
        self.samples_skipped = 0

    def _make_filter(self):
        """The input estimator: p_k (N) per wheel from y_k (push / flush / sigma_p)."""
        n_wheels = len(self.delay)
        if self.cfg.method == "dkf":
            return SteadyStateDKF(self.model, self.cfg.dkf, block=self.cfg.block, gains=self._gains)
        if self.cfg.method == "akf":
            return AugmentedKalmanFilter(self.model, self.cfg.dkf)
        if self.cfg.method == "dint":
            return DoubleIntegration(1.0 / self.model.dt, self.kH, n_wheels, self.cfg.dint.highpass_Hz)
        raise ValueError(f"unknown method {self.cfg.method!r} (known: {', '.join(METHODS)})")

    def _reset_stream(self) -> None:
        """Everything that follows the data: filter state, mapping, fusion, high-pass,
        detector, quality index (odometry, counters and the filter's gains stay)."""
        n_wheels = len(self.delay)
        self.filter.reset()
        self._dkf_t = np.zeros(0, np.int64)          # stamps of samples inside the filter's block buffer
        self._dkf_v = np.zeros((0, n_wheels), bool)
        self._pending_t: list[np.ndarray] = []      # estimates waiting for odometry
        self._pending_r: list[np.ndarray] = []
        self._pending_v: list[np.ndarray] = []      # and whether each wheel's channel was measured
        self._wt = np.zeros(0, np.int64)             # mapped samples: stamps
        self._wc = np.zeros((0, n_wheels))           # chainage per wheel
        self._wr = np.zeros((0, n_wheels))           # roughness per wheel
        self._wv = np.zeros((0, n_wheels))           # 1 where the wheel's channel was measured
        self._next_i: int | None = None              # next grid index to emit
        self._drift = DriftHighpass(self.cfg.dx_m, self.cfg.highpass_wavelength_m)
        self.detector = (DefectDetector(self.cfg.dx_m, self.cfg.detector, self.wheel_radius_m)
                         if self.cfg.detect else None)
        self.quality = (QualityIndex(self.cfg.dx_m, self.cfg.quality.segment_m, margin_m=self.cfg.quality.margin_m)
                        if self.cfg.quality.segment_m else None)

    def restart(self) -> list[ProfileBlock]:
        """A cold restart (after a hole, or when the set of dead channels changes; see
        ``intake.GapRepair``): finish the current stretch like ``finish``, then start
        afresh. The next profile point is where every wheel has passed since."""
        out = self.finish()
        self._reset_stream()
        self.restarts += 1
        return out

    # ------------------------------------------------------------ inputs
    def add_odometry(self, stamp_ns: int, chainage_m: float, speed_mps: float) -> list[ProfileBlock]:
        """One odometry message (chainage of the leading wheelset m, speed m/s)."""
        if not self._append_odom(stamp_ns, chainage_m, speed_mps):
            return []  # stale or repeated odometry: ignored (the node counts it)
        # mapping and fusion run when samples arrive (add_samples); here only when
        # samples are waiting for this very message (odometry behind the samples)
        if self._pending_t and self._pending_t[0].size and self._pending_t[0][0] <= stamp_ns:
            return self._map_pending(final=False)
        return []

    def add_odometry_many(self, stamps_ns: np.ndarray, chainage_m: np.ndarray, speed_mps: np.ndarray
                          ) -> list[ProfileBlock]:
        """Several odometry messages at once, for an offline driver that gives the samples
        right after: the next ``add_samples`` (or ``finish``) maps what they cover."""
        for st, s_, v in zip(stamps_ns.tolist(), chainage_m.tolist(), speed_mps.tolist()):
            self._append_odom(st, s_, v)
        return []

    def _append_odom(self, stamp_ns: int, chainage_m: float, speed_mps: float) -> bool:
        """Keep an odometry message unless it is not newer than the last one."""
        if self._odom and stamp_ns <= self._odom[-1][0]:
            return False
        self._odom.append((int(stamp_ns), float(chainage_m), float(speed_mps)))
        return True

    def add_samples(self, stamps_ns: np.ndarray, accel: np.ndarray) -> list[ProfileBlock]:
        """A block of samples (L stamps, L×8 m/s²); NaN rows skip their updates."""
        accel = np.asarray(accel, dtype=float)
        self.samples_in += accel.shape[0]
        self.samples_skipped += int((~np.all(np.isfinite(accel), axis=1)).sum())
        self._dkf_t = np.concatenate([self._dkf_t, np.asarray(stamps_ns, dtype=np.int64)])
        self._dkf_v = np.vstack([self._dkf_v, np.isfinite(accel)])
        self._take(self.filter.push(accel))
        return self._map_pending(final=False)

    def finish(self) -> list[ProfileBlock]:
        """End of data: map what waits (extrapolating odometry), emit the rest, and
        judge the last defects and quality segments."""
        self._take(self.filter.flush())
        out = self._map_pending(final=True)
        tail_d = self.detector.finish() if self.detector is not None else []
        tail_q = self.quality.finish() if self.quality is not None else []
        if tail_d or tail_q:
            if not out:
                z = np.zeros(0)
                out = [ProfileBlock(z, z, z, z, z, np.zeros(0, np.int64))]
            out[-1].defects += tail_d
            out[-1].quality += tail_q
        return out

    def _take(self, p: np.ndarray) -> None:
        """Estimates out of the DKF, in sample order, join the odometry queue."""
        k = p.shape[0]
        if k:
            self._pending_t.append(self._dkf_t[:k])
            self._pending_r.append(p / self.kH)
            self._pending_v.append(self._dkf_v[:k])
            self._dkf_t, self._dkf_v = self._dkf_t[k:], self._dkf_v[k:]

    # ---------------------------------------------------------- internals
    def _map_pending(self, final: bool) -> list[ProfileBlock]:
        if not self._pending_t or not self._odom:
            return []
        t = np.concatenate(self._pending_t)
        r = np.vstack(self._pending_r)
        v = np.vstack(self._pending_v)
        od = np.array(self._odom, dtype=object)
        ot, os_, ov = od[:, 0].astype(np.int64), od[:, 1].astype(float), od[:, 2].astype(float)
        ready = np.ones(t.size, bool) if final else t <= ot[-1]
        if not ready.any():
            return []
        s = hermite_chainage(t[ready], ot, os_, ov)
        self._wt = np.concatenate([self._wt, t[ready]])
        self._wc = np.vstack([self._wc, s[:, None] - self.delay[None, :]])
        self._wr = np.vstack([self._wr, r[ready]])
        self._wv = np.vstack([self._wv, v[ready]])
        self._pending_t = [t[~ready]] if (~ready).any() else []
        self._pending_r = [r[~ready]] if (~ready).any() else []
        self._pending_v = [v[~ready]] if (~ready).any() else []
        # samples arrive in stamp order: odometry before the last mapped sample
        # (but the one bracketing it) is no longer needed
        first = max(0, int(np.searchsorted(ot, t[ready][-1], side="right")) - 2)
        self._odom = self._odom[first:]
        return self._emit(final)

    def _emit(self, final: bool) -> list[ProfileBlock]:
        """Profile points that became final: grid, wheels, fusion, high-pass, detection, quality."""
        x = self._grid(final)
        if x is None:
            return []
        r, measured = self._wheels_at(x)
        fused = {rail: fuse_rail(r[:, cols], measured[:, cols], self.sigma_r[cols], self._w[cols])
                 for rail, cols in (("left", self.left), ("right", self.right))}
        left, right = self._drift.apply(fused["left"][0], fused["right"][0])
        blk = ProfileBlock(x, left, right, fused["left"][1], fused["right"][1], self._final_stamps(x))
        if self.detector is not None:
            blk.defects = self.detector.add(x, blk.left_m, blk.right_m)
        if self.quality is not None:
            blk.quality = self.quality.add(x, blk.left_m, blk.right_m)
        self._next_i = int(round(x[-1] / self.cfg.dx_m)) + 1
        self._trim(x[-1])
        return [blk]

    def _grid(self, final: bool) -> np.ndarray | None:
        """Grid points (m) that every wheel has passed and that were not emitted yet."""
        dx = self.cfg.dx_m
        c = self._wc
        if c.shape[0] < 2:
            return None
        if self._next_i is None:
            self._next_i = int(np.ceil(c[0].max() / dx))    # first point every wheel has seen
        # final where every wheel has passed it (the last sample is ahead of it)
        last_i = int(np.floor(c[-1].min() / dx)) - (0 if final else 1)
        if last_i < self._next_i:
            return None
        return np.arange(self._next_i, last_i + 1) * dx

    def _wheels_at(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each wheel's roughness at the grid points (linear in chainage), and whether its
        channel was measured there: a wheel whose channel was missing around a point does
        not vote (its estimate is the filter's prediction)."""
        c = self._wc
        r = np.column_stack([np.interp(x, c[:, j], self._wr[:, j]) for j in range(c.shape[1])])
        measured = np.column_stack([np.interp(x, c[:, j], self._wv[:, j]) for j in range(c.shape[1])]) > 0.999
        return r, measured

    def _final_stamps(self, x: np.ndarray) -> np.ndarray:
        """Stamp (ns) at which each point became final: when the last wheel passed it."""
        jl = int(np.argmax(self.delay))
        return np.interp(x, self._wc[:, jl], self._wt.astype(float)).astype(np.int64)

    def _trim(self, x_last_m: float) -> None:
        """Keep only the mapped samples that later grid points still need."""
        c = self._wc
        keep_from = max(0, int(np.searchsorted(c[:, 0], x_last_m - 1.0)) - 2)
        keep_from = min(keep_from, max(0, c.shape[0] - 2))
        self._wt, self._wc, self._wr = self._wt[keep_from:], c[keep_from:], self._wr[keep_from:]
        self._wv = self._wv[keep_from:]
