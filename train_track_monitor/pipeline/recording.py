"""Runs ⇄ bags: a simulated run written with the topics of interfaces.md, and
any bag read back into numpy arrays (stamps, 8 channels, chainage, speed, truth).
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Iterator

import numpy as np

from ..io import cdr, messages as m
from ..io.bags import BagContents, BagError, BagWriter, MessageBatch, iter_bag_chunks, qos, read_bag

if TYPE_CHECKING:                      # the simulator (scipy.interpolate, scipy.signal) only for writing runs
    from ..sim.simulation import SimResult

DEFAULT_START_NS = 1_700_000_000 * 1_000_000_000   # fixed epoch: the same run gives the same bag
TRUTH_DX_M = 0.02
TRUTH_BLOCK_POINTS = 1000
ODOM_RATE_HZ = 100.0


def truth_grid(result: SimResult, dx_m: float = TRUTH_DX_M, after_m: float | None = None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x, left, right) ground truth on the chainage grid k·dx covering the run, up to the first
    point past its end. ``after_m``: only the points a run ending there did not cover (a run sent
    in chunks: each point once, by integer index, whatever the rounding of k·dx)."""
    lo, hi = result.truth_range_m()
    k0 = np.floor(lo / dx_m) if after_m is None else max(np.floor(lo / dx_m), np.floor(after_m / dx_m) + 2)
    x = np.arange(k0, np.floor(hi / dx_m) + 2) * dx_m
    return x, result.track("left", x), result.track("right", x)


def run_topics(input_form: str) -> list[tuple[str, str, object]]:
    """(topic, type, offered QoS) of a simulated run, in the order they are declared."""
    if input_form not in ("block", "imu"):
        raise ValueError(f"input form must be block or imu, got {input_form!r}")
    out = [(m.ACCEL_TOPIC, m.POINTCLOUD2, qos(depth=100))] if input_form == "block" else \
        [(m.imu_topic(c), m.IMU, qos(depth=1000)) for c in m.CHANNELS]
    return out + [(m.ODOM_TOPIC, m.ODOMETRY, qos(depth=100)),
                  (m.TRUTH_PROFILE_TOPIC, m.POINTCLOUD2, qos(depth=100)),
                  (m.TRUTH_DEFECTS_TOPIC, m.DIAGNOSTIC_ARRAY, qos(depth=1, transient_local=True))]


def run_messages(result: SimResult, input_form: str = "block", block_len: int = 50,
                 start_ns: int = DEFAULT_START_NS, half_gauge_m: float | None = None,
                 first_sample: int = 0, with_truth_defects: bool = True, truth_after_m: float | None = None
                 ) -> Iterator[tuple[int, list[tuple[str, int, bytes]]]]:
    """The messages of a simulated run, block by block, in stamp order.

    Yields (index of the block's last sample + 1, [(topic, stamp ns, CDR bytes)]):
    the latched ground-truth defects first, then per sample block the truth
    profile blocks the leading wheelset has reached, odometry at 100 Hz and
    the accelerations (one block message, or one Imu per sample and channel).
    The bag writer and the simulator node both use it, so a bag and a live
    run carry the same bytes. ``first_sample`` skips what was already sent;
    for a run sent in chunks (``simulation.simulate_chunks``), the latched
    defects go with the first chunk only and ``truth_after_m`` leaves out the
    truth an earlier chunk already sent.
    The rails' y in the truth profile is ± the vehicle's half gauge (``half_gauge_m``,
    by default the one the simulator recorded in ``result.config``).
    """
    run_topics(input_form)
    gauge = result.config.get("half_gauge_m") if half_gauge_m is None else half_gauge_m
    if gauge is None:
        raise ValueError("the run does not say its vehicle's half gauge (config['half_gauge_m'])")
    stamps = start_ns + np.round(result.t_s * 1e9).astype(np.int64)
    if first_sample == 0 and with_truth_defects:
        statuses = [m.defect_status({**d.record(), "score": 1.0}, "OK") for d in result.track.defects]
        yield 0, [(m.TRUTH_DEFECTS_TOPIC, start_ns, m.encode_diagnostics(start_ns, statuses))]
    # the truth profile in chainage blocks, each sent when the leading
    # wheelset reaches its start (so a cut bag keeps truth and data alike)
    x, left, right = truth_grid(result, after_m=truth_after_m)
    truth_blocks = []
    for i in range(0, x.size, TRUTH_BLOCK_POINTS):
        sl = slice(i, i + TRUTH_BLOCK_POINTS)
        k = int(np.searchsorted(result.chainage_m, x[sl][0]))
        truth_blocks.append((int(stamps[min(k, stamps.size - 1)]), sl))
    truth_blocks = [tb for tb in truth_blocks if first_sample == 0 or tb[0] > stamps[first_sample - 1]]
    n = stamps.size
    odom_every = max(1, int(round(result.fs_Hz / ODOM_RATE_HZ)))
    var = result.noise_sigma ** 2
    for b0 in range(first_sample, n, block_len):
        b1 = min(n, b0 + block_len)
        out: list[tuple[str, int, bytes]] = []
        while truth_blocks and truth_blocks[0][0] <= stamps[b1 - 1]:
            st, sl = truth_blocks.pop(0)
            out.append((m.TRUTH_PROFILE_TOPIC, st, m.encode_rails(st, x[sl], left[sl], right[sl], gauge)))
        for k in range(b0, b1):
            if k % odom_every == 0:
                out.append((m.ODOM_TOPIC, int(stamps[k]), m.encode_odometry(int(stamps[k]), *odom_at(result, k))))
        if input_form == "block":
            st = int(stamps[b0])
            out.append((m.ACCEL_TOPIC, st, m.encode_accel_block(st, (stamps[b0:b1] - st) * 1e-9, result.accel[b0:b1])))
        else:
            for k in range(b0, b1):
                for j, c in enumerate(m.CHANNELS):
                    out.append((m.imu_topic(c), int(stamps[k]),
                                m.encode_imu(int(stamps[k]), c, result.accel[k, j], float(var[j]))))
        yield b1, out


def odom_at(result: SimResult, k: int) -> tuple[float, float, float]:
    """(chainage, speed, pose.covariance[0]) the odometry reports at sample k: the truth with
    covariance 0 (exact), or the faulty readings of sim/faults.py."""
    if result.odom_chainage_m is None:
        return float(result.chainage_m[k]), float(result.speed_mps[k]), 0.0
    return float(result.odom_chainage_m[k]), float(result.odom_speed_mps[k]), float(result.odom_cov_m2[k])


def write_run_bag(result: SimResult, path: str | Path, input_form: str = "block", block_len: int = 50,
                  start_ns: int = DEFAULT_START_NS, overwrite: bool = False, half_gauge_m: float | None = None,
                  progress=None) -> Path:
    """Write a simulated run as a rosbag2 MCAP bag with ground truth."""
    topics = run_topics(input_form)
    with BagWriter(path, overwrite=overwrite) as bag:
        for topic, msgtype, q in topics:
            bag.add_topic(topic, msgtype, q)
        bag.set_custom_data(SIMULATION_KEY, json.dumps(result.config, sort_keys=True))
        bag.set_custom_data("train_track_monitor/input", input_form)
        n = result.t_s.size
        for done, msgs in run_messages(result, input_form, block_len, start_ns, half_gauge_m):
            for topic, st, data in msgs:
                bag.write(topic, st, data)
            if progress is not None and done:
                progress(done, n)
    return Path(path)


@dataclass
class Recording:
    """A bag as numpy arrays. Stamps are int64 ns; sample i of channel j is accel[i, j]."""

    path: Path
    input_form: str
    stamps_ns: np.ndarray
    accel: np.ndarray
    odom_stamps_ns: np.ndarray
    odom_chainage_m: np.ndarray
    odom_speed_mps: np.ndarray
    truth_x_m: np.ndarray | None = None
    truth_left_m: np.ndarray | None = None
    truth_right_m: np.ndarray | None = None
    truth_defects: list[dict] = field(default_factory=list)
    truncated: bool = False
    damaged: bool = False               # chunks of the bag were damaged and skipped (notes say where)
    notes: list[str] = field(default_factory=list)
    messages: BagContents | None = None
    odom_cov_m2: np.ndarray | None = None      # pose.covariance[0] per odometry message (None: all 0)

    @property
    def fs_Hz(self) -> float:
        return float(1e9 / np.median(np.diff(self.stamps_ns)))

    @property
    def duration_s(self) -> float:
        return float((self.stamps_ns[-1] - self.stamps_ns[0]) * 1e-9 + 1 / self.fs_Hz)

    @classmethod
    def from_run(cls, result: SimResult, accel: np.ndarray | None = None,
                 odom_rate_Hz: float = ODOM_RATE_HZ) -> "Recording":
        """A simulated run as if read from its bag (stamps from 0, odometry at 100 Hz, no
        truth topics): what tests and benchmarks feed the estimator. ``accel`` replaces
        the run's accelerations (faults)."""
        st = np.round(result.t_s * 1e9).astype(np.int64)
        k = max(1, int(round(result.fs_Hz / odom_rate_Hz)))
        odo = [odom_at(result, i) for i in range(0, st.size, k)]
        return cls(None, "block", st, result.accel if accel is None else accel, st[::k],
                   np.array([o[0] for o in odo]), np.array([o[1] for o in odo]),
                   odom_cov_m2=np.array([o[2] for o in odo]))

    @property
    def has_truth(self) -> bool:
        return self.truth_x_m is not None

    def truth_at(self, rail: str, x_m: np.ndarray) -> np.ndarray:
        """Ground truth of a rail (m) at chainages x, linearly interpolated (evaluation.md)."""
        return np.interp(x_m, self.truth_x_m, getattr(self, f"truth_{rail}_m"))


SIMULATION_KEY = "train_track_monitor/simulation"


def simulation_config(path: str | Path) -> dict:
    """The simulator's settings a bag was written with (``write_run_bag``; ``estimator_given``
    says what a field scenario gives the estimator), or {} for a bag without them."""
    from ..io.yamlio import load_yaml
    try:
        info = load_yaml((Path(path) / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        return json.loads(info["custom_data"][SIMULATION_KEY])
    except (OSError, ValueError, KeyError, TypeError):   # a recorded (not simulated) or damaged bag: nothing known
        return {}


def load_recording(path: str | Path) -> Recording:
    """Read a bag of either input form; raises BagError with a one-line reason."""
    raw = read_bag(path)
    notes: list[str] = []
    notes += raw.notes + raw.damage_notes()
    if raw.truncated:
        notes.append(f"bag is truncated ({raw.truncation_reason}); read what was complete")
    if m.ACCEL_TOPIC in raw.topics:
        form = "block"
        stamps, accel = _block_samples(raw, notes)
    elif any(m.imu_topic(c) in raw.topics for c in m.CHANNELS):
        form = "imu"
        stamps, accel = _imu_samples(raw, notes)
    else:
        raise BagError(f"{path}: no axle-box topics ({m.ACCEL_TOPIC} or axle_box/w*/imu); "
                       f"topics: {', '.join(sorted(raw.topics)) or 'none'}")
    if stamps.size < 2:
        raise BagError(f"{path}: fewer than 2 axle-box samples")
    if np.any(np.diff(stamps) <= 0):           # dropped and counted by the intake, as the node does
        notes.append(f"axle-box stamps step back or repeat {int(np.sum(np.diff(stamps) <= 0))} time(s)")
    bad = ~np.isfinite(accel)
    if bad.any():
        notes.append(f"{int(bad.sum())} NaN/Inf samples: runs up to 10 ms are interpolated, a longer one "
                     f"drops its channel (the filter restarts around it)")
    odom = raw.of(m.ODOM_TOPIC)
    if not odom:
        raise BagError(f"{path}: no odometry ({m.ODOM_TOPIC}): chainage and speed are unknown")
    ost, os_, ov, ovar = _odometry(raw, notes)
    rec = Recording(Path(path), form, stamps, accel, ost, os_, ov, truncated=raw.truncated, notes=notes,
                    messages=raw, damaged=bool(raw.damage), odom_cov_m2=ovar)
    if raw.of(m.TRUTH_PROFILE_TOPIC):
        truth = read_profile_topic(raw, m.TRUTH_PROFILE_TOPIC)
        rec.truth_x_m, rec.truth_left_m, rec.truth_right_m = truth["x"], truth["left"], truth["right"]
    for r in raw.of(m.TRUTH_DEFECTS_TOPIC):
        rec.truth_defects.extend(m.decode_defects(m.deserialize(r.data, m.DIAGNOSTIC_ARRAY)))
    return rec


def _block_samples(raw: BagContents, notes: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """The samples of the block messages; a message that does not decode, or whose sample
    times are not finite and increasing, is dropped (as the node rejects it) and noted;
    if none decodes the bag is refused with the first reason."""
    msgs = raw.of(m.ACCEL_TOPIC)
    if not msgs:
        return np.zeros(0, np.int64), np.zeros((0, 8))
    groups, first = accel_groups([r.data for r in msgs])
    if not groups:
        raise BagError(f"{raw.path}: {m.ACCEL_TOPIC}: {first} (8 channels {', '.join(m.CHANNELS)} needed)") \
            from first
    stamps, accel, good = good_samples(groups)
    if good < len(msgs):
        notes.append(f"{len(msgs) - good} of {len(msgs)} {m.ACCEL_TOPIC} messages undecodable or with bad "
                     f"sample times (damaged?): dropped")
    return stamps, accel


def accel_groups(datas: list[bytes]) -> tuple[list[cdr.AccelBatch], Exception | None]:
    """``cdr.decode_accel_batch`` of block messages; if one does not decode, one by one (the
    others kept): the batches and the first message's error."""
    try:
        return cdr.decode_accel_batch(datas), None
    except Exception:  # noqa: BLE001 - one bad message: decode them one by one
        groups, first = [], None
        for i, d in enumerate(datas):
            try:
                got = cdr.decode_accel_batch([d])
            except Exception as exc:  # noqa: BLE001 - damaged or foreign: dropped
                first = first or exc
                continue
            for g in got:
                g.index = g.index + i
            groups += got
        return groups, first


def good_samples(groups: list[cdr.AccelBatch]) -> tuple[np.ndarray, np.ndarray, int]:
    """(stamps ns, samples × channels, blocks kept) of decoded blocks in message order; a block
    whose sample times are not finite and increasing is dropped (as the node rejects it)."""
    n_ch = len(m.CHANNELS)
    parts = []
    for g in groups:
        t = g.t_s
        ok = np.isfinite(t).all(axis=1) & (np.diff(t, axis=1) > 0).all(axis=1)
        st = g.stamp_ns[:, None] + np.round(t * 1e9).astype(np.int64)
        parts.append((g.index[ok], st[ok], g.accel[ok]))
    if len(parts) == 1:
        _, st, acc = parts[0]
        return st.reshape(-1), acc.reshape(-1, acc.shape[-1]), st.shape[0]
    rows = sorted((int(i), s, a) for idx, st, acc in parts for i, s, a in zip(idx, st, acc))
    if not rows:
        return np.zeros(0, np.int64), np.zeros((0, n_ch)), 0
    return np.concatenate([r[1] for r in rows]), np.vstack([r[2] for r in rows]), len(rows)


def _odometry(raw: BagContents, notes: list[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Stamps, chainage, speed and chainage variance (pose.covariance[0]) of the odometry;
    undecodable messages dropped and noted."""
    datas = [r.data for r in raw.of(m.ODOM_TOPIC)]
    try:
        return cdr.decode_odometry_batch(datas, variance=True)
    except Exception:  # noqa: BLE001 - one bad message: decode them one by one
        rows = []
        for d in datas:
            try:
                msg = m.deserialize(d, m.ODOMETRY)
                rows.append((*m.decode_odometry(msg), float(msg.pose.covariance[0])))
            except Exception:  # noqa: BLE001 - damaged: dropped
                pass
        notes.append(f"{len(datas) - len(rows)} of {len(datas)} {m.ODOM_TOPIC} messages undecodable (damaged?): "
                     f"dropped")
        if not rows:
            raise BagError(f"{raw.path}: no decodable odometry ({m.ODOM_TOPIC})") from None
        st, s_, v, var = zip(*rows)
        return np.array(st, np.int64), np.array(s_, float), np.array(v, float), np.array(var, float)


def _imu_samples(raw: BagContents, notes: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """Align the eight Imu topics by stamp; a channel missing at a stamp is NaN."""
    per = {}
    missing = [c for c in m.CHANNELS if m.imu_topic(c) not in raw.topics]
    if missing:
        raise BagError(f"{raw.path}: Imu input lacks channels {', '.join(missing)} (8 needed)")
    for c in m.CHANNELS:
        st, az, _ = cdr.decode_imu_batch([r.data for r in raw.of(m.imu_topic(c))])
        per[c] = (st, az)
    stamps = np.unique(np.concatenate([s for s, _ in per.values()]))
    accel = np.full((stamps.size, len(m.CHANNELS)), np.nan)
    for j, c in enumerate(m.CHANNELS):
        s, z = per[c]
        accel[np.searchsorted(stamps, s), j] = z
    holes = int(np.isnan(accel).any(axis=1).sum())
    if holes:
        notes.append(f"{holes} instants lack one or more Imu channels")
    return stamps, accel


def _instants(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``np.unique(s)`` and where each of ``s`` is in it (``searchsorted``); for stamps in
    order (the Imu messages of a bag: instant by instant) without a sort."""
    step = np.diff(s)
    if not (step >= 0).all():
        stamps = np.unique(s)
        return stamps, np.searchsorted(stamps, s)
    new = np.empty(s.size, bool)
    new[:1] = True
    new[1:] = step > 0
    return s[new], np.cumsum(new) - 1


def read_profile_topic(raw: BagContents, topic: str = m.PROFILE_TOPIC) -> dict[str, np.ndarray]:
    """A profile topic of a bag (the estimator's, or the truth) as x, left, right, left_sigma, right_sigma
    and valid (False while the filter settled; all True without the field) on the left rail's chainage
    (sorted, duplicates dropped)."""
    msgs = raw.of(topic)
    if not msgs:
        raise BagError(f"{raw.path}: no {topic} messages")
    cols = cdr.decode_profile_batch([r.data for r in msgs])
    x, y, z, sg, ok = (cols[k] for k in ("x", "y", "z", "sigma", "valid"))
    out = {}
    for rail, side in (("left", y > 0), ("right", y < 0)):
        xs, o = np.unique(x[side], return_index=True)
        out[rail] = (xs, z[side][o], sg[side][o], ok[side][o])
    xl = out["left"][0]
    return {"x": xl, "left": out["left"][1], "right": np.interp(xl, out["right"][0], out["right"][1]),
            "left_sigma": out["left"][2], "right_sigma": np.interp(xl, out["right"][0], out["right"][2]),
            "valid": out["left"][3]}


# ------------------------------------------------------------------ a bag as a stream
STREAM_BATCH_BYTES = 4 << 20      # message bytes decoded together (~ 35 s of block-form data)


@dataclass
class StreamBatch:
    """What one stretch of a bag held, decoded: samples (stamps, L×8), odometry, truth profile."""

    stamps_ns: np.ndarray
    accel: np.ndarray
    odom_stamps_ns: np.ndarray
    odom_chainage_m: np.ndarray
    odom_speed_mps: np.ndarray
    odom_cov_m2: np.ndarray
    truth_x_m: np.ndarray
    truth_left_m: np.ndarray
    truth_right_m: np.ndarray


def _empty_batch() -> StreamBatch:
    z = np.zeros(0)
    return StreamBatch(np.zeros(0, np.int64), np.zeros((0, len(m.CHANNELS))), np.zeros(0, np.int64), z, z, z, z, z, z)


class BagStream:
    """``load_recording`` as a stream: the bag read in file order (``bags.iter_bag``) and
    decoded a few MB at a time (``batches``), in bounded memory at any length.

    Decoding is ``load_recording``'s, batch by batch; afterwards the attributes hold
    what ``Recording`` would (form, counts, first/last stamps and odometry, the truth's
    ends and defects, the notes in the same order). Where the stream cannot give what
    the whole-recording reading gives, ``inexact`` says why (then the caller reads the
    bag whole): the Imu instants are aligned as they complete (a value that comes after
    its instant was released), the truth must come in increasing chainage with both
    rails on one grid, the input form must be decided by the first axle-box message,
    and an odometry message that does not decode. ``fs_Hz()`` is the exact median
    sample step of the whole recording (a histogram of the integer steps).
    """

    def __init__(self, path: str | Path, batch_bytes: int | None = None):
        self.path = Path(path)
        self.batch_bytes = STREAM_BATCH_BYTES if batch_bytes is None else batch_bytes
        self.raw = BagContents(self.path)
        self.input_form: str | None = None
        self.inexact: list[str] = []
        self.samples = 0
        self.first_ns: int | None = None
        self.last_ns: int | None = None
        self._steps: dict[int, int] = {}          # sample step (ns) → count
        self.steps_not_increasing = 0
        self.nonfinite = 0
        self.block_messages = self.block_good = 0
        self._block_error: Exception | None = None
        self.imu_holes = 0
        self.odometry = 0
        self.odom_first: tuple[float, float] | None = None       # (chainage, speed) of the first message
        self.odom_last: tuple[float, float] | None = None
        self.speed_range: list[float] | None = None
        self.truth_defects: list[dict] = []
        self.truth_first_x: float | None = None
        self.truth_last_x: float | None = None
        self.min_log_ns: int | None = None
        self.bytes_read = 0
        self._imu_left: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None   # (stamp, value, column): unaligned
        self._imu_seen: set[int] = set()                 # the columns of the channels seen so far
        self._imu_latest: dict[str, int] = {}
        self._imu_released: int | None = None
        self.notes: list[str] = []

    # -------------------------------------------------------------- reading
    def batches(self) -> Iterator[StreamBatch]:
        """Decoded ``StreamBatch``es, each from about ``batch_bytes`` of messages; raises
        BagError as ``load_recording`` (some only at the end)."""
        batch = MessageBatch()
        for names, recs in iter_bag_chunks(self.path, self.raw):
            lo = int(recs.log_ns.min())
            self.min_log_ns = lo if self.min_log_ns is None else min(self.min_log_ns, lo)
            batch.add(names, recs)
            if batch.size >= self.batch_bytes:
                self.bytes_read += batch.size
                yield self._decode(batch, final=False)
                batch = MessageBatch()
        self.bytes_read += batch.size
        yield self._decode(batch, final=True)
        self._finish()

    def _finish(self) -> None:
        raw, path = self.raw, self.path
        form = "block" if m.ACCEL_TOPIC in raw.topics else \
            "imu" if any(m.imu_topic(c) in raw.topics for c in m.CHANNELS) else None
        if form is None:
            raise BagError(f"{path}: no axle-box topics ({m.ACCEL_TOPIC} or axle_box/w*/imu); "
                           f"topics: {', '.join(sorted(raw.topics)) or 'none'}")
        if form != self.input_form:
            self.inexact.append(f"the input form ({form}) was declared after the first axle-box message")
        if form == "imu":
            missing = [c for c in m.CHANNELS if m.imu_topic(c) not in raw.topics]
            if missing:
                raise BagError(f"{path}: Imu input lacks channels {', '.join(missing)} (8 needed)")
        if form == "block" and self.block_messages and self._block_error is not None and not self.block_good:
            raise BagError(f"{path}: {m.ACCEL_TOPIC}: {self._block_error} (8 channels {', '.join(m.CHANNELS)} "
                           f"needed)") from self._block_error
        if self.samples < 2:
            raise BagError(f"{path}: fewer than 2 axle-box samples")
        if not self.odometry:
            raise BagError(f"{path}: no odometry ({m.ODOM_TOPIC}): chainage and speed are unknown")
        notes = raw.notes + [f"bag damaged: {d.describe(self.min_log_ns)}" for d in raw.damage]
        if raw.truncated:
            notes.append(f"bag is truncated ({raw.truncation_reason}); read what was complete")
        if form == "block" and self.block_good < self.block_messages:
            notes.append(f"{self.block_messages - self.block_good} of {self.block_messages} {m.ACCEL_TOPIC} "
                         f"messages undecodable or with bad sample times (damaged?): dropped")
        if form == "imu" and self.imu_holes:
            notes.append(f"{self.imu_holes} instants lack one or more Imu channels")
        if self.steps_not_increasing:
            notes.append(f"axle-box stamps step back or repeat {self.steps_not_increasing} time(s)")
        if self.nonfinite:
            notes.append(f"{self.nonfinite} NaN/Inf samples: runs up to 10 ms are interpolated, a longer one "
                         f"drops its channel (the filter restarts around it)")
        self.notes = notes

    # ------------------------------------------------------------- decoding
    def _decode(self, msgs: MessageBatch, final: bool) -> StreamBatch:
        out = _empty_batch()
        if self.input_form is None and (m.ACCEL_TOPIC in msgs or any(t.endswith("/imu") for t in msgs)):
            self.input_form = "block" if m.ACCEL_TOPIC in self.raw.topics else "imu"
        if self.input_form == "block":
            out.stamps_ns, out.accel = self._block(msgs.get(m.ACCEL_TOPIC, []))
        elif self.input_form == "imu":
            out.stamps_ns, out.accel = self._imu_rows(msgs, final)
        self._count(out.stamps_ns, out.accel)
        odom = msgs.get(m.ODOM_TOPIC, [])
        if odom:
            try:
                out.odom_stamps_ns, out.odom_chainage_m, out.odom_speed_mps, out.odom_cov_m2 = \
                    cdr.decode_odometry_batch(odom, variance=True)
            except Exception:  # noqa: BLE001 - a damaged message: the whole reading says what
                self.inexact.append(f"an undecodable {m.ODOM_TOPIC} message")
            else:
                self._odometry(out)
        truth = msgs.get(m.TRUTH_PROFILE_TOPIC, [])
        if truth:
            out.truth_x_m, out.truth_left_m, out.truth_right_m = self._truth(truth)
        for d in msgs.get(m.TRUTH_DEFECTS_TOPIC, []):
            self.truth_defects.extend(m.decode_defects(m.deserialize(d, m.DIAGNOSTIC_ARRAY)))
        return out

    def _count(self, stamps: np.ndarray, accel: np.ndarray) -> None:
        if not stamps.size:
            return
        d = np.diff(stamps) if self.last_ns is None else np.diff(stamps, prepend=self.last_ns)
        if d.size and d[0] > 0 and bool((d == d[0]).all()):   # the usual: one sample step throughout
            step = int(d[0])
            self._steps[step] = self._steps.get(step, 0) + d.size
        else:
            v, c = np.unique(d, return_counts=True)
            for a, b in zip(v.tolist(), c.tolist()):
                self._steps[a] = self._steps.get(a, 0) + b
            self.steps_not_increasing += int(np.sum(d <= 0))
        self.first_ns = int(stamps[0]) if self.first_ns is None else self.first_ns
        self.last_ns = int(stamps[-1])
        self.samples += stamps.size
        self.nonfinite += accel.size - int(np.count_nonzero(np.isfinite(accel)))

    def _odometry(self, b: StreamBatch) -> None:
        if not b.odom_stamps_ns.size:
            return
        self.odometry += b.odom_stamps_ns.size
        s, v = b.odom_chainage_m, b.odom_speed_mps
        self.odom_first = self.odom_first or (float(s[0]), float(v[0]))
        self.odom_last = (float(s[-1]), float(v[-1]))
        lo, hi = float(v.min()), float(v.max())
        self.speed_range = [lo, hi] if self.speed_range is None else \
            [min(lo, self.speed_range[0]), max(hi, self.speed_range[1])]

    def fs_Hz(self) -> float:
        """1 / the median sample step of the whole recording (``Recording.fs_Hz``)."""
        keys = sorted(self._steps)
        n = sum(self._steps.values())
        acc, lo, hi = 0, None, None
        for k in keys:
            acc += self._steps[k]
            if lo is None and acc >= (n + 1) // 2:
                lo = k
            if acc >= n // 2 + 1:
                hi = k
                break
        med = float(lo) if n % 2 else (float(lo) + float(hi)) / 2
        return float(1e9 / med)

    @property
    def duration_s(self) -> float:
        return float((self.last_ns - self.first_ns) * 1e-9 + 1 / self.fs_Hz())

    def _block(self, datas: list[bytes]) -> tuple[np.ndarray, np.ndarray]:
        """``_block_samples`` of one batch."""
        if not datas:
            return np.zeros(0, np.int64), np.zeros((0, len(m.CHANNELS)))
        self.block_messages += len(datas)
        groups, first = accel_groups(datas)
        self._block_error = self._block_error or first
        if not groups:
            return np.zeros(0, np.int64), np.zeros((0, len(m.CHANNELS)))
        stamps, accel, good = good_samples(groups)
        self.block_good += good
        return stamps, accel

    def _imu_rows(self, msgs: MessageBatch, final: bool) -> tuple[np.ndarray, np.ndarray]:
        """``_imu_samples`` of the instants every channel has passed (all at the end): the Imu
        messages of all channels decoded together (``cdr.imu_values`` of each length),
        each value kept with its channel's column, in each channel's file order."""
        n_ch = len(m.CHANNELS)
        col_of = msgs.index_of([m.imu_topic(c) for c in m.CHANNELS])
        parts = []
        for length, same in msgs.by_length().items():
            col = col_of[same.tids]
            sel = col >= 0
            if not sel.any():
                continue
            at = cdr.imu_columns(length)                    # only the bytes read, not whole messages joined
            head, az_bytes = (same.columns(0, 16), same.columns(at, at + 8)) if at else (None, None)
            st, az, _, _ = cdr.imu_values(head, az_bytes, col.size, length, lambda k: same.rows[k], wanted=sel)
            parts.append((st[sel], az[sel], col[sel], same.seq[sel]) if not sel.all() else (st, az, col, same.seq))
        if parts:
            st, az, col, seq = (np.concatenate([p[i] for p in parts]) for i in range(4))
            if len(parts) > 1:                              # lengths apart: back into file order
                o = np.argsort(seq, kind="stable")
                st, az, col = st[o], az[o], col[o]
            present = np.flatnonzero(np.bincount(col, minlength=n_ch)).tolist()
            if self._imu_released is not None:
                for j in np.unique(col[st <= self._imu_released]).tolist():
                    self.inexact.append("an Imu value came after its instant had been aligned")
            tops = np.full(n_ch, np.iinfo(np.int64).min)
            np.maximum.at(tops, col, st)                    # each channel's latest stamp in the batch
            for j in present:
                top = int(tops[j])
                self._imu_latest[m.CHANNELS[j]] = max(self._imu_latest.get(m.CHANNELS[j], top), top)
            self._imu_seen.update(present)
            old = self._imu_left
            self._imu_left = (st, az, col) if old is None else \
                (np.concatenate((old[0], st)), np.concatenate((old[1], az)), np.concatenate((old[2], col)))
        if not self._imu_seen:
            return np.zeros(0, np.int64), np.zeros((0, n_ch))
        limit = np.iinfo(np.int64).max if final else \
            min(self._imu_latest.get(c, np.iinfo(np.int64).min) for c in m.CHANNELS)
        s, z, col = self._imu_left
        keep = s <= limit
        self._imu_left = (s[~keep], z[~keep], col[~keep])
        s, z, col = s[keep], z[keep], col[keep]
        stamps, at = _instants(s)
        accel = np.full((stamps.size, n_ch), np.nan)
        accel[at, col] = z                                  # a repeated stamp: the channel's last value
        self.imu_holes += int(np.isnan(accel).any(axis=1).sum())
        if stamps.size:
            self._imu_released = int(stamps[-1])
        return stamps, accel

    def _truth(self, datas: list[bytes]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``read_profile_topic`` of one batch of truth messages (exact while the truth comes in
        increasing chainage, both rails on one grid)."""
        cols = cdr.decode_profile_batch(datas)
        x, y, z = cols["x"], cols["y"], cols["z"]
        out = {}
        for rail, side in (("left", y > 0), ("right", y < 0)):
            xs, o = np.unique(x[side], return_index=True)
            out[rail] = (xs, z[side][o])
        xl = out["left"][0]
        behind = bool(xl.size) and self.truth_last_x is not None and xl[0] <= self.truth_last_x
        if behind or not np.array_equal(xl, out["right"][0]):
            self.inexact.append("the truth profile is not in increasing chainage on one grid")
        if xl.size:
            self.truth_first_x = float(xl[0]) if self.truth_first_x is None else self.truth_first_x
            self.truth_last_x = float(xl[-1])
        return xl, out["left"][1], out["right"][1]

    @property
    def has_truth(self) -> bool:
        return self.truth_first_x is not None
