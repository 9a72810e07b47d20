"""Error models of the measurements: the odometry (scale, slip/slide, GNSS-like fixes) and
the accelerometer channels (sensitivity error, gain drift, a stuck value).

They act on a simulated run after the fact, as real sensors do on the true motion:
the vehicle model, the rails and the true chainage stay as they are.

Odometry (a tachometer on a worn wheel plus occasional position fixes):
    v_odo(t) = (1 + scale_error) · v(t) · (1 − Σ_k depth_k · sin²(π (t − t_k) / T_k))   (slides, t_k ≤ t ≤ t_k + T_k)
    s_odo(t) = s_fix + ∫_{t_fix}^{t} v_odo dt      (dead reckoning from the last fix)
A fix every ``fix_every_m`` of true distance (and at the start) resets s_odo to the true
chainage plus N(0, fix_sigma_m²) and is flagged by pose.covariance[0] = fix_sigma_m²;
a dead-reckoned message carries covariance[0] = (0.25 m + 2 % of the distance since the fix)².
A slide (braking) has depth > 0, a slip (traction) depth < 0.

Channels: a_meas,j(t) = g_j · (1 + drift_j · t / T) · a_j(t), frozen at its value from
``stuck_s`` on (a stuck sensor).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

DEAD_RECKONING_SIGMA_M = 0.25
DEAD_RECKONING_GROWTH = 0.02


@dataclass(frozen=True)
class Slide:
    """A wheel slide (depth > 0: the odometry reads slow) or slip (depth < 0)."""

    start_s: float
    duration_s: float
    depth: float              # peak relative speed error

    def __post_init__(self) -> None:
        if not (self.duration_s > 0 and -1.0 < self.depth < 1.0):
            raise ValueError(f"a slide needs a positive duration and |depth| < 1, got {self}")


@dataclass(frozen=True)
class OdometryFaults:
    scale_error: float = 0.0                  # odometry reads (1 + e) × the distance run
    slides: tuple[Slide, ...] = ()
    fix_every_m: float = 0.0                  # 0: a fix at the start only
    fix_sigma_m: float = 0.005

    def __post_init__(self) -> None:
        if not (-0.5 < self.scale_error < 0.5):
            raise ValueError(f"odometry scale error must be within ±50 %, got {self.scale_error}")
        if self.fix_every_m < 0 or self.fix_sigma_m <= 0:
            raise ValueError("fix spacing must not be negative and the fix sigma must be positive")

    @property
    def active(self) -> bool:
        return bool(self.scale_error or self.slides or self.fix_every_m)

    def speed_factor(self, t_s: np.ndarray) -> np.ndarray:
        """v_odo / v at times t."""
        f = np.full(np.shape(t_s), 1.0 + self.scale_error)
        for sl in self.slides:
            u = (np.asarray(t_s) - sl.start_s) / sl.duration_s
            inside = (u >= 0) & (u <= 1)
            f = f * np.where(inside, 1.0 - sl.depth * np.sin(np.pi * np.clip(u, 0, 1)) ** 2, 1.0)
        return f

    def readings(self, t_s: np.ndarray, chainage_m: np.ndarray, speed_mps: np.ndarray, seed: int = 0,
                 message_every: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(s_odo, v_odo, covariance[0]) at every sample of a run (true chainage and speed); a fix
        falls on a sample that is sent (a multiple of ``message_every``)."""
        return OdometryStream(self, seed, message_every).chunk(t_s, chainage_m, speed_mps)


class OdometryStream:
    """``OdometryFaults.readings`` chunk by chunk (simulator_node): the same readings as one call."""

    def __init__(self, faults: OdometryFaults, seed: int = 0, message_every: int = 1):
        self.f = faults
        self.every = message_every
        self.rng = np.random.default_rng([seed, 0x0D0])
        self.n = 0                    # samples so far
        self.s0: float | None = None  # true chainage at the start
        self.last: tuple[float, float, float] | None = None   # (t, v_odo, s_odo) of the last sample
        self.s_fix = 0.0
        self.k_fix = 0                # fix spacings reached
        self._pending = False         # a fix waiting for the next message

    def chunk(self, t_s: np.ndarray, chainage_m: np.ndarray, speed_mps: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        f = self.f
        v = speed_mps * f.speed_factor(t_s)
        if self.s0 is None:
            self.s0 = float(chainage_m[0])
        s = np.empty_like(chainage_m)
        cov = np.empty_like(chainage_m)
        pending = self._pending
        for k in range(t_s.size):
            i = self.n + k
            run = chainage_m[k] - self.s0
            if f.fix_every_m > 0 and int(run // f.fix_every_m) > self.k_fix:
                self.k_fix = int(run // f.fix_every_m)
                pending = True        # the fix goes out with the next message
            if i == 0 or (pending and i % self.every == 0):
                pending = False
                self.s_fix = float(chainage_m[k] + f.fix_sigma_m * self.rng.standard_normal())
                s[k], cov[k] = self.s_fix, f.fix_sigma_m ** 2
            else:
                tl, vl, sl = self.last
                s[k] = sl + 0.5 * (vl + v[k]) * (t_s[k] - tl)
                cov[k] = (DEAD_RECKONING_SIGMA_M + DEAD_RECKONING_GROWTH * (s[k] - self.s_fix)) ** 2
            self.last = (float(t_s[k]), float(v[k]), float(s[k]))
        self.n += t_s.size
        self._pending = pending
        return s, v, cov


@dataclass(frozen=True)
class ChannelFaults:
    """Per-channel sensor faults, by channel index (0..7, the order of messages.CHANNELS)."""

    gain: dict = field(default_factory=dict)      # j → sensitivity factor g_j (0.92: 8 % low)
    drift: dict = field(default_factory=dict)     # j → relative gain change over the run (0.2: +20 %)
    stuck_s: dict = field(default_factory=dict)   # j → time from which the channel holds its value

    def __post_init__(self) -> None:
        for name, d in (("gain", self.gain), ("drift", self.drift), ("stuck_s", self.stuck_s)):
            for j, val in d.items():
                if not (isinstance(j, int) and 0 <= j < 8):
                    raise ValueError(f"channel {name}: index {j!r} is not 0..7")
                if name == "gain" and not val > 0:
                    raise ValueError(f"channel gain must be positive, got {val}")
                if name == "drift" and not val > -1:
                    raise ValueError(f"channel drift must be above -100 %, got {val}")
                if name == "stuck_s" and not val >= 0:
                    raise ValueError(f"stuck time must not be negative, got {val}")

    @property
    def active(self) -> bool:
        return bool(self.gain or self.drift or self.stuck_s)

    def apply(self, t_s: np.ndarray, accel: np.ndarray, duration_s: float,
              stuck_values: dict | None = None) -> np.ndarray:
        """The faulty measurements at times t (a chunk of a run of ``duration_s``).

        ``stuck_values`` carries a stuck channel's held value from chunk to chunk."""
        out = np.array(accel, dtype=float, copy=True)
        for j, g in self.gain.items():
            out[:, j] *= g
        for j, d in self.drift.items():
            out[:, j] *= 1.0 + d * np.asarray(t_s) / duration_s
        held = {} if stuck_values is None else stuck_values
        for j, ts in self.stuck_s.items():
            after = np.asarray(t_s) >= ts
            if after.any():
                if j not in held:
                    held[j] = float(out[np.argmax(after), j])
                out[after, j] = held[j]
        return out


def apply_faults(result, odometry: OdometryFaults | None = None, channels: ChannelFaults | None = None,
                 seed: int = 0, odom_rate_Hz: float = 100.0):  # pipeline.recording.ODOM_RATE_HZ
    """A SimResult with faulty measurements (accel, and the odometry it would report); truth kept."""
    if channels is not None and channels.active:
        result.accel = channels.apply(result.t_s, result.accel, result.duration_s)
        result.config["channel_faults"] = {"gain": channels.gain, "drift": channels.drift,
                                           "stuck_s": channels.stuck_s}
    if odometry is not None and odometry.active:
        result.odom_chainage_m, result.odom_speed_mps, result.odom_cov_m2 = odometry.readings(
            result.t_s, result.chainage_m, result.speed_mps, seed, max(1, int(round(result.fs_Hz / odom_rate_Hz))))
        result.config["odometry_faults"] = {"scale_error": odometry.scale_error, "fix_every_m": odometry.fix_every_m,
                                            "fix_sigma_m": odometry.fix_sigma_m,
                                            "slides": [[s.start_s, s.duration_s, s.depth] for s in odometry.slides]}
    return result


class ChunkFaults:
    """A scenario's faults applied to a run sent in chunks (simulator_node), as ``apply_faults``
    does to a whole run (the same readings; a stuck value carries over)."""

    def __init__(self, odometry: OdometryFaults | None, channels: ChannelFaults | None, duration_s: float,
                 seed: int = 0, fs_Hz: float = 1000.0, odom_rate_Hz: float = 100.0):
        self.odo = OdometryStream(odometry, seed, max(1, int(round(fs_Hz / odom_rate_Hz)))) \
            if odometry is not None and odometry.active else None
        self.channels = channels if channels is not None and channels.active else None
        self.duration_s = duration_s
        self._held: dict = {}

    def __call__(self, chunk):
        if self.channels is not None:
            chunk.accel = self.channels.apply(chunk.t_s, chunk.accel, self.duration_s, self._held)
        if self.odo is not None:
            chunk.odom_chainage_m, chunk.odom_speed_mps, chunk.odom_cov_m2 = self.odo.chunk(
                chunk.t_s, chunk.chainage_m, chunk.speed_mps)
        return chunk
