"""Fast batch decoders of CDR messages at fixed offsets (hand-computed layouts).

``messages.py`` is the codec (the rosbags type store); this module reads many
messages of one layout at once as a 2-D byte array with ``numpy.frombuffer``,
about 50× faster than one deserialisation per message. Any message whose
layout is not the plain little-endian one falls back to ``messages``.
Offsets follow the CDR rules: a 4-byte encapsulation header, then fields
aligned to their size; a string is a uint32 length (with its NUL) and bytes.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .messages import (CHANNELS, IMU, ODOMETRY, POINTCLOUD2, AccelBlock, decode_accel_block, decode_odometry,
                       decode_profile, deserialize, stamp_ns)


@dataclass
class Grouped:
    """Messages already grouped by length (``bags.MessageBatch``): ``n`` in all, and per length
    their indices (in the order they came) and a 2-D uint8 array of their bytes, one row each.
    The batch decoders here take it in place of a list of bytes."""

    n: int
    groups: list[tuple[np.ndarray, np.ndarray]]

    def __len__(self) -> int:
        return self.n

    def datas(self) -> list[bytes]:
        """The messages as bytes, in order."""
        out = [b""] * self.n
        for idx, raw in self.groups:
            for i, row in zip(np.asarray(idx).tolist(), raw):
                out[i] = row.tobytes()
        return out

    def __iter__(self):
        return iter(self.datas())


def _by_length(datas: "list[bytes | memoryview] | Grouped"):
    """Messages grouped by byte length: (indices, 2-D uint8 array of their bytes) per length."""
    if isinstance(datas, Grouped):
        yield from datas.groups
        return
    lengths = np.fromiter(map(len, datas), np.int64, len(datas))
    if lengths.size and np.all(lengths == lengths[0]):   # the usual batch: one layout, one join
        yield range(len(datas)), np.frombuffer(b"".join(datas), np.uint8).reshape(len(datas), int(lengths[0]))
        return
    by_len: dict[int, list[int]] = {}
    for i, d in enumerate(datas):
        by_len.setdefault(len(d), []).append(i)
    for length, idx in by_len.items():
        yield idx, np.frombuffer(b"".join(bytes(datas[i]) for i in idx), np.uint8).reshape(len(idx), length)


def _stamps(raw: np.ndarray) -> np.ndarray:
    """header.stamp (ns) of every row of CDR bytes (sec at byte 4, nanosec at 8)."""
    return (raw[:, 4:8].copy().view("<i4")[:, 0].astype(np.int64) * 1_000_000_000
            + raw[:, 8:12].copy().view("<u4")[:, 0].astype(np.int64))


class ImuLayout:
    """The fixed CDR layout of a little-endian sensor_msgs/Imu with a given frame id:
    ``read`` gives (stamp ns, linear_acceleration.z) with two ``struct`` reads, or
    None when a message does not have that layout (then use ``decode_imu_batch``)."""

    def __init__(self, frame_id: str):
        import struct
        f = frame_id.encode() + b"\0"
        self.prefix = b"\x00\x01\x00\x00"                  # CDR little endian
        self.frame = struct.pack("<I", len(f)) + f
        base = 4 + ((12 + len(f) + 7) // 8) * 8
        self.length = base + 8 * 37
        self.az_offset = base + 8 * 27
        self._stamp = struct.Struct("<iI")
        self._f64 = struct.Struct("<d")

    def read_many(self, datas: list[bytes]) -> tuple[np.ndarray, np.ndarray] | None:
        """(stamps ns, linear_acceleration.z) of many messages of this layout, one ``frombuffer``;
        None if any is not of it."""
        if not all(len(d) == self.length for d in datas):
            return None
        raw = np.frombuffer(b"".join(datas), np.uint8).reshape(len(datas), self.length)
        head = np.frombuffer(self.prefix + b"\0" * 8 + self.frame, np.uint8)
        if not (np.all(raw[:, :4] == head[:4]) and np.all(raw[:, 12:12 + len(self.frame)] == head[12:])):
            return None
        return _stamps(raw), raw[:, self.az_offset:self.az_offset + 8].copy().view("<f8")[:, 0]

    def read(self, data: bytes) -> tuple[int, float] | None:
        if len(data) != self.length or data[:4] != self.prefix or data[12:12 + len(self.frame)] != self.frame:
            return None
        sec, nsec = self._stamp.unpack_from(data, 4)
        return sec * 1_000_000_000 + nsec, self._f64.unpack_from(data, self.az_offset)[0]


class AccelLayout:
    """Where the samples of a float64 ``axle_box/accel`` PointCloud2 lie in its CDR bytes:
    ``of`` a message's bytes and its deserialised form gives the data's offset (after
    the uint32 data length; the data are followed by is_dense and the middleware's
    0-3 bytes of padding), the sample count and the record dtype of t and the channels;
    None for big-endian bytes or a field that is not one float64. The one layout rule
    of ``AccelBlockLayout`` (the node) and ``decode_accel_batch`` (bags)."""

    __slots__ = ("offset", "n_bytes", "count", "dtype")

    def __init__(self, offset: int, n_bytes: int, count: int, dtype: np.dtype):
        self.offset, self.n_bytes, self.count, self.dtype = offset, n_bytes, count, dtype

    @classmethod
    def of(cls, data, msg, channels: Sequence[str] = CHANNELS, names: Sequence[str] | None = None
           ) -> "AccelLayout | None":
        """``names``: the fields of another cloud of float64 fields (default t and the channels)."""
        by_name = {f.name: f for f in msg.fields}
        names = ["t", *channels] if names is None else list(names)
        step = int(msg.point_step)
        f64 = all(k in by_name and by_name[k].datatype == 8 and by_name[k].count == 1
                  and by_name[k].offset + 8 <= step for k in names)
        if bytes(data[:2]) != b"\x00\x01" or not f64 or msg.is_bigendian:
            return None
        n_bytes = int(msg.width) * int(msg.height) * step
        for pad in range(4):                   # data, is_dense (one byte), then 0-3 bytes of padding
            off = len(data) - 1 - n_bytes - pad
            if off > 16 and int.from_bytes(data[off - 4:off], "little") == n_bytes:
                break
        else:
            return None
        dtype = np.dtype({"names": names, "formats": ["<f8"] * len(names),
                          "offsets": [by_name[k].offset for k in names], "itemsize": step})
        return cls(off, n_bytes, n_bytes // step if step else 0, dtype)


class AccelBlockLayout:
    """The CDR layout of one source's ``axle_box/accel`` blocks, learnt from a decoded one
    (``learn``): a later block of the same length whose bytes between the stamp and the data
    (frame id, height, width, fields, point step, data length) are the same is read with
    one ``numpy.frombuffer`` at the data's offset (``read``, ≈ 15 µs instead of ≈ 500 µs),
    None for any other (then deserialise, and learn that one)."""

    def __init__(self, channels: Sequence[str] = CHANNELS):
        self.channels = list(channels)
        self._length = -1
        self._head = b""
        self._lay: AccelLayout | None = None
        self._frame = ""

    def learn(self, data: bytes, msg) -> None:
        """Take the layout of ``data``, deserialised as ``msg`` (float64 fields only; else none)."""
        self._length = -1
        lay = AccelLayout.of(data, msg, self.channels)
        if lay is None:
            return
        self._lay = lay
        self._length, self._head, self._frame = len(data), bytes(data[12:lay.offset]), msg.header.frame_id

    def read(self, data: bytes) -> AccelBlock | None:
        lay = self._lay
        if len(data) != self._length or data[12:lay.offset] != self._head or data[:2] != b"\x00\x01":
            return None
        rec = np.frombuffer(data, lay.dtype, offset=lay.offset, count=lay.count)
        sec, nsec = int.from_bytes(data[4:8], "little", signed=True), int.from_bytes(data[8:12], "little")
        return AccelBlock(sec * 1_000_000_000 + nsec, self._frame, rec["t"].copy(),
                          np.stack([rec[c] for c in self.channels], axis=-1))


def imu_columns(length: int) -> int:
    """Where ``linear_acceleration.z`` lies in an Imu message of ``length`` bytes of the plain
    little-endian layout (after orientation 4, its cov 9, ω 3, cov 9, a.x, a.y), 0 where no
    message of that length is of it (too short for the fixed fields)."""
    return length - 8 * 10 if length >= 16 + 8 * 37 else 0


def imu_values(head: np.ndarray | None, az_bytes: np.ndarray | None, n: int, length: int, row, frames=None,
               wanted: np.ndarray | None = None):
    """Stamps (ns), ``linear_acceleration.z`` (m/s²), which were read from the bytes and the frame
    ids' lengths of ``n`` Imu messages of ``length`` bytes, from their first 16 bytes (``head``)
    and the 8 at ``imu_columns(length)``; a message not of the plain little-endian layout is
    deserialised (``row(k)`` gives its bytes; its frame id into ``frames`` where given), only
    where ``wanted`` (the rows that are Imu messages; default all)."""
    stamps, az = np.zeros(n, np.int64), np.zeros(n)
    if head is not None:
        flen = head[:, 12:16].copy().view("<u4")[:, 0].astype(np.int64)
        base = 4 + ((12 + flen + 7) // 8) * 8           # orientation, 8-aligned after the frame id
        ok = (head[:, 1] == 1) & (base + 8 * 37 == length)
        stamps[ok] = _stamps(head)[ok]
        az[ok] = az_bytes.copy().view("<f8")[ok, 0]
    else:
        flen, ok = np.zeros(n, np.int64), np.zeros(n, bool)
    for k in np.flatnonzero(~ok if wanted is None else ~ok & wanted).tolist():   # not the plain layout
        msg = deserialize(row(k), IMU)
        stamps[k], az[k] = stamp_ns(msg.header), msg.linear_acceleration.z
        if frames is not None:
            frames[k] = msg.header.frame_id
    return stamps, az, ok, flen


def decode_imu_rows(raw: np.ndarray, frames: bool = False):
    """Stamps (ns) and ``linear_acceleration.z`` (m/s²) of Imu messages of one length, one
    row of CDR bytes each (and with ``frames`` their frame ids). Each row of the plain
    little-endian layout (once the frame id's length is known, sensor_msgs/Imu is fixed)
    is read from its bytes, all at once; any other row goes through the deserialiser."""
    n, length = raw.shape
    names = [""] * n if frames else None
    at = imu_columns(length)
    stamps, az, ok, flen = imu_values(raw[:, :16] if at else None, raw[:, at:at + 8] if at else None, n, length,
                                      lambda k: raw[k], names)
    if frames:
        for fl in np.unique(flen[ok]).tolist() if ok.any() else ():
            sel = np.flatnonzero(ok & (flen == fl))
            col = raw[sel, 16:16 + fl - 1]                  # the frame id without its NUL
            if np.all(col == col[0]):                       # the usual case: one frame per topic
                name = col[0].tobytes().decode(errors="replace")
                for i in sel.tolist():
                    names[i] = name
            else:
                name_of = {u.tobytes(): u.tobytes().decode(errors="replace") for u in np.unique(col, axis=0)}
                for k, i in enumerate(sel.tolist()):
                    names[i] = name_of[col[k].tobytes()]
    return (stamps, az, names) if frames else (stamps, az)


def decode_imu_batch(datas: "list[bytes | memoryview] | Grouped") -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Stamps (ns), ``linear_acceleration.z`` (m/s²) and frame ids of many Imu messages at once:
    ``decode_imu_rows`` of each length's messages as one 2-D byte array (one
    ``numpy.frombuffer``), about 50× faster than one deserialisation per message."""
    n = len(datas)
    stamps, az, frames = np.zeros(n, np.int64), np.zeros(n), [""] * n
    for idx, raw in _by_length(datas):
        sel = np.asarray(idx)
        stamps[sel], az[sel], names = decode_imu_rows(raw, frames=True)
        for k, i in enumerate(sel.tolist()):
            frames[i] = names[k]
    return stamps, az, frames


@dataclass
class AccelBatch:
    """Blocks of one layout decoded together: message ``index`` (in the list given), stamp
    (ns) and frame per block, sample times t (s from the stamp, blocks × L) and
    accelerations (blocks × L × channels)."""

    index: np.ndarray
    stamp_ns: np.ndarray
    frame_id: str
    t_s: np.ndarray
    accel: np.ndarray


def decode_accel_batch(datas: "list[bytes | memoryview] | Grouped",
                       channels: Sequence[str] = CHANNELS) -> list[AccelBatch]:
    """Many ``axle_box/accel`` blocks at once: those laid out like the first one of their
    length (``AccelLayout``; the same bytes from the frame id to the data: only the stamp
    and the samples differ) are read as one strided view of their joined bytes; any other
    goes through ``decode_accel_block``, one batch each. Raises MessageError as that does."""
    out: list[AccelBatch] = []
    for idx, raw in _by_length(datas):
        length = raw.shape[1]
        first = deserialize(raw[0], POINTCLOUD2)
        blk0 = decode_accel_block(first, channels)         # raises for a message not of interfaces.md
        lay = AccelLayout.of(raw[0].tobytes(), first, channels) if len(idx) > 1 else None
        if lay is None or not bool(np.all(raw[:, 12:lay.offset] == raw[0, 12:lay.offset])):
            for k, i in enumerate(idx):
                b = blk0 if k == 0 else decode_accel_block(deserialize(raw[k], POINTCLOUD2), channels)
                out.append(AccelBatch(np.array([i]), np.array([b.stamp_ns], np.int64), b.frame_id, b.t_s[None],
                                      b.accel[None]))
            continue
        rec = np.ndarray((len(idx), lay.count), lay.dtype, buffer=raw, offset=lay.offset,
                         strides=(length, lay.dtype.itemsize))
        out.append(AccelBatch(np.asarray(idx), _stamps(raw), blk0.frame_id, rec["t"].copy(),
                              np.stack([rec[c] for c in channels], axis=-1)))
    return out


PROFILE_FIELDS = ("x", "y", "z", "sigma")
# message length → (bytes 12 up to the data, layout, field names) of a profile message read before: a
# batch whose messages all have those bytes (frame id, fields, sizes) is read without deserialising one
_PROFILE_LAYOUTS: dict[int, tuple[np.ndarray, AccelLayout, list[str]]] = {}


def decode_profile_batch(datas: "list[bytes | memoryview] | Grouped") -> dict[str, np.ndarray]:
    """``messages.decode_profile`` of many profile messages (``roughness/profile``,
    ``ground_truth/profile``), their points joined in message order. Messages laid out like
    the first one of their length (the same bytes from the frame id to the data), or like one
    read before (``_PROFILE_LAYOUTS``), are read as one strided view; any other is deserialised."""
    per: list[dict | None] = [None] * len(datas)
    for idx, raw in _by_length(datas):
        known = _PROFILE_LAYOUTS.get(raw.shape[1])
        if known is not None and bytes(raw[0, :2]) == b"\x00\x01" \
                and bool(np.all(raw[:, 12:known[1].offset] == known[0])):
            names, lay = known[2], known[1]            # bytes 12 up to the data as a message read before
        else:
            first = deserialize(raw[0], POINTCLOUD2)
            names = [*PROFILE_FIELDS, *(["valid"] if any(f.name == "valid" for f in first.fields) else [])]
            lay = AccelLayout.of(raw[0].tobytes(), first, names=names)   # one message too: decode_cloud's values
            if lay is not None:
                if len(_PROFILE_LAYOUTS) >= 16:
                    _PROFILE_LAYOUTS.clear()
                _PROFILE_LAYOUTS[raw.shape[1]] = (raw[0, 12:lay.offset].copy(), lay, names)
        if lay is None or not bool(np.all(raw[:, 12:lay.offset] == raw[0, 12:lay.offset])):
            for k, i in enumerate(idx):
                per[i] = decode_profile(first if k == 0 else deserialize(raw[k], POINTCLOUD2))
            continue
        rec = np.ndarray((len(idx), lay.count), lay.dtype, buffer=raw, offset=lay.offset,
                         strides=(raw.shape[1], lay.dtype.itemsize))
        for k, i in enumerate(np.asarray(idx).tolist()):
            r = rec[k]
            per[i] = {f: r[f] for f in names}
            per[i]["valid"] = r["valid"] > 0.5 if "valid" in names else np.ones(lay.count, bool)
    keys = (*PROFILE_FIELDS, "valid")
    if not per:
        return {k: np.zeros(0, bool if k == "valid" else float) for k in keys}
    return {k: np.concatenate([p[k] for p in per]) for k in keys}


def decode_accel_blocks(datas: list[bytes | memoryview], channels: Sequence[str] = CHANNELS) -> list[AccelBlock]:
    """``decode_accel_batch`` as one ``AccelBlock`` per message, in the order given."""
    out: list[AccelBlock | None] = [None] * len(datas)
    for g in decode_accel_batch(datas, channels):
        for k, i in enumerate(g.index.tolist()):
            out[i] = AccelBlock(int(g.stamp_ns[k]), g.frame_id, g.t_s[k], g.accel[k])
    return out  # type: ignore[return-value]


def _odometry_offsets(f1: int, f2: int) -> tuple[int, int, int, int]:
    """(pose.position.x, pose.covariance[0], twist.linear.x, the message's length) of a plain
    little-endian Odometry whose header.frame_id and child_frame_id are f1 and f2 bytes long
    (their NULs included): the one layout of ``read_odometry`` and ``decode_odometry_batch``."""
    c0 = _child_frame_at(f1)
    pos = 4 + ((c0 - 4 + 4 + f2 + 7) // 8) * 8          # pose.position.x, 8-aligned
    cov = pos + 8 * (3 + 4)                               # pose.covariance[0], after position and orientation
    twist = pos + 8 * (3 + 4 + 36)                        # twist.linear.x, after the pose's covariance
    return pos, cov, twist, twist + 8 * (6 + 36)


def _child_frame_at(f1: int) -> int:
    """Offset of child_frame_id's uint32 length after a header.frame_id of f1 bytes (4-aligned)."""
    return 4 + ((12 + f1 + 3) // 4) * 4


def read_odometry(data: bytes, frame_id: bytes = b"track") -> tuple[int, float, float, float] | None:
    """(stamp ns, pose.position.x, twist.linear.x, pose.covariance[0]) of one plain
    little-endian Odometry whose header.frame_id is ``frame_id``, with ``struct`` at the
    offsets of ``_odometry_offsets``; None for any other message (then deserialise)."""
    import struct
    n = len(data)
    f1 = len(frame_id) + 1
    if n < 40 or data[:4] != b"\x00\x01\x00\x00" or struct.unpack_from("<I", data, 12)[0] != f1 \
            or data[16:16 + f1] != frame_id + b"\0":
        return None
    c0 = _child_frame_at(f1)
    if c0 + 4 > n:
        return None
    pos, cov, twist, length = _odometry_offsets(f1, struct.unpack_from("<I", data, c0)[0])
    if length != n:
        return None
    sec, nsec = struct.unpack_from("<iI", data, 4)
    f64 = struct.Struct("<d").unpack_from
    return sec * 1_000_000_000 + nsec, f64(data, pos)[0], f64(data, twist)[0], f64(data, cov)[0]


def decode_odometry_batch(datas: "list[bytes | memoryview] | Grouped",
                          variance: bool = False) -> tuple[np.ndarray, ...]:
    """Stamps (ns), chainage (m) and speed (m/s) of many Odometry messages at once;
    with ``variance`` also pose.covariance[0] (m², the chainage's variance).

    As ``decode_imu_batch``: messages whose two frame ids have the lengths of
    the first are decoded as one 2-D byte array (pose.position.x, its covariance
    and twist.linear.x at ``_odometry_offsets``); any other goes through the deserialiser.
    """
    n = len(datas)
    st, s, v, var = np.zeros(n, np.int64), np.zeros(n), np.zeros(n), np.zeros(n)
    for idx, raw in _by_length(datas):
        length = raw.shape[1]
        ok = length > 40 and raw[0, 1] == 1
        if ok:
            f1 = int(raw[0, 12:16].view("<u4")[0])
            c0 = _child_frame_at(f1)
            ok = c0 + 4 <= length
        if ok:
            f2 = int(raw[0, c0:c0 + 4].view("<u4")[0])
            pos, cov, twist, full = _odometry_offsets(f1, f2)
            ok = (full == length and np.all(raw[:, 12:16].view("<u4")[:, 0] == f1)
                  and np.all(raw[:, c0:c0 + 4].copy().view("<u4")[:, 0] == f2))
        if not ok:
            for k, i in enumerate(idx):
                msg = deserialize(raw[k], ODOMETRY)
                st[i], s[i], v[i] = decode_odometry(msg)
                var[i] = float(msg.pose.covariance[0])
            continue
        sel = np.asarray(idx)
        st[sel] = _stamps(raw)
        s[sel] = raw[:, pos:pos + 8].copy().view("<f8")[:, 0]
        v[sel] = raw[:, twist:twist + 8].copy().view("<f8")[:, 0]
        var[sel] = raw[:, cov:cov + 8].copy().view("<f8")[:, 0]
    return (st, s, v, var) if variance else (st, s, v)
