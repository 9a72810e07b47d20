"""``estimator_node``: axle-box accelerations and odometry in, rail roughness profiles out, in real time.

A thin shell around the same ``StreamingEstimator`` that ``estimate`` runs
offline: messages arrive as serialized CDR (``raw=True``), are decoded with
``io/messages.py``, aligned by stamp in the Imu form (``ImuAligner``) and
conditioned by the same ``InputConditioner`` as offline (order, holes, NaN,
saturation, dead and silent channels, restarts); odometry passes the same
``OdometryGate`` (outliers rejected, confirmed jumps re-localise the profile).
Allocation is bounded by ``FaultLimits`` (node parameters); an exception in
a callback is logged, counted and reported as ERROR on /diagnostics, the
stream restarts and the node keeps running.
Profiles go out on ``roughness/profile`` as they become final; the state of
the input and of the filter goes out on ``/diagnostics`` every second.
"""
from __future__ import annotations

import functools
import os
import time
from collections import deque
from pathlib import Path

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.timer import Timer
from sensor_msgs.msg import Imu, PointCloud2
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from ..io import cdr, messages as m
from ..estimation.intake import ODOM_ACCEPT, ODOM_REJECT, ImuAligner, InputConditioner, OdometryGate, drive
from ..estimation.setup import build_estimator
from ..estimation.settings import SETTINGS, config_from_values, write_params
from ..estimation.streaming import ProfileBlock
from ..model.modal import DEFAULT_MODES_ON_TRACK
from .common import Diagnostics, declare, qos_profile, run
from .markers import MARKERS_TOPIC, DefectMarkers, level_name
from .params import ESTIMATOR
from .usage import usage

STATUS_NAME = "train_track_monitor/estimator"
QUALITY_NAME = "train_track_monitor/track_quality"   # the latest 200 m segment (detection/quality.py)
CHAINAGE_NAME = "train_track_monitor/chainage"       # the odometry checked by the wheelbase (chainage.py)
SENSORS_NAME = "train_track_monitor/sensors"         # per-channel health (health.py)


class LatencyHistogram:
    """Profile latencies (ms) since the start in 1 ms bins up to 60 s: percentiles in bounded memory.
    ``add`` keeps each message's few latencies aside; they go into the bins together (one
    ``bincount``) before a percentile or the maximum is read, or once ``FOLD`` have waited."""

    FOLD = 10_000

    def __init__(self, top_ms: int = 60_000):
        self.counts = np.zeros(top_ms + 1, np.int64)
        self._max_ms = float("nan")
        self._waiting: list[np.ndarray] = []
        self._n_waiting = 0

    def add(self, lat_ms: np.ndarray) -> None:
        if lat_ms.size:
            self._waiting.append(lat_ms)
            self._n_waiting += lat_ms.size
            if self._n_waiting >= self.FOLD:
                self._fold()

    def _fold(self) -> None:
        if not self._waiting:
            return
        lat_ms = np.concatenate(self._waiting)
        self._waiting, self._n_waiting = [], 0
        top = self.counts.size - 1
        self.counts += np.bincount(np.clip(np.round(lat_ms), 0, top).astype(np.int64), minlength=top + 1)
        high = float(lat_ms.max())
        self._max_ms = max(self._max_ms, high) if np.isfinite(self._max_ms) else high

    @property
    def max_ms(self) -> float:
        self._fold()
        return self._max_ms

    def percentile(self, q: float) -> float:
        self._fold()
        n = int(self.counts.sum())
        if n == 0:
            return float("nan")
        return float(np.searchsorted(np.cumsum(self.counts), q / 100 * n))


class InputLag:
    """How far processing is behind the input: wall time minus the stamp of the newest sample
    fed, less the smallest such difference seen (clock offset and transport delay). It grows
    when the node falls behind, and also when the source itself sends slower than real time
    (a replay at rate < 1), so it is reported (/diagnostics ``input_lag_s``, ``overloaded``
    beyond ``OVERLOAD_S``) but changes nothing in the processing."""

    OVERLOAD_S = 0.5

    def __init__(self):
        self._base: float | None = None
        self.lag_s = 0.0
        self.max_s = 0.0

    def update(self, newest_stamp_ns: int) -> None:
        d = (time.time_ns() - newest_stamp_ns) * 1e-9
        self._base = d if self._base is None else min(self._base, d)
        self.lag_s = d - self._base
        self.max_s = max(self.max_s, self.lag_s)

    @property
    def overloaded(self) -> bool:
        return self.lag_s > self.OVERLOAD_S


IMU_POLL_S = 0.01      # the Imu form: how often the eight subscriptions are drained
ODOM_HOLD_S = 0.005    # block form: the longest accepted odometry waits for the next block to be mapped with it
IMU_BEHIND_S = 0.1     # more than this much data of a channel waiting at a poll: WARN, behind the input


class PolledSubscription:
    """A subscription that no executor waits on: ``take`` returns what arrived since (raw CDR).

    The Imu form is 8000 messages a second; one executor wake-up and one Python callback
    each cost more than the estimation itself, so the node takes them in batches from a
    timer instead (the samples wait for all eight channels in ``ImuAligner`` anyway). rclpy
    has no public subscription without a callback: this is the handle that
    ``Node.create_subscription`` makes (same resolution of names and remappings), kept off
    the node's entities so that no executor waits on it, and read with ``take_message``
    as ``rclpy.wait_for_message`` reads its own."""

    def __init__(self, node: Node, msg_type, topic: str, qos):
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
        from rclpy.type_support import check_is_valid_msg_type
        check_is_valid_msg_type(msg_type)               # imports the type support
        self.msg_type = msg_type
        with node.handle:
            self.handle = _rclpy.Subscription(node.handle, msg_type, topic, qos.get_c_qos_profile())

    def take(self) -> list[bytes]:
        """Every message waiting (at most the QoS depth), oldest first."""
        out, take = [], self.handle.take_message
        while (got := take(self.msg_type, True)) is not None:
            out.append(got[0])
        return out

    def destroy(self) -> None:
        self.handle.destroy_when_not_in_use()


def _guarded(callback):
    """A callback that never takes the node down: an exception is counted, logged once per
    kind, reported on /diagnostics, and the stream restarts cold."""
    @functools.wraps(callback)
    def wrapper(self, *args):
        try:
            return callback(self, *args)
        except Exception as exc:  # noqa: BLE001 - the node stays in service
            self.internal_errors += 1
            reason = f"{callback.__name__}: {type(exc).__name__}: {exc}"[:200]
            if reason != self.last_internal_error:
                self.get_logger().error(f"internal error, stream restarted: {reason}")
            self.last_internal_error = reason
            try:
                self._release_odom()
                self.est.restart()
            except Exception:  # noqa: BLE001
                pass
    return wrapper


class EstimatorNode(Node):
    """The estimator as a plain node: model, publishers and subscriptions at construction.

    ``configure_estimator`` and ``open_inputs`` are the two halves that the managed
    variant (``estimator_lifecycle.py``) calls on configure and on activate.
    """

    managed = False                # the lifecycle variant configures and activates on request

    def __init__(self, **kwargs):
        super().__init__("estimator_node", **kwargs)
        self.p = declare(self, ESTIMATOR, self._on_change)
        if not self.managed:
            self.configure_estimator()
            self.open_inputs()

    def configure_estimator(self) -> None:
        """Build the model and the filter; open the publishers, the services and /diagnostics."""
        cfg = config_from_values({s.name: self.p[s.name] for s in SETTINGS})
        modes = None if self.p["modes"] == 0 else self.p["modes"]
        self.vehicle, self.est, self.info = build_estimator(self.p["vehicle"] or None, modes, self.p["fs_Hz"], cfg,
                                                            track=self.p["track"] or None)
        if self.p["track"] and modes is not None and modes < DEFAULT_MODES_ON_TRACK:
            self.get_logger().warning(f"{modes} modes on a flexible track: the reduced model's FRF error is "
                                      f"{100 * self.info['fidelity']['max_rel_error']:.0f} % (set modes to "
                                      f"{DEFAULT_MODES_ON_TRACK})")
        if list(self.vehicle.sensor_names) != list(m.CHANNELS):
            raise ValueError(f"vehicle sensors {self.vehicle.sensor_names} are not the channels {list(m.CHANNELS)}")
        self.half_gauge = self.vehicle.half_gauge_m
        self.cond = InputConditioner.from_config(self.p["fs_Hz"], len(m.CHANNELS), cfg.intake, cfg.limits)
        self.gate = OdometryGate(cfg.limits)
        self.intake = self.cond.intake
        self.input_lag = InputLag()
        self.aligner = ImuAligner(len(m.CHANNELS), self.p["imu_timeout_s"], max_jump_s=cfg.limits.max_stamp_jump_s,
                                  resync=cfg.limits.resync_samples)
        # counters beyond the intake's
        self.rejected_messages = 0
        self.reject_reasons: dict[str, int] = {}
        self.last_reason = ""
        self.odom_received = 0
        self.odom_rejected = 0
        self.last_odom_stamp: int | None = None
        self.last_odom_wall = None
        self.last_odom_rejected_wall = None              # the latest odometry message not believed
        self._odom_wait: list[tuple[int, float, float, float]] = []   # accepted, not yet given to the core
        self._odom_timer: Timer | None = None           # block form: maps held odometry no block followed
        self.internal_errors = 0
        self.last_internal_error = ""
        self.last_sample_wall = None
        self._last_imu_wall = None
        self._imu_batch_max = 0                         # most messages of a channel in one poll, this period
        self.imu_messages = 0                           # Imu messages taken since the start
        self.points_published = 0
        self.blocks_published = 0
        self.proc_s = 0.0                               # time spent in callbacks
        self._latency_ms: deque = deque(maxlen=20000)   # profile points since the last report
        self._latency_all = LatencyHistogram()           # every point since the start, bounded memory
        self._period_start = time.monotonic()
        self._period_samples = 0
        self._last_counts = None
        self._nis_prev = (0.0, 0)
        # topics
        self.pub_profile = self.make_publisher(PointCloud2, m.PROFILE_TOPIC, qos_profile(100))
        self.pub_defects = self.make_publisher(DiagnosticArray, m.DEFECTS_TOPIC, qos_profile(100))
        self.pub_markers = self.make_publisher(MarkerArray, MARKERS_TOPIC, qos_profile(100))
        self.markers = DefectMarkers(self.half_gauge)
        self.defects_published = 0
        self.quality_segments: list[dict] = []
        self.triggers = [self.create_service(Trigger, "~/reset", self._on_reset),
                         self.create_service(Trigger, "~/save_calibration", self._on_save_calibration)]
        self.diagnostics = Diagnostics(self, self._statuses, self.p["diagnostics_period_s"])

    def make_publisher(self, msg_type, topic: str, qos):
        """A publisher (the lifecycle variant makes lifecycle publishers)."""
        return self.create_publisher(msg_type, topic, qos)

    def open_inputs(self) -> None:
        """Subscribe to the axle-box input and the odometry (``self.inputs``: what ``close_inputs`` ends)."""
        self.inputs: list = []
        if self.p["input"] == "block":
            self._block_layout = cdr.AccelBlockLayout()
            self.inputs.append(self.create_subscription(PointCloud2, m.ACCEL_TOPIC, self._on_block,
                                                        qos_profile(self.p["accel_qos_depth"]), raw=True))
            self._odom_timer = self.create_timer(ODOM_HOLD_S, self._on_odom_hold)
            self._odom_timer.cancel()                   # armed by held odometry only
            self.inputs.append(self._odom_timer)
        else:
            q = qos_profile(self.p["imu_qos_depth"], reliable=not self.p["imu_best_effort"])
            self._imu_layout = [cdr.ImuLayout(m.imu_frame(c)) for c in m.CHANNELS]
            self._imu_subs = [PolledSubscription(self, Imu, m.imu_topic(c), q) for c in m.CHANNELS]
            self.inputs += self._imu_subs
            self.inputs.append(self.create_timer(IMU_POLL_S, self._drain_imu))
        self.inputs.append(self.create_subscription(Odometry, m.ODOM_TOPIC, self._on_odom,
                                                    qos_profile(self.p["odom_qos_depth"]), raw=True))
        self.get_logger().info(f"estimating from {self.p['input']} input at {self.p['fs_Hz']:g} Hz, "
                               f"{self.info['model']} ({self.info['states']} states)")

    def close_inputs(self) -> None:
        """End the subscriptions (and the timers); the filter, its state and the counters stay."""
        if getattr(self, "_odom_wait", None):
            self._publish(self._release_odom())
        self._odom_timer = None
        for h in getattr(self, "inputs", []):
            if isinstance(h, PolledSubscription):
                h.destroy()
            else:
                (self.destroy_timer if isinstance(h, Timer) else self.destroy_subscription)(h)
        self.inputs = []

    # ------------------------------------------------------------ services
    def _on_reset(self, request, response):
        """``~/reset``: finish the current stretch (published), then restart the filter cold."""
        self._publish(self._release_odom())
        self._publish(self.est.restart())
        response.success = True
        response.message = (f"filter restarted (restart {self.est.restarts}); the profile resumes once every "
                            "wheel has passed the restart point")
        self.get_logger().info(f"~/reset: {response.message}")
        return response

    def _on_save_calibration(self, request, response):
        """``~/save_calibration``: the model and filter settings in use, as an ``estimate --params`` file."""
        path = Path(self.p["calibration_file"]).expanduser().resolve()
        tmp = path.with_name(f".{path.name}.tmp")       # whole or not at all: written aside, then renamed
        cfg = config_from_values({s.name: self.p[s.name] for s in SETTINGS})   # the live values included
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            write_params(tmp, cfg, f"written by estimator_node {self.get_fully_qualified_name()} at "
                         f"{time.strftime('%Y-%m-%d %H:%M:%S')} ({self.info['model']}, vehicle "
                         f"{self.info['vehicle']}, fs {self.p['fs_Hz']:g} Hz)")
            os.replace(tmp, path)
        except OSError as exc:
            tmp.unlink(missing_ok=True)
            response.success, response.message = False, f"cannot write {path}: {exc.strerror or exc}"
            self.get_logger().error(f"~/save_calibration: {response.message}")
            return response
        response.success, response.message = True, f"wrote {path}"
        self.get_logger().info(f"~/save_calibration: {response.message}")
        return response

    # -------------------------------------------------------------- inputs
    def _reject(self, reason: str) -> None:
        self.rejected_messages += 1
        key = reason.split(":")[0]
        self.reject_reasons[key] = self.reject_reasons.get(key, 0) + 1
        if reason != self.last_reason:
            self.get_logger().warning(f"rejected: {reason}")
        self.last_reason = reason

    @_guarded
    def _on_block(self, data: bytes) -> None:
        t0 = time.perf_counter()
        try:
            blk = self._block_layout.read(data)         # the usual block: one frombuffer
            if blk is None:
                msg = m.deserialize(data, m.POINTCLOUD2)
                blk = m.decode_accel_block(msg)
                self._block_layout.learn(data, msg)
            if blk.frame_id != "base_link":
                raise m.MessageError(f"wrong frame: '{blk.frame_id}', expected 'base_link'")
            if blk.t_s.size and (not np.all(np.isfinite(blk.t_s)) or np.any(np.diff(blk.t_s) <= 0)):
                raise m.MessageError("bad sample times: field t must be finite and increasing")
        except Exception as exc:  # noqa: BLE001 - any undecodable message: count it, keep running
            self._reject(f"block: {exc}" if isinstance(exc, m.MessageError) else
                         f"block: undecodable ({type(exc).__name__}: {exc})")
            return
        stamps = blk.stamp_ns + np.round(blk.t_s * 1e9).astype(np.int64)
        self._feed(stamps, blk.accel)
        self.proc_s += time.perf_counter() - t0

    def _add_imu(self, j: int, data: bytes) -> None:
        """One Imu message of channel j into the aligner (or rejected with the reason)."""
        fast = self._imu_layout[j].read(data)           # the usual message: two struct reads
        if fast is not None:
            self.aligner.add(j, fast[0], fast[1])
            return
        try:
            st, az, frames = cdr.decode_imu_batch([data])
            if frames[0] != m.imu_frame(m.CHANNELS[j]):
                raise m.MessageError(f"wrong frame: '{frames[0]}' on {m.imu_topic(m.CHANNELS[j])}, "
                                     f"expected '{m.imu_frame(m.CHANNELS[j])}'")
        except Exception as exc:  # noqa: BLE001
            self._reject(f"imu: {exc}" if isinstance(exc, m.MessageError) else
                         f"imu: undecodable ({type(exc).__name__}: {exc})")
            return
        self.aligner.add(j, int(st[0]), float(az[0]))

    def _whole_instants(self, taken: list[list[bytes]]) -> tuple[np.ndarray, np.ndarray] | None:
        """(stamps, rows) when every channel brought the same instants, each message of its plain layout,
        and the aligner would release exactly them (``ImuAligner.add_instants``): one ``frombuffer``
        per channel instead of a read and an ``add`` per message. None otherwise (message by message)."""
        n = len(taken[0])
        if not n or any(len(d) != n for d in taken):
            return None
        rows = np.empty((n, len(taken)))
        stamps = None
        for j, (datas, layout) in enumerate(zip(taken, self._imu_layout)):
            got = layout.read_many(datas)
            if got is None or (stamps is not None and not np.array_equal(got[0], stamps)):
                return None
            stamps, rows[:, j] = got
        return (stamps, rows) if self.aligner.add_instants(stamps) else None

    @_guarded
    def _drain_imu(self) -> None:
        """Every IMU_POLL_S: take what the eight channels received, align it, feed what is ready."""
        t0 = time.perf_counter()
        taken = [sub.take() for sub in self._imu_subs]  # all channels first: one instant's samples together
        n = sum(len(d) for d in taken)
        self.imu_messages += n
        if n:
            self._last_imu_wall = time.monotonic()
            self._imu_batch_max = max(self._imu_batch_max, max(len(d) for d in taken))
        whole = self._whole_instants(taken)
        if whole is not None:                          # the usual poll: the same instants on every channel
            self._feed(*whole)
        else:
            for j, datas in enumerate(taken):
                for data in datas:
                    self._add_imu(j, data)
        # the newest instants wait for newer stamps; when none come (end of data,
        # a stall) they are released after the same timeout in wall time
        idle = self._last_imu_wall is not None and time.monotonic() - self._last_imu_wall > self.p["imu_timeout_s"]
        st, rows = self.aligner.pop_ready(flush=idle)
        self.intake.count.late = self.aligner.late
        self.intake.count.incomplete = self.aligner.incomplete
        if st.size:
            self._feed(st, rows)
        self.proc_s += time.perf_counter() - t0

    @_guarded
    def _on_odom(self, data: bytes) -> None:
        t0 = time.perf_counter()
        fast = cdr.read_odometry(data)                  # the usual message: struct reads at fixed offsets
        try:
            if fast is not None:
                stamp, s, v, var = fast
            else:
                msg = m.deserialize(data, m.ODOMETRY)
                if msg.header.frame_id != "track":
                    raise m.MessageError(f"wrong frame: odom in '{msg.header.frame_id}', expected 'track'")
                stamp, s, v = m.decode_odometry(msg)
                var = float(msg.pose.covariance[0])
        except Exception as exc:  # noqa: BLE001
            self.odom_rejected += 1
            self.last_odom_rejected_wall = time.monotonic()
            self._reject(f"odom: {exc}")
            return
        verdict, msgs = self.gate.check(stamp, s, v)
        if verdict == ODOM_REJECT:
            self.odom_rejected += 1
            self.last_odom_rejected_wall = time.monotonic()
            self._reject(f"odom: {self.gate.count.last_reason}")
            return
        self.odom_received += len(msgs)
        self.last_odom_stamp = self.gate.last[0]
        self.last_odom_wall = time.monotonic()
        if verdict == ODOM_ACCEPT and self._odom_timer is not None:
            self._hold_odom(*msgs[0], var)
        elif verdict == ODOM_ACCEPT:                   # the Imu form: at once (its polls' phase is not the source's)
            self._publish(self.est.add_odometry(*msgs[0], var))
        else:
            self._publish(self._release_odom())         # the frame's odometry before the jump first
            before = self.est.relocalisations
            self._publish(self.est.relocalise(msgs))
            if self.est.relocalisations > before:      # else a fix the corrected chainage agreed with
                self.get_logger().warning(f"odometry moved to {msgs[-1][1]:.1f} m ({len(msgs)} consistent "
                                          f"messages after {self.gate.count.last_reason}): the profile restarts there")
        self.proc_s += time.perf_counter() - t0

    def _hold_odom(self, stamp_ns: int, chainage_m: float, speed_mps: float, variance_m2: float) -> None:
        """Block form: accepted odometry waits for the block that follows it (a source sends a block's
        odometry just before it): one mapping, fusion and profile message with its samples instead of
        one per message, as ``estimate`` gives them (``add_odometry_many``, then the samples). A block
        that does not come within ``ODOM_HOLD_S`` (wall) leaves it mapped alone. (The Imu form maps
        odometry at once: its 10 ms polls run at their own phase, a hold would add up to a poll.)"""
        if not self._odom_wait:
            self._odom_timer.reset()
        self._odom_wait.append((stamp_ns, chainage_m, speed_mps, variance_m2))

    def _release_odom(self, samples_follow: bool = False) -> list[ProfileBlock]:
        """The held odometry into the core, in arrival order; ``samples_follow``: the caller gives
        samples right after (their ``add_samples`` maps what it covers), else mapped now."""
        wait, self._odom_wait = self._odom_wait, []
        if self._odom_timer is not None:
            self._odom_timer.cancel()
        if not wait:
            return []
        last = [] if samples_follow else [wait.pop()]
        out = self.est.add_odometry_many(*(np.array(c) for c in zip(*wait))) if wait else []
        return out + (self.est.add_odometry(*last[0]) if last else [])

    @_guarded
    def _on_odom_hold(self) -> None:
        """Held odometry that no block followed within ``ODOM_HOLD_S``: mapped on its own."""
        t0 = time.perf_counter()
        self._publish(self._release_odom())
        self.proc_s += time.perf_counter() - t0

    def _feed(self, stamps: np.ndarray, accel: np.ndarray) -> None:
        segments = self.cond.add(stamps, accel)
        if stamps.size:
            self.input_lag.update(int(stamps[-1]))
        self.last_sample_wall = time.monotonic()
        self._period_samples += sum(st.size for _, st, _ in segments)
        self._publish(self._release_odom(samples_follow=bool(segments)))
        self._publish(drive(self.est, segments))

    # ------------------------------------------------------------- outputs
    def _publish(self, blocks: list[ProfileBlock]) -> None:
        for b in blocks:
            if b.defects:
                stamp = int(b.final_stamp_ns.max()) if b.final_stamp_ns.size else time.time_ns()
                self.pub_defects.publish(m.encode_defects(stamp, b.defects))
                self.pub_markers.publish(self.markers.array(stamp, b.defects))
                self.defects_published += len(b.defects)
                for d in b.defects:             # at the level the report gives it: WARN monitor, ERROR inspect
                    level = level_name(d.get("level", "WARN"))
                    text = (f"defect ({level}): {d['kind']} on the {d['rail']} rail at {d['chainage_m']:.2f} m, "
                            f"{d['amplitude_mm']:.2f} mm")
                    if level == "ERROR":        # one call site per severity (rclpy requires it)
                        self.get_logger().error(text)
                    else:
                        self.get_logger().warning(text)
            self.quality_segments += b.quality
            n = b.x_m.size
            if not n:
                continue
            stamp = int(b.final_stamp_ns.max())
            data = m.encode_rails(stamp, b.x_m, b.left_m, b.right_m, self.half_gauge, b.left_sigma_m,
                                  b.right_sigma_m)
            self.pub_profile.publish(data)
            now_ns = time.time_ns()
            lat = (now_ns - b.final_stamp_ns) * 1e-6
            self._latency_ms.extend(lat.tolist())
            self._latency_all.add(lat)
            self.points_published += n
            self.blocks_published += 1

    def odom_absent(self) -> bool:
        """No odometry believed while samples come: none yet; none for odom_timeout_s of wall
        time while samples keep arriving; or the samples more than odom_timeout_s ahead of it in
        stream time with none believed for that long (wall). A burst of samples ahead of
        their odometry, or a future stamp (rejected), is not absence."""
        if self.intake.last_ns is None:
            return self.last_odom_stamp is None
        if self.last_odom_stamp is None:
            return True
        timeout = self.p["odom_timeout_s"]
        now = time.monotonic()
        if now - self.last_odom_wall <= timeout:           # odometry believed within the timeout
            return False
        samples_ahead = (self.intake.last_ns - self.last_odom_stamp) * 1e-9 > timeout
        samples_coming = now - self.last_sample_wall <= timeout
        return samples_ahead or samples_coming

    def odom_rejected_now(self) -> bool:
        """Odometry arrives but is not believed: messages rejected since the last believed one,
        the latest within odom_timeout_s."""
        w = self.last_odom_rejected_wall
        return (w is not None and (self.last_odom_wall is None or w > self.last_odom_wall)
                and time.monotonic() - w <= self.p["odom_timeout_s"])

    def _period_nis(self) -> float:
        """Mean NIS per output over the samples since the last call (NaN if none)."""
        f = self.est.filter
        if not hasattr(f, "nis_sum"):
            return float("nan")
        ds, dn = f.nis_sum - self._nis_prev[0], f.nis_count - self._nis_prev[1]
        self._nis_prev = (f.nis_sum, f.nis_count)
        return ds / dn if dn else float("nan")

    def status_values(self) -> dict:
        c = self.intake.count
        period = max(time.monotonic() - self._period_start, 1e-6)
        lat = np.array(self._latency_ms) if self._latency_ms else np.zeros(0)
        data_s = c.accepted / self.p["fs_Hz"]
        silent = [m.CHANNELS[j] for j in self.intake.silent_channels()]
        return {
            "input": self.p["input"], "input_rate_Hz": self._period_samples / period,
            "samples_received": c.received, "samples_accepted": c.accepted, "samples_missing": c.missing,
            "samples_rejected": c.rejected, "samples_nonfinite": c.nonfinite, "values_saturated": c.saturated,
            "values_silenced": c.silenced,
            "samples_duplicated": c.duplicated, "samples_out_of_order": c.out_of_order, "samples_late": c.late,
            "instants_incomplete": c.incomplete, "gaps": c.gaps, "long_gaps": c.long_gaps,
            "samples_interpolated": self.cond.repair.interpolated, "filter_restarts": self.est.restarts,
            "dead_channels": ",".join(m.CHANNELS[j] for j in np.flatnonzero(self.cond.repair.dead)),
            "messages_rejected": self.rejected_messages, "last_reject_reason": self.last_reason,
            "silent_channels": ",".join(silent), "odom_received": self.odom_received,
            "odom_rejected": self.odom_rejected, "odom_absent": self.odom_absent(),
            "nis": self._period_nis(), "nis_mean": getattr(self.est.filter, "nis", float("nan")),
            # data seconds per second spent in the callbacks: > 1 keeps up (the convention of summary.json)
            "real_time_factor": data_s / self.proc_s if data_s and self.proc_s else float("nan"),
            "latency_p50_ms": float(np.percentile(lat, 50)) if lat.size else float("nan"),
            "latency_p95_ms": float(np.percentile(lat, 95)) if lat.size else float("nan"),
            "latency_max_ms": float(lat.max()) if lat.size else float("nan"),
            "profile_points": self.points_published, "profile_blocks": self.blocks_published,
            "defects_published": self.defects_published,
            "latency_p50_ms_all": self._latency_all.percentile(50),
            "latency_p95_ms_all": self._latency_all.percentile(95),
            "latency_max_ms_all": self._latency_all.max_ms,
            "input_lag_s": self.input_lag.lag_s, "input_lag_max_s": self.input_lag.max_s,
            "overloaded": self.input_lag.overloaded,
            "imu_messages": self.imu_messages,
            "imu_batch_max": self._imu_batch_max,       # Imu form: > ~IMU_POLL_S x fs means catching up
            **self.fault_values(),
        }

    def fault_values(self) -> dict:
        """What the fault handling did (FaultLimits): the same counters ``estimate`` writes."""
        c, g, e = self.intake.count, self.gate.count, self.est
        return {"samples_future": c.future + self.aligner.future, "stamp_jumps": c.jumps,
                "stamp_resyncs": c.resyncs + self.aligner.resyncs,
                "odom_nonfinite": g.nonfinite, "odom_implausible_speed": g.implausible_speed,
                "odom_stale": g.stale, "odom_outliers": g.jumps, "relocalisations": e.relocalisations,
                "standstill_restarts": e.standstill_restarts, "chainage_gaps": e.chainage_gaps,
                **{f"samples_unmapped_{k}": n for k, n in e.unmapped.items()},
                "internal_errors": self.internal_errors, "last_internal_error": self.last_internal_error}

    def _statuses(self) -> list:
        """This period's statuses (the estimator's, and the latest quality segment); starts the next period."""
        v = self.status_values()
        c = self.intake.count
        counts = (c.rejected, c.missing, c.saturated, c.long_gaps, c.incomplete, self.rejected_messages,
                  self.cond.repair.interpolated, self.est.restarts, c.resyncs, c.jumps, self.gate.count.rejected,
                  self.est.relocalisations, self.internal_errors)
        last = self._last_counts or (0,) * len(counts)
        new_faults = self._last_counts is not None and counts != self._last_counts
        new_errors = counts[-1] > last[-1]
        unmapped = (self.est.unmapped["slow"], self.est.unmapped["reversing"])
        last_unmapped = getattr(self, "_last_unmapped", unmapped)
        self._last_counts, self._last_unmapped = counts, unmapped
        idle_s = time.monotonic() - self.last_sample_wall if self.last_sample_wall is not None else None
        if c.received == 0:
            level, msg = "WARN", "no axle-box input yet"
        elif idle_s > max(1.0, self.p["odom_timeout_s"]):
            level, msg = "WARN", f"no axle-box input for {idle_s:.1f} s"
        elif new_errors:
            level, msg = "ERROR", f"internal error, stream restarted: {self.last_internal_error}"
        elif v["odom_absent"] and self.odom_rejected_now():
            level, msg = "ERROR", (f"odometry rejected ({self.gate.count.last_reason or self.last_reason}): "
                                   f"no profile published until it is believed again")
        elif v["odom_absent"]:
            level, msg = "ERROR", "odometry absent: no profile published until it returns"
        elif v["silent_channels"]:
            level, msg = "WARN", f"silent channel(s): {v['silent_channels']}"
        elif new_faults:
            level, msg = "WARN", f"input faults in the last period ({self.last_reason or 'samples cleaned'})"
        elif unmapped[0] > last_unmapped[0]:
            level, msg = "OK", f"standing still (below {self.p['min_speed_mps']:g} m/s): profile paused"
        elif unmapped[1] > last_unmapped[1]:
            level, msg = "OK", "reversing over mapped chainage: profile paused until the train passes it again"
        elif self.p["input"] == "imu" and v["imu_batch_max"] > IMU_BEHIND_S * self.p["fs_Hz"]:
            # messages waited for the node (a slow source sends fewer, not more at once): it processes
            # what has come in blocks, and says so
            level, msg = "WARN", (f"behind the input: Imu taken in blocks of up to {v['imu_batch_max']} messages "
                                  f"a channel (input lag {v['input_lag_s']:.2f} s)")
        else:
            level, msg = "OK", f"estimating, {v['input_rate_Hz']:.0f} samples/s"
        statuses = [m.status(level, STATUS_NAME, msg, "axle_box", v)]
        statuses += self._trust_statuses()
        if self.quality_segments:
            q = self.quality_segments[-1]
            statuses.append(m.status("OK", QUALITY_NAME,
                                     f"{q['start_m']:.0f}-{q['end_m']:.0f} m: D1 standard deviation left "
                                     f"{q['left_sd_mm']:.2f} mm, right {q['right_sd_mm']:.2f} mm", "track",
                                     {**q, "segments": len(self.quality_segments)}))
        self._latency_ms.clear()
        self._imu_batch_max = 0
        self._period_start = time.monotonic()
        self._period_samples = 0
        return statuses

    def _trust_statuses(self) -> list:
        """The odometry checked by the wheelbase (estimation/chainage.py): its scale error, WARN above
        the limit, and the slides and slips the data contradicted."""
        ch = self.est.chain
        if ch is None:
            return []
        sm = ch.summary()
        eps = sm["odometry_scale_error"]
        vals = {k: v for k, v in sm.items() if k != "slides"}
        vals["slides_and_slips"] = len(sm["slides"])
        if not np.isfinite(eps):
            level, text = "OK", "odometry scale not measured yet"
        elif sm["warn"]:
            level, text = "WARN", (f"odometry scale error {100 * eps:+.2f} % (limit "
                                   f"{100 * ch.cfg.warn_scale:.1f} %): chainage corrected by the wheelbase")
        else:
            level, text = "OK", f"odometry scale error {100 * eps:+.3f} %"
        if sm["slides"]:
            text += f"; {len(sm['slides'])} slide(s)/slip(s) overruled"
        return [m.status(level, CHAINAGE_NAME, text, "odom", vals)] + self._sensor_statuses()

    def _sensor_statuses(self) -> list:
        """Sensor health (estimation/health.py): ERROR for a dead or noisy channel, WARN for one off in
        sensitivity, biased or clipping; each named, and left out of its rail's fusion."""
        h = self.est.health
        if h is None:
            return []
        rep = h.report()
        vals = {}
        for name, c in rep["channels"].items():
            vals[f"{name}_sensitivity"] = c["sensitivity"] if c["sensitivity"] is not None else float("nan")
            vals[f"{name}_noise_ratio"] = c["noise_ratio"] if c["noise_ratio"] is not None else float("nan")
            vals[f"{name}_bias_mps2"], vals[f"{name}_clipped"] = c["bias_mps2"], c["clipped"]
            vals[f"{name}_state"] = ("out of fusion: " if not c["in_fusion"] else "in fusion: ") + (c["reason"] or "ok")
        bad = [(n, rep["channels"][n]["reason"]) for n in rep["suspect"]]
        if not bad:
            return [m.status("OK", SENSORS_NAME, f"8 channels agree with their rails ({rep['segments']} segments)",
                             "axle_box", vals)]
        level = "ERROR" if any(("dead" in r or "noisy" in r) for _, r in bad) else "WARN"
        text = "; ".join(f"{n}: {r}" for n, r in bad) + " (left out of the fusion)"
        return [m.status(level, SENSORS_NAME, text, "axle_box", vals)]

    def _on_change(self, name: str, value) -> None:
        if name == "saturation_mps2":
            self.intake.saturation = value
        elif name == "max_fill_s":
            self.intake.max_fill_ns = value * 1e9
            self.cond.repair.max_fill = int(round(value * self.p["fs_Hz"]))
        elif name == "silent_s":
            self.intake.silent_ns = value * 1e9
        elif name == "imu_timeout_s":
            self.aligner.timeout_s = value


def main(args: list[str] | None = None) -> int:
    """``estimator_node``; ``--help`` lists the parameters."""
    return run(EstimatorNode, args, lambda: usage("estimator_node", ESTIMATOR, __doc__, "estimator.yaml",
                                                  "estimator_node"), EventsExecutor)


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
