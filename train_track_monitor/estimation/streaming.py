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

Start-up and restarts. Accelerations cannot observe the two integration
constants of each wheel's profile (its height and slope where the filter
starts): the steady filter map F has a double pole at z = 1 per wheel (the
model's double zero at DC), so a cold start leaves an offset and a ramp,
which the drift high-pass removes over its 1000 m but which any band
analysis (scores, quality index, defects) sees as a step at the start, for
about the band's longest wavelength; on top, the fast poles of F (τ ≈ 13 ms)
decay in 5 τ. A point is therefore ``valid`` (``ProfileBlock.valid``,
profile.csv, the message's ``valid`` field) from λ_max(D1) = 25 m plus the
distance run in 5 τ after the first point of a (re)start; before, its σ is
inflated to hypot(σ, |value|) (as uncertain as the value itself). Measured
(continuous rail, S2-like, 20 m windows after a cold start): D1 correlation
0.978, 0.997, 0.999 for 0–20, 10–30, 20–40 m. The one pole pair of F between
(22.4 Hz, τ = 2.9 s) and the undamped wheelset modes keep a single wheel's
cold start visible in the short band much longer (cold minus warm filter:
15 µm of the band's 85 µm RMS, still 11 µm after 200 m), but in the fused
profile the worst 50 m window of the short band is ≥ 0.999 from 20 m.

The accelerometers' low-pass (model/sensor.py) delays what the filter sees by
its group delay τ₀: each estimate is mapped at its sample's stamp minus τ₀.
Allocation is bounded by ``intake.FaultLimits``: samples waiting for
odometry beyond ``max_unmapped_s`` are dropped (oldest first); samples slower
than ``min_speed_mps`` (standstill) or not ahead of the furthest chainage
mapped (reversing) are not mapped; mapped samples further apart than
``max_gap_mapped_m`` are not bridged (the profile closes and starts afresh
after the gap, as after ``relocalise``), so one emission never spans more
than the chainage the train can cover.

Acceleration-only estimates drift at long wavelengths (the sensitivity falls
with ω²); the fused profile is passed through a causal 2nd-order Butterworth
high-pass in chainage (default cut-off wavelength 1000 m, outside every
scored band) so that the published profile stays near zero mean.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy._core.multiarray import interp as _interp   # np.interp's compiled routine (real values), without
#                                                        its wrapper's checks (a few µs a call, the node's)
from ..detection.defects import DefectDetector
from ..detection.filters import BANDS_M
from ..detection.quality import QualityIndex
from ..detection.saturation import SaturationGuard
from .baselines import AugmentedKalmanFilter, DoubleIntegration
from .chainage import ChainageFusion
from .health import SensorHealth
from .rows import Rows
from .uncertainty import BandSigma
from .config import METHODS, EstimatorConfig
from .dkf import SteadyStateDKF
from .fusion import DriftHighpass, fuse_rail, fusion_weights, vote_weights, wheel_sum
from ..model.sensor import AccelLowpass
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
    valid: np.ndarray | None = None                        # False while the filter settles (None: all valid)

    @staticmethod
    def concat(blocks: list["ProfileBlock"]) -> "ProfileBlock":
        if not blocks:
            z = np.zeros(0)
            return ProfileBlock(z, z, z, z, z, np.zeros(0, np.int64))
        out = ProfileBlock(*(np.concatenate([getattr(b, f) for b in blocks]) for f in
                             ("x_m", "left_m", "right_m", "left_sigma_m", "right_sigma_m", "final_stamp_ns")))
        out.defects = [d for b in blocks for d in b.defects]
        out.quality = [q for b in blocks for q in b.quality]
        out.valid = np.concatenate([b.valid_mask for b in blocks])
        return out

    @property
    def valid_mask(self) -> np.ndarray:
        return np.ones(self.x_m.size, bool) if self.valid is None else self.valid


def hermite_chainage(t_ns: np.ndarray, odom_t_ns: np.ndarray, odom_s_m: np.ndarray,
                     odom_v_mps: np.ndarray) -> np.ndarray:
    """Chainage at stamps t from odometry (s, v) by cubic Hermite interpolation
    (exact for a constant acceleration); beyond the last message, s + v Δt."""
    to = (odom_t_ns - odom_t_ns[0]) * 1e-9
    t = (np.asarray(t_ns) - odom_t_ns[0]) * 1e-9
    if to.size == 1:
        return odom_s_m[0] + odom_v_mps[0] * t
    i = np.minimum(np.maximum(to.searchsorted(t, side="right") - 1, 0), to.size - 2)
    i1 = i + 1
    ti = to[i]
    h = to[i1] - ti
    u = (t - ti) / h
    u2, u3 = u**2, u**3
    h00, h10, h01, h11 = 2 * u3 - 3 * u2 + 1, u3 - 2 * u2 + u, -2 * u3 + 3 * u2, u3 - u2
    s = h00 * odom_s_m[i] + h10 * h * odom_v_mps[i] + h01 * odom_s_m[i1] + h11 * h * odom_v_mps[i1]
    if t.max() > to[-1]:
        s = np.where(t > to[-1], odom_s_m[-1] + odom_v_mps[-1] * (t - to[-1]), s)
    return np.where(t < 0, odom_s_m[0] + odom_v_mps[0] * t, s) if t.min() < 0 else s


def fast_transient_s(filt, e_folds: float = 5.0, slow_s: float = 1.0) -> float:
    """``e_folds`` time constants of the slowest decaying pole of the steady DKF's map F
    among those faster than ``slow_s`` (module docstring: the poles beyond are the drift of
    the integration constants and the marginal wheelset modes); 0 for the rivals."""
    if not isinstance(filt, SteadyStateDKF):
        return 0.0
    mag = np.abs(np.linalg.eigvals(filt.F))
    tau = np.where(mag > 0, -filt.m.dt / np.log(np.clip(mag, 1e-300, 1 - 1e-15)), 0.0)
    fast = tau[tau < slow_s]
    return float(e_folds * fast.max()) if fast.size else 0.0


class _Window(Rows):
    """The mapped samples that later grid points still need: stamps ``t``, chainage per wheel
    ``c``, roughness per wheel ``r``, measured / saturated per wheel ``v`` (≈ 500 rows at 150 km/h)."""

    def __init__(self, n_wheels: int, capacity: int = 2048):
        super().__init__(4 * n_wheels, capacity)          # c | r | v (2 per wheel)
        self.n = n_wheels

    @property
    def c(self) -> np.ndarray:
        return self._f[self.lo:self.hi, :self.n]

    @property
    def r(self) -> np.ndarray:
        return self._f[self.lo:self.hi, self.n:2 * self.n]

    @property
    def v(self) -> np.ndarray:
        return self._f[self.lo:self.hi, 2 * self.n:]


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
        self._last_wheel = int(np.argmax(self.delay))        # the wheel that passes a point last
        self.wheel_radius_m = vehicle.wheel_radius_m         # the detector's squat envelopes
        rails = vehicle.rail_of_wheel()
        self.left = [j for j, r in enumerate(rails) if r == "left"]
        self.right = [j for j, r in enumerate(rails) if r == "right"]
        self.model = model
        self.lowpass = AccelLowpass(self.cfg.sensor.lowpass_order, self.cfg.sensor.lowpass_Hz, 1.0 / model.dt)
        self._lag_ns = int(round(self.lowpass.group_delay_s * 1e9))   # τ₀ (module docstring)
        self.filter = self._make_filter()
        self.settle_s = fast_transient_s(self.filter)
        self.sigma_r = self.filter.sigma_p / self.kH
        self._w = fusion_weights(self.sigma_r)        # 1/σ² (fusion.py)
        # the rails fused as one stack (rails × wheels: wheels, 1/σ², σ; and where every wheel votes,
        # Σ w_j and the fused σ, the same sums as fuse_rail's at each point), or one by one where their
        # wheel counts differ
        groups = [("left", "right")] if len(self.left) == len(self.right) else [("left",), ("right",)]
        self._rails = []
        for names in groups:
            cols = np.array([self.left if rail == "left" else self.right for rail in names])
            w, sigma_r = self._w[cols], self.sigma_r[cols]
            one = np.ones((1,) + w.shape, bool)
            self._rails.append((names, cols.reshape(-1), w, sigma_r, wheel_sum(w),
                                fuse_rail(np.zeros(one.shape), one, sigma_r, w)[1]))
        self._odom: list[tuple[int, float, float]] = []
        self._frame_ns: int | None = None
        self._s_max: float | None = None             # furthest leading chainage mapped (reversing check)
        self._moving = False                         # the last odometry at or above min_speed_mps
        self._resume_ns: int | None = None           # where motion resumed: the filter restarts there
        self.standstill_restarts = 0
        # the odometry is corrected by the data before it maps anything (chainage.py)
        self.chain = (ChainageFusion(self.delay, rails, 1.0 / model.dt, self.cfg.chainage)
                      if self.cfg.chainage.enabled else None)
        # suspect channels leave the fusion (health.py); σ in the scored band (uncertainty.py)
        self.health = SensorHealth(vehicle.sensor_names, rails, self.cfg.dx_m, self.cfg.intake.saturation_mps2,
                                   self.cfg.health) if self.cfg.health.enabled else None
        self.band_sigma = BandSigma(self.cfg.dx_m, {"left": self.left, "right": self.right},
                                    self.cfg.uncertainty) if self.cfg.uncertainty.enabled else None
        g = np.asarray(self.cfg.calibration.channel_gains, float)
        if g.shape != (len(rails),) or not np.all(g > 0):
            raise ValueError(f"channel_gains must be {len(rails)} positive numbers, got {list(g)}")
        self._gains = g if np.any(g != 1.0) else None      # calibrated relative sensitivities
        self._reset_stream()
        self.restarts = 0
        self.relocalisations = 0
        self.odometry_rejoins = 0                     # jumps that were fixes catching up (relocalise)
        self.samples_in = 0
        self.samples_skipped = 0
        self.unmapped = {"slow": 0, "reversing": 0, "before_odometry": 0, "waited_too_long": 0}
        self.chainage_gaps = 0
        self.defects_unsettled = 0                   # detections in the unsettled start of a stretch (dropped)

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
        if self.chain is not None:
            self.chain.reset_signals()
        if self.health is not None:
            self.health.restart()                        # the filter's restart is not a profile step
        self._vw_last: dict[str, tuple] = {}             # the fusion weights of the last point, per rail:
        #                                                  normalised, and as given
        self._vw_is_w: dict[str, bool] = {}              # … and whether they were w (every wheel voted)
        self._offset: dict[str, float] = {}
        self._dkf_t = np.zeros(0, np.int64)          # stamps of samples inside the filter's block buffer
        self._dkf_v = np.zeros((0, 2 * n_wheels), bool)   # measured, then saturated (intake.Segment), per wheel
        self._pend = Rows(3 * n_wheels)             # estimates waiting for odometry: stamps, roughness per
        #                                              wheel, 1 where its channel was measured; saturated
        self._reset_mapping()

    def _reset_mapping(self) -> None:
        """A new profile stretch: mapping, fusion, high-pass, detector, quality index."""
        n_wheels = len(self.delay)
        self._win = _Window(n_wheels)                # mapped samples: stamps, chainage, roughness per wheel, and
        #                                              1 where the wheel's channel was measured; saturated
        self._next_i: int | None = None              # next grid index to emit
        self._settled_x: float | None = None         # first chainage the (re)started filter has settled for
        self._drift = DriftHighpass(self.cfg.dx_m, self.cfg.highpass_wavelength_m)
        if self.band_sigma is not None:              # its filters follow the fusion and the high-pass
            self.band_sigma.reset()
        self.detector = (DefectDetector(self.cfg.dx_m, self.cfg.detector, self.wheel_radius_m)
                         if self.cfg.detect else None)
        self.guard = SaturationGuard(self.cfg.dx_m, self.detector.limits if self.detector is not None else None)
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

    def relocalise(self, odom: list[tuple[int, float, float]]) -> list[ProfileBlock]:
        """The odometry moved to another chainage or time (a confirmed re-localisation, a
        wrong earlier stamp, a source restart; ``intake.OdometryGate``): close the profile
        in the old frame with the samples before the new messages, then map the rest in
        the new frame from a fresh grid. The filter keeps running.

        A jump that lands where the wheelbase-corrected chainage already is (``_rejoins``) is
        not a re-localisation: it is a fix correcting the odometry's drift since the last one
        (T2: 0.7 % slow and two slides, 7 m at a fix after 500 m, past the gate's 5 m), and the
        messages go to the chainage fusion as any other (counted in ``odometry_rejoins``)."""
        if self._rejoins(odom):
            self.odometry_rejoins += 1
            return [b for o in odom for b in self.add_odometry(*o)]
        # the samples stamped before the new messages stay in the old frame; after a step back in
        # time (the new messages stamped before the old ones) every sample so far does
        stepped_back = bool(self._odom) and odom[0][0] <= self._odom[-1][0]
        if stepped_back:
            self._take(self.filter.flush())
        out = self._map_pending(final=True, before_ns=None if stepped_back else odom[0][0]) + self._close_stretch()
        self._reset_mapping()
        self._s_max = None
        if self.chain is not None:                   # the ruler's odometry was of the old frame
            rails = ["left" if j in self.left else "right" for j in range(len(self.delay))]
            self.chain = ChainageFusion(self.delay, rails, 1.0 / self.model.dt, self.cfg.chainage)
        self._odom = [tuple(o) for o in odom]
        self._frame_ns = odom[0][0]                  # samples before it belong to the old frame
        self.relocalisations += 1
        return out + self._map_pending(final=False)

    def _rejoins(self, odom: list[tuple[int, float, float]]) -> bool:
        """Whether the first of the new messages is within max(1 m, 3σ of the corrected chainage)
        of where the corrected odometry, carried on at the mean of its speed and the new one's,
        puts the train then."""
        if self.chain is None or not self._odom or odom[0][0] <= self._odom[-1][0]:
            return False
        t_ns, s_m, v_mps = self._odom[-1]                  # the last corrected odometry released (~1.5 s back)
        pred = s_m + 0.5 * (v_mps + odom[0][2]) * (odom[0][0] - t_ns) * 1e-9     # trapezoid: braking
        return abs(odom[0][1] - pred) <= max(1.0, 3.0 * self.chain.chainage_sigma_m(pred))

    def _settled(self, defects: list[dict]) -> list[dict]:
        """Defects where the filter had settled: one that reaches into the invalid start of a
        stretch (a cold start's step, not the rail) is not reported, only counted."""
        if self._settled_x is None:
            return defects
        keep = [d for d in defects if d["chainage_m"] - 0.5 * d.get("length_m", 0.0) >= self._settled_x]
        self.defects_unsettled += len(defects) - len(keep)
        return keep

    def _close_stretch(self) -> list[ProfileBlock]:
        """Judge the last defects and quality segments of the current stretch."""
        tail_d = self._settled(self.guard.finish(self.detector.finish())) if self.detector is not None else []
        tail_q = self.quality.finish() if self.quality is not None else []
        if not (tail_d or tail_q):
            return []
        z = np.zeros(0)
        blk = ProfileBlock(z, z, z, z, z, np.zeros(0, np.int64))
        blk.defects, blk.quality = tail_d, tail_q
        self._add_bounds(blk)
        return [blk]

    def _add_bounds(self, blk: ProfileBlock) -> None:
        """A block's defects get depth ± and location ±, its quality segments their ± (uncertainty.py)."""
        if self.band_sigma is not None:
            blk.defects, blk.quality = self.band_sigma.bounds(
                blk.x_m, blk.defects, blk.quality,
                self.chain.chainage_sigma_m if self.chain is not None else (lambda x_m: 0.0))

    # ------------------------------------------------------------ inputs
    def add_odometry(self, stamp_ns: int, chainage_m: float, speed_mps: float, variance_m2: float = 0.0
                     ) -> list[ProfileBlock]:
        """One odometry message (chainage of the leading wheelset m, speed m/s, pose.covariance[0] m²)."""
        if self.chain is not None:
            released = self.chain.add_odometry(stamp_ns, chainage_m, speed_mps, variance_m2)
            if not any([self._append_odom(*o) for o in released]):
                return []
            stamp_ns = self._odom[-1][0]
        elif not self._append_odom(stamp_ns, chainage_m, speed_mps):
            return []  # stale or repeated odometry: ignored (the node counts it)
        # mapping and fusion run when samples arrive (add_samples); here only when
        # samples are waiting for this very message (odometry behind the samples)
        if len(self._pend) and self._pend.t[0] <= stamp_ns:
            return self._map_pending(final=False)
        return []

    def add_odometry_many(self, stamps_ns: np.ndarray, chainage_m: np.ndarray, speed_mps: np.ndarray,
                          variance_m2: np.ndarray | None = None) -> list[ProfileBlock]:
        """Several odometry messages at once, for an offline driver that gives the samples
        right after: the next ``add_samples`` (or ``finish``) maps what they cover. The same
        as ``add_odometry`` one after the other, in one vectorised pass."""
        st, s_, v = np.asarray(stamps_ns, np.int64), np.asarray(chainage_m, float), np.asarray(speed_mps, float)
        if self.chain is None:
            self._append_odom_many(st, s_, v)
        else:
            released = self.chain.add_odometry_many(st, s_, v, variance_m2)
            if released:
                self._append_odom_many(*(np.array(col) for col in zip(*released)))
        return []

    def _append_odom(self, stamp_ns: int, chainage_m: float, speed_mps: float) -> bool:
        """Keep an odometry message unless it is not newer than the last one."""
        if self._odom and stamp_ns <= self._odom[-1][0]:
            return False
        self._odom.append((int(stamp_ns), float(chainage_m), float(speed_mps)))
        moving = abs(speed_mps) >= self.cfg.limits.min_speed_mps
        if moving and not self._moving and len(self._odom) > 1:
            self._resume_ns = int(stamp_ns)          # the filter saw only noise while stopped
        self._moving = moving
        return True

    def _append_odom_many(self, st: np.ndarray, s_: np.ndarray, v: np.ndarray) -> None:
        """``_append_odom`` of each message in turn, vectorised."""
        if not st.size:
            return
        last = self._odom[-1][0] if self._odom else np.iinfo(np.int64).min
        keep = st.astype(np.int64) > np.maximum.accumulate(np.concatenate(([last], st[:-1])).astype(np.int64))
        if not keep.all():
            st, s_, v = st[keep], s_[keep], v[keep]
            if not st.size:
                return
        n_before = len(self._odom)
        self._odom += zip(st.astype(np.int64).tolist(), s_.astype(float).tolist(), v.astype(float).tolist())
        moving = np.abs(v) >= self.cfg.limits.min_speed_mps
        resume = moving & ~np.concatenate(([self._moving], moving[:-1])) & (n_before + np.arange(1, st.size + 1) > 1)
        if resume.any():
            self._resume_ns = int(st[np.flatnonzero(resume)[-1]])   # the filter saw only noise while stopped
        self._moving = bool(moving[-1])

    def add_samples(self, stamps_ns: np.ndarray, accel: np.ndarray, saturated: np.ndarray | None = None
                    ) -> list[ProfileBlock]:
        """A block of samples (L stamps, L×8 m/s²); NaN rows skip their updates. ``saturated``
        (L×8 bool): values the intake found saturated (the profile there is marked, ``guard``)."""
        sat = np.zeros(np.shape(accel), bool) if saturated is None else np.asarray(saturated, bool)
        stamps_ns = np.asarray(stamps_ns, dtype=np.int64)
        span_ns = self.cfg.limits.max_unmapped_s * 0.25e9
        if stamps_ns.size > 1 and stamps_ns[-1] - stamps_ns[0] > span_ns:
            # a block longer than a quarter of max_unmapped_s goes in pieces (in turn, not nested:
            # an hour in one call is ~500 of them): its oldest samples would otherwise be dropped as
            # waiting too long before the block's odometry is mapped
            out, i, n = [], 0, stamps_ns.size
            while i < n:
                k = i + max(int(np.searchsorted(stamps_ns[i:], stamps_ns[i] + span_ns, side="right")), 1)
                k = min(k, n if i else n - 1)            # (never the whole block again: stamps out of order)
                out += self.add_samples(stamps_ns[i:k], accel[i:k], sat[i:k])
                i = k
            return out
        if self._resume_ns is not None and stamps_ns.size and stamps_ns[-1] >= self._resume_ns:
            # motion resumed after a standstill (or a reversal): the filter restarts cold there
            k = int(np.searchsorted(stamps_ns, self._resume_ns))
            self._resume_ns = None
            out = self.add_samples(stamps_ns[:k], accel[:k], sat[:k]) if k else []
            out += self.restart()
            self.restarts -= 1
            self.standstill_restarts += 1
            return out + self.add_samples(stamps_ns[k:], accel[k:], sat[k:])
        accel = np.asarray(accel, dtype=float)
        if self.health is not None:                      # a saturated value (filled with the limit) is not
            #                                              the channel clipping: one deep defect
            self.health.add_raw(np.where(sat, np.nan, accel) if sat.any() else accel, stamps_ns)
        if self._gains is not None:
            accel = accel / self._gains                  # calibrated relative sensitivities
        self.samples_in += accel.shape[0]
        finite = np.isfinite(accel)
        if not finite.all():
            self.samples_skipped += int((~np.all(finite, axis=1)).sum())
        self._dkf_t = np.concatenate([self._dkf_t, stamps_ns])   # (a copy: the caller's array may change)
        self._dkf_v = np.concatenate([self._dkf_v, np.concatenate([finite, sat], axis=1)])   # (vstack: 2 µs more)
        self._take(self.filter.push(accel))
        return self._map_pending(final=False)

    def finish(self) -> list[ProfileBlock]:
        """End of data: map what waits (extrapolating odometry), emit the rest, and
        judge the last defects and quality segments."""
        self._take(self.filter.flush())
        if self.chain is not None:                   # the corrected odometry still held back (chainage.py)
            for o in self.chain.flush():
                self._append_odom(*o)
        return self._map_pending(final=True) + self._close_stretch()

    def _take(self, p: np.ndarray) -> None:
        """Estimates out of the DKF, in sample order, join the odometry queue."""
        k = p.shape[0]
        if k:
            r = p / self.kH
            self._pend.append(self._dkf_t[:k] - self._lag_ns, r, self._dkf_v[:k])
            if self.chain is not None:                   # the wheels' estimates also feed the ruler
                for o in self.chain.add_signals(self._dkf_t[:k], r, self._dkf_v[:k, :p.shape[1]]):
                    self._append_odom(*o)
            self._dkf_t, self._dkf_v = self._dkf_t[k:], self._dkf_v[k:]
            self._bound_pending()

    def _bound_pending(self) -> None:
        """Samples waiting for odometry longer than ``max_unmapped_s`` are dropped, oldest first."""
        t = self._pend.t
        oldest = t[-1] - self.cfg.limits.max_unmapped_s * 1e9
        if t.min() < oldest:                             # (one reduction where none is that old)
            old = t < oldest
            self.unmapped["waited_too_long"] += int(old.sum())
            self._pend.keep(~old)

    def settle_distance_m(self) -> float:
        """How far after a (re)start the profile is marked invalid (module docstring): the
        longest wavelength of the D1 band plus the distance run while the filter's fast
        transient decays (``settle_s``, at the latest odometry speed)."""
        v = abs(self._odom[-1][2]) if self._odom else 0.0
        return BANDS_M["D1"][1] + v * self.settle_s

    # ---------------------------------------------------------- internals
    def _map_pending(self, final: bool, before_ns: int | None = None) -> list[ProfileBlock]:
        if not len(self._pend) or not self._odom:
            return []
        t, f = self._pend.t, self._pend.f
        odom = self._odom
        ot_, os_, ov = zip(*odom)
        ot, os_, ov = np.array(ot_, np.int64), np.array(os_, float), np.array(ov, float)
        ready = np.ones(t.size, bool) if final else t <= ot[-1]
        if before_ns is not None:
            ready &= t < before_ns
        k = int(np.count_nonzero(ready))
        if not k:
            return []
        if ready[:k].all():                          # the first k (samples in stamp order: the usual case)
            t, f = t[:k], f[:k]
            self._pend.drop(k)
        else:
            t, f = t[ready], f[ready]
            self._pend.keep(~ready)
        n = len(self.delay)
        r, v = f[:, :n], f[:, n:]
        lim = self.cfg.limits
        s = hermite_chainage(t, ot, os_, ov)
        # what is not mapped: samples of an old frame (before a relocalisation), standstill and
        # creeping (the model's band is not excited), reversing (chainage mapped already; this also
        # drops a restarted stream's samples until the odometry follows it)
        slow = np.abs(_interp(t, ot, ov)) < lim.min_speed_mps
        prev = -np.inf if self._s_max is None else self._s_max
        ahead = s > np.maximum.accumulate(np.concatenate(([prev], s[:-1])))
        keep = ~slow & ahead
        if self._frame_ns is not None:
            early = t < self._frame_ns
            keep &= ~early
        if not keep.all():
            if self._frame_ns is None:
                early = np.zeros(t.size, bool)
            self.unmapped["before_odometry"] += int(early.sum())
            self.unmapped["slow"] += int((~early & slow).sum())
            self.unmapped["reversing"] += int((~early & ~slow & ~ahead).sum())
            t, r, v, s = t[keep], r[keep], v[keep], s[keep]
        if t.size:
            # samples processed in stamp order: odometry before the last one mapped (but the
            # one bracketing it) is no longer needed
            first = max(0, int(ot.searchsorted(t[-1], side="right")) - 2)
            self._odom = self._odom[first:]
        out: list[ProfileBlock] = []
        # a chainage gap wider than max_gap_mapped_m is not bridged: close the stretch, start afresh
        wide = s[1:] - s[:-1] > lim.max_gap_mapped_m          # (np.diff, without its wrapper)
        if (s.size and np.isfinite(prev) and s[0] - prev > lim.max_gap_mapped_m) or wide.any():
            gaps = np.flatnonzero(np.diff(np.concatenate(([prev] if np.isfinite(prev) else s[:1], s)))
                                  > lim.max_gap_mapped_m)
            bounds = [0, *gaps.tolist(), t.size]
        else:
            bounds = [0, t.size]                     # no gap (the usual call)
        for j, (lo, hi) in enumerate(zip(bounds[:-1], bounds[1:])):
            if j > 0:
                out += self._emit(True) + self._close_stretch()
                self._reset_mapping()
                self._s_max = None
                self.chainage_gaps += 1
            if hi > lo:
                self._win.append(t[lo:hi], s[lo:hi, None] - self.delay[None, :], r[lo:hi], v[lo:hi])
                self._s_max = float(s[hi - 1])
        return out + self._emit(final)

    def _emit(self, final: bool) -> list[ProfileBlock]:
        """Profile points that became final: grid, wheels, fusion, high-pass, detection, quality."""
        x = self._grid(final)
        if x is None:
            return []
        n = len(self.delay)
        # where the estimate depends on saturated input: each wheel's saturated flag at the points too
        r, measured, sat = self._wheels_at(x, saturated=bool(self._win.v[:, n:].any() or self.guard.stretches))
        final_ns = self._final_stamps(x)
        if self.health is not None:                      # a suspect channel's wheel leaves its rail's fusion
            fw = self.health.fusion_mask(x, r, measured, final_ns)
            if fw is not None:                           # (None: every weight 1)
                measured = measured & fw
        every = bool(measured.all())                     # every wheel votes at every point (the usual case)
        fused, wheels = {}, {}
        for names, cols, w, sigma_r, w_sum, sigma_all in self._rails:   # points × rails × wheels
            shape = (x.size, len(names), w.shape[1])
            r_rails = r[:, cols].reshape(shape)
            if every:                                    # the vote weights are w at each point: fuse_rail's
                mean = wheel_sum(r_rails * w) / w_sum    # sums on one row (r̂ = Σ w_j r_j / Σ w_j), σ̂ made once
                sigma = np.repeat(sigma_all, x.size, axis=0) if self.band_sigma is None else None
                vw = w[None]                             # (one row for every point)
            else:
                m_rails = measured[:, cols].reshape(shape)
                vw = vote_weights(m_rails, w)
                mean, sigma = fuse_rail(r_rails, m_rails, sigma_r, w, vw)
            for i, rail in enumerate(names):
                wheels[rail] = r_rails[:, i]
                fused[rail] = (mean[:, i] + self._level_offset(rail, r_rails[:, i], vw[:, i], every),
                               None if sigma is None else sigma[:, i], vw[:, i])
        left, right = self._drift.apply(fused["left"][0], fused["right"][0])
        if self.band_sigma is not None:                  # σ in the scored band (uncertainty.py), both rails
            sl, sr = self.band_sigma.sigma_rails(("left", "right"), [wheels["left"], wheels["right"]],
                                                 [fused["left"][2], fused["right"][2]], [left, right],
                                                 same_rows=every)
            fused = {"left": (left, sl), "right": (right, sr)}
        valid = x >= self._settled_x
        if sat is not None:
            valid &= ~self.guard.mark(x, sat[:, self.left], sat[:, self.right])
        settled = bool(valid.all())
        sig = {rail: fused[rail][1] if settled else np.where(valid, fused[rail][1], np.hypot(fused[rail][1], z))
               for rail, z in (("left", left), ("right", right))}   # unsettled: as uncertain as the value itself
        blk = ProfileBlock(x, left, right, sig["left"], sig["right"], final_ns, valid=valid)
        if self.detector is not None:
            blk.defects = self._settled(self.guard.screen(self.detector.add(x, blk.left_m, blk.right_m),
                                                          self.detector.judged_to_m))
        if self.quality is not None:
            blk.quality = self.quality.add(x, blk.left_m, blk.right_m)
        self._add_bounds(blk)
        self._next_i = int(round(float(x[-1]) / self.cfg.dx_m)) + 1
        self._trim(x[-1])
        return [blk]

    def _level_offset(self, rail: str, r: np.ndarray, vw: np.ndarray, every: bool = False) -> np.ndarray:
        """``_level_change``, where ``every``: vw (one row) is w at every point; when it was at the last
        point too, nothing changes (no comparison needed)."""
        if every:
            if self._vw_is_w.get(rail, False):
                return self._offset.get(rail, 0.0)
            vw = np.broadcast_to(vw, r.shape)
        off = self._level_change(rail, r, vw)
        self._vw_is_w[rail] = every
        return off

    def _level_change(self, rail: str, r: np.ndarray, vw: np.ndarray) -> np.ndarray:
        """Keep the fused profile continuous where a rail's fusion weights change (a channel that
        dies or is judged suspect leaves, or comes back).

        Each wheel's estimate carries its own long-wavelength drift (cm over a run, removed by
        the high-pass afterwards); a change of the weights would turn the drifts' difference into
        a step, which rings in every band. At each change the level is carried over: the offset
        grows by the fused value with the old weights minus the one with the new, at that point."""
        last = self._vw_last.get(rail)
        if last is not None and bool((vw == last[1]).all()):
            return self._offset.get(rail, 0.0)        # the weights stay (so do the normalised): so does the level
        wn = vw / vw.sum(axis=1, keepdims=True)
        self._vw_last[rail] = (wn[-1:].copy(), vw[-1:].copy())
        last = None if last is None else last[0]
        if last is not None and np.array_equal(wn, np.broadcast_to(last, wn.shape)):
            return np.full(wn.shape[0], self._offset.get(rail, 0.0))        # the weights stay: so does the level
        prev = np.vstack([wn[:1] if last is None else last, wn[:-1]])
        jump = ((prev - wn) * r).sum(axis=1)                 # old-weight minus new-weight fusion at each point
        jump[np.all(np.abs(prev - wn) < 1e-12, axis=1)] = 0.0
        off = self._offset.get(rail, 0.0) + np.cumsum(jump)
        if off.size:
            self._offset[rail] = float(off[-1])
        return off

    def _grid(self, final: bool) -> np.ndarray | None:
        """Grid points (m) that every wheel has passed and that were not emitted yet."""
        dx = self.cfg.dx_m
        if len(self._win) < 2:
            return None
        c = self._win.c
        if self._next_i is None:
            self._next_i = int(np.ceil(c[0].max() / dx))    # first point every wheel has seen
            self._settled_x = self._next_i * dx + self.settle_distance_m()
        # final where every wheel has passed it (the last sample is ahead of it)
        last_i = int(np.floor(c[-1].min() / dx)) - (0 if final else 1)
        if last_i < self._next_i:
            return None
        lim = self.cfg.limits
        most = int((lim.max_speed_mps * lim.max_unmapped_s + lim.max_gap_mapped_m) / dx)
        if last_i - self._next_i > most:                # not reached through _map_pending: a last bound
            self._next_i = last_i - most
            self.chainage_gaps += 1
        return np.arange(self._next_i, last_i + 1) * dx

    def _wheels_at(self, x: np.ndarray, saturated: bool = False
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Each wheel's roughness at the grid points (linear in chainage), and whether its
        channel was measured there: a wheel whose channel was missing around a point does
        not vote (its estimate is the filter's prediction); with ``saturated``, also whether
        its input was saturated around the point (else None)."""
        f = self._win.f                                      # c | r | v columns of the window
        N, W = f.shape
        n = W // 4
        # np.interp for all wheels at once: wheel j's chainage is the leading one minus its delay d_j,
        # so its samples bracketing x are found on the leading wheel's at x + d_j (x is inside every
        # wheel's samples: _grid); then np.interp's own formula on wheel j's chainage. The queries go
        # wheel by wheel (each wheel's increasing: searchsorted starts from the last one found, 2x faster)
        lead = f[:, 0] + self.delay[0]
        i = np.ascontiguousarray(lead.searchsorted(x[None, :] + self.delay[:, None], side="right").T) - 1
        i = np.minimum(np.maximum(i, 0), N - 2)
        # the bracketing rows' chainage, roughness, measured (and saturated) of each wheel in one
        # gather each: flat index of row i, wheel j's column of each quantity (quantity × point × wheel,
        # each quantity's block contiguous); where every wheel was measured in every row held, the
        # interpolated flag is 1 wherever the bracket has a length ((1 − 1) / Δc · u + 1), not gathered
        every = bool((f[:, 2 * n:3 * n] == 1.0).all())
        q = 4 if saturated else (2 if every else 3)
        k = np.arange(0, q * n, n)[:, None, None] + (i * W + np.arange(n))
        flat = f.reshape(-1)
        at, nxt = flat[k], flat[k + W]
        xl = at[0]
        dxl = nxt[0] - xl
        u = x[:, None] - xl
        r = (nxt[1] - at[1]) / dxl * u + at[1]
        measured = (dxl != 0) if every else (nxt[2] - at[2]) / dxl * u + at[2] > 0.999
        sat = (nxt[3] - at[3]) / dxl * u + at[3] > 0 if saturated else None
        return r, measured, sat

    def _final_stamps(self, x: np.ndarray) -> np.ndarray:
        """Stamp (ns) at which each point became final: when the last wheel passed it."""
        return _interp(x, self._win.c[:, self._last_wheel], self._win.t.astype(float)).astype(np.int64)

    def _trim(self, x_last_m: float) -> None:
        """Keep only the mapped samples that later grid points still need."""
        c = self._win.c
        keep_from = max(0, int(np.searchsorted(c[:, 0], x_last_m - 1.0)) - 2)
        self._win.drop(min(keep_from, max(0, c.shape[0] - 2)))
