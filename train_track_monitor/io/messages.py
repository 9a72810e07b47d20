"""numpy ⇄ ROS 2 messages (CDR bytes), the layouts of interfaces.md.

One codec for bags and topics: messages are built and read with the
``rosbags`` type store (ROS 2 Jazzy definitions) and exchanged as CDR bytes,
which rclpy publishes and takes as serialized messages, so the nodes and the
bag tools share this file and nothing here imports rclpy. Stamps are integer
nanoseconds; every array is SI (s, m, m/s², m/s).
"""
from __future__ import annotations

import struct
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, Sequence

import numpy as np

CHANNELS = ("w1_left", "w1_right", "w2_left", "w2_right", "w3_left", "w3_right", "w4_left", "w4_right")
ACCEL_TOPIC = "axle_box/accel"
ODOM_TOPIC = "odom"
PROFILE_TOPIC = "roughness/profile"
DEFECTS_TOPIC = "roughness/defects"
DIAGNOSTICS_TOPIC = "/diagnostics"
TRUTH_PROFILE_TOPIC = "ground_truth/profile"
TRUTH_DEFECTS_TOPIC = "ground_truth/defects"
LATCHED_TOPICS = (TRUTH_DEFECTS_TOPIC,)     # transient local: a late subscriber still gets the last message


def is_latched(topic: str) -> bool:
    """Whether a topic (relative or namespaced) is one of the latched ones."""
    return any(topic == t or topic.endswith("/" + t) for t in LATCHED_TOPICS)


DEFECT_STATUS_NAME = "train_track_monitor/defect"

POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
IMU = "sensor_msgs/msg/Imu"
ODOMETRY = "nav_msgs/msg/Odometry"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"
FLOAT64 = 8
LEVEL = {"OK": 0, "WARN": 1, "ERROR": 2, "STALE": 3}


class MessageError(ValueError):
    """A message that does not follow interfaces.md (missing field, wrong type, …)."""


def imu_topic(channel: str) -> str:
    """``axle_box/w{N}_{side}/imu`` for a channel name ``w{N}_{side}``."""
    return f"axle_box/{channel}/imu"


def imu_frame(channel: str) -> str:
    """``axle_box_{N}_{side}`` for a channel name ``w{N}_{side}``."""
    return "axle_box_" + channel[1:]


@lru_cache(maxsize=1)
def typestore():
    """A rosbags type store of the messages of interfaces.md (``rostypes``: their Jazzy
    definitions, without importing every distribution's)."""
    from rosbags.typesys.store import Typestore
    from .rostypes import FIELDDEFS
    store = Typestore()
    store.register(FIELDDEFS)
    return store


@lru_cache(maxsize=1)
def jazzy_typestore():
    """rosbags' whole ROS 2 Jazzy store (a bag's topic of any other type)."""
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


def typestore_for(msgtype: str):
    """``typestore`` where it knows ``msgtype``, else ``jazzy_typestore``."""
    store = typestore()
    return store if msgtype in store.fielddefs else jazzy_typestore()


def T(name: str):
    """The rosbags class of a message type, e.g. ``T('std_msgs/msg/Header')``."""
    return typestore().types[name]


def serialize(msg: Any) -> bytes:
    return bytes(typestore().serialize_cdr(msg, msg.__msgtype__))


def deserialize(data: bytes | memoryview, msgtype: str) -> Any:
    return typestore().deserialize_cdr(bytes(data), msgtype)


def header(stamp_ns: int, frame_id: str):
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    return T("std_msgs/msg/Header")(stamp=T("builtin_interfaces/msg/Time")(sec=sec, nanosec=nsec),
                                    frame_id=frame_id)


def stamp_ns(hdr: Any) -> int:
    return int(hdr.stamp.sec) * 1_000_000_000 + int(hdr.stamp.nanosec)


# ------------------------------------------------------------ PointCloud2
def encode_cloud(stamp: int, frame_id: str, columns: dict[str, np.ndarray]) -> bytes:
    """A PointCloud2 (height 1, little endian, dense) of float64 fields, in order: the CDR bytes
    ``serialize`` gives (a test holds them equal), laid out from a cached prefix."""
    names = tuple(columns)
    return _cloud_bytes(stamp, frame_id, names, np.column_stack([np.asarray(columns[n], dtype="<f8") for n in names]))


def _cloud_bytes(stamp: int, frame_id: str, names: tuple[str, ...], points: np.ndarray) -> bytes:
    """``encode_cloud``'s bytes of ``points``: float64, C order, one point per row of its last axis
    (the fields ``names``, in order)."""
    prefix, at_width, at_row = _cloud_prefix(frame_id, names)
    sec, nsec = divmod(int(stamp), 1_000_000_000)
    head = bytearray(prefix)
    _STAMP.pack_into(head, 4, sec, nsec)
    n_bytes = points.size * 8
    _U32.pack_into(head, at_width, points.size // len(names))
    _U32X2.pack_into(head, at_row, n_bytes, n_bytes)         # row_step, then the data's length
    return b"".join((head, points.tobytes(), b"\x01"))       # the data, is_dense


_STAMP, _U32, _U32X2 = struct.Struct("<iI"), struct.Struct("<I"), struct.Struct("<II")


@lru_cache(maxsize=32)
def _cloud_prefix(frame_id: str, names: tuple[str, ...]) -> tuple[bytes, int, int]:
    """The CDR bytes of a ``encode_cloud`` message up to its data (stamp, width, row_step and
    the data's length 0, filled in per message), where width and row_step lie. CDR: a 4-byte
    encapsulation header, then each field aligned to its size from there; a string is a
    uint32 length (with its NUL) and its bytes; a sequence a uint32 count and its elements."""
    out = bytearray(b"\x00\x01\x00\x00")                # CDR, little endian

    def u32(v: int) -> int:
        out.extend(b"\0" * (-(len(out) - 4) % 4))
        at = len(out)
        out.extend(_U32.pack(v))
        return at

    def string(text: str) -> None:
        raw = text.encode() + b"\0"
        u32(len(raw))
        out.extend(raw)

    u32(0), u32(0)                                           # header.stamp (sec, nanosec)
    string(frame_id)
    u32(1)                                                   # height
    at_width = u32(0)
    u32(len(names))
    for i, name in enumerate(names):                         # PointField: name, offset, datatype, count
        string(name)
        u32(8 * i)
        out.append(FLOAT64)
        u32(1)
    out.append(0)                                            # is_bigendian
    u32(8 * len(names))                                      # point_step
    at_row = u32(0)                                          # row_step, then the data's length
    u32(0)
    return bytes(out), at_width, at_row


def decode_cloud(msg: Any, required: Sequence[str]) -> dict[str, np.ndarray]:
    """Columns of a float64 PointCloud2 by field name (one ``numpy.frombuffer``).

    Raises MessageError for a missing field, a field that is not float64, a
    big-endian cloud, or a data length that does not match.
    """
    if msg.is_bigendian:
        raise MessageError("big-endian PointCloud2 is not supported")
    by_name = {f.name: f for f in msg.fields}
    for name in required:
        if name not in by_name:
            raise MessageError(f"PointCloud2 lacks field '{name}'")
        f = by_name[name]
        if f.datatype != FLOAT64 or f.count != 1:
            raise MessageError(f"PointCloud2 field '{name}' is datatype {f.datatype} x{f.count}, expected float64")
    n = int(msg.width) * int(msg.height)
    step = int(msg.point_step)
    # rosbags gives an ndarray, rclpy an array.array, mcap-ros2 bytes: all buffers
    data = np.frombuffer(msg.data, dtype=np.uint8)
    if data.size != n * step or any(by_name[k].offset + 8 > step for k in required):
        raise MessageError(f"PointCloud2 data has {data.size} bytes for {n} points of {step} bytes")
    dtype = np.dtype({"names": list(required), "formats": ["<f8"] * len(required),
                      "offsets": [by_name[k].offset for k in required], "itemsize": step})
    rec = np.frombuffer(data, dtype=dtype, count=n)
    return {k: rec[k].copy() for k in required}


def encode_accel_block(stamp: int, t_rel_s: np.ndarray, accel: np.ndarray,
                       channels: Sequence[str] = CHANNELS) -> bytes:
    """``axle_box/accel``: fields t (s from the stamp), then one per channel (m/s²)."""
    cols = {"t": t_rel_s}
    cols.update({c: accel[:, i] for i, c in enumerate(channels)})
    return encode_cloud(stamp, "base_link", cols)


@dataclass
class AccelBlock:
    stamp_ns: int
    frame_id: str
    t_s: np.ndarray          # sample times relative to the stamp
    accel: np.ndarray        # (L, n_channels), m/s²


def decode_accel_block(msg: Any, channels: Sequence[str] = CHANNELS) -> AccelBlock:
    cols = decode_cloud(msg, ["t", *channels])
    return AccelBlock(stamp_ns(msg.header), msg.header.frame_id, cols["t"],
                      np.column_stack([cols[c] for c in channels]))


def encode_profile(stamp: int, x_m: np.ndarray, y_m: np.ndarray, z_m: np.ndarray, sigma_m: np.ndarray,
                   valid: np.ndarray | None = None) -> bytes:
    """``roughness/profile`` and ``ground_truth/profile``: x, y (±half gauge), z, sigma, and on
    the estimate ``valid`` (1.0, or 0.0 while the filter settles after a (re)start; float64
    like the other fields)."""
    cols = {"x": x_m, "y": y_m, "z": z_m, "sigma": sigma_m}
    if valid is not None:
        cols["valid"] = np.asarray(valid, dtype=float)
    return encode_cloud(stamp, "track", cols)


def encode_rails(stamp: int, x_m: np.ndarray, left_m: np.ndarray, right_m: np.ndarray, half_gauge_m: float,
                 left_sigma_m: np.ndarray | None = None, right_sigma_m: np.ndarray | None = None,
                 valid: np.ndarray | None = None) -> bytes:
    """Both rails on one chainage grid as one profile message: the left rail's points at
    y = +half gauge, then the right rail's at −half gauge (σ = 0 where not given: truth;
    ``valid`` per grid point, the same for both rails; no field where not given). The bytes of
    ``encode_profile`` on the two rails' columns joined, the points written in place (the node
    publishes 100 a second: 3 µs against 14 for 10 points)."""
    names = ("x", "y", "z", "sigma") if valid is None else ("x", "y", "z", "sigma", "valid")
    pts = np.zeros((2, x_m.size, len(names)), "<f8")     # the left rail's points, then the right's
    pts[:, :, 0] = x_m
    pts[0, :, 1], pts[1, :, 1] = half_gauge_m, -half_gauge_m
    pts[0, :, 2], pts[1, :, 2] = left_m, right_m
    if left_sigma_m is not None:
        pts[0, :, 3] = left_sigma_m
    if right_sigma_m is not None:
        pts[1, :, 3] = right_sigma_m
    if valid is not None:
        pts[:, :, 4] = np.asarray(valid, dtype=float)
    return _cloud_bytes(stamp, "track", names, pts)


def decode_profile(msg: Any) -> dict[str, np.ndarray]:
    """x, y, z, sigma and valid (bool; all True for a message without the field: older bags, truth)."""
    has_valid = any(f.name == "valid" for f in msg.fields)
    out = decode_cloud(msg, ["x", "y", "z", "sigma"] + (["valid"] if has_valid else []))
    out["valid"] = out["valid"] > 0.5 if has_valid else np.ones(out["x"].size, bool)
    return out


# ------------------------------------------------------------------ Imu
def encode_imu(stamp: int, channel: str, accel_z: float, variance: float = 0.0) -> bytes:
    v3, quat = T("geometry_msgs/msg/Vector3"), T("geometry_msgs/msg/Quaternion")
    not_given = np.zeros(9)
    not_given[0] = -1.0  # REP 145: not provided
    msg = T(IMU)(header=header(stamp, imu_frame(channel)), orientation=quat(x=0.0, y=0.0, z=0.0, w=1.0),
                 orientation_covariance=not_given, angular_velocity=v3(x=0.0, y=0.0, z=0.0),
                 angular_velocity_covariance=not_given.copy(),
                 linear_acceleration=v3(x=0.0, y=0.0, z=float(accel_z)),
                 linear_acceleration_covariance=np.diag([variance] * 3).ravel())
    return serialize(msg)


# ------------------------------------------------------------- Odometry
def encode_odometry(stamp: int, chainage_m: float, speed_mps: float, position_variance_m2: float = 0.0) -> bytes:
    g = "geometry_msgs/msg/"
    cov = np.zeros(36)
    cov[0] = position_variance_m2                      # chainage variance: small at a position fix
    pose = T(g + "PoseWithCovariance")(
        pose=T(g + "Pose")(position=T(g + "Point")(x=float(chainage_m), y=0.0, z=0.0),
                           orientation=T(g + "Quaternion")(x=0.0, y=0.0, z=0.0, w=1.0)), covariance=cov)
    zero = T(g + "Vector3")(x=0.0, y=0.0, z=0.0)
    twist = T(g + "TwistWithCovariance")(
        twist=T(g + "Twist")(linear=T(g + "Vector3")(x=float(speed_mps), y=0.0, z=0.0), angular=zero),
        covariance=cov.copy())
    msg = T(ODOMETRY)(header=header(stamp, "track"), child_frame_id="base_link", pose=pose, twist=twist)
    return serialize(msg)


def decode_odometry_variance_batch(datas: list[bytes | memoryview]) -> np.ndarray:
    """pose.covariance[0] (chainage variance, m²) of many Odometry messages."""
    return np.array([float(deserialize(d, ODOMETRY).pose.covariance[0]) for d in datas])


def decode_odometry(msg: Any) -> tuple[int, float, float]:
    """(stamp ns, chainage of the leading wheelset m, speed m/s)."""
    return stamp_ns(msg.header), float(msg.pose.pose.position.x), float(msg.twist.twist.linear.x)


# ---------------------------------------------------------- Diagnostics
def status(level: str, name: str, message: str, hardware_id: str, values: dict[str, Any]):
    kv = T("diagnostic_msgs/msg/KeyValue")
    return T("diagnostic_msgs/msg/DiagnosticStatus")(
        level=LEVEL[level], name=name, message=message, hardware_id=hardware_id,
        values=[kv(key=str(k), value=_fmt(v)) for k, v in values.items()])


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def encode_diagnostics(stamp: int, statuses: list) -> bytes:
    return serialize(T(DIAGNOSTIC_ARRAY)(header=header(stamp, ""), status=statuses))


# a defect's ± (estimation/uncertainty.py: 2σ of the depth, mm, and of the chainage, m)
DEFECT_BOUNDS = ("depth_pm_mm", "location_pm_m")

# a defect's severity (limits.py: monitor < alert < intervention < immediate) as a diagnostic level
DEFECT_DIAGNOSTIC_LEVEL = {"monitor": "OK", "alert": "WARN", "intervention": "ERROR", "immediate": "ERROR"}


def defect_status(defect: dict, diagnostic_level: str | None = None) -> Any:
    """One DiagnosticStatus for a defect record (interfaces.md keys, plus the severity
    ``level`` by name, ``confidence``, ``alt_kind`` and, when the record has them, the ±
    ``depth_pm_mm`` and ``location_pm_m``); the diagnostic level maps from
    the severity unless given (ground truth: OK, no severity)."""
    msg = (f"{defect['kind']} on the {defect['rail']} rail at {defect['chainage_m']:.2f} m: "
           f"{defect['amplitude_mm']:.2f} mm over {defect['length_m']:.2f} m")
    values = {k: defect[k] for k in ("chainage_m", "rail", "kind", "amplitude_mm", "length_m")}
    values["level"] = defect.get("level", "")
    values["score"] = defect.get("score", 0.0)
    values["confidence"] = defect.get("confidence", 1.0)
    values["alt_kind"] = defect.get("alt_kind", "")
    for k in DEFECT_BOUNDS:                    # ≈ 95 % (estimation/uncertainty.py); the truth has none
        if k in defect:
            values[k] = float(defect[k])
    level = diagnostic_level or DEFECT_DIAGNOSTIC_LEVEL[defect["level"]]
    return status(level, DEFECT_STATUS_NAME, msg, defect["rail"], values)


def encode_defects(stamp: int, defects: list[dict]) -> bytes:
    """``roughness/defects``: one status per defect."""
    return encode_diagnostics(stamp, [defect_status(d) for d in defects])


def level_of(status: Any) -> int:
    """A DiagnosticStatus level as an int: rosbags gives an int, rclpy a one-byte ``bytes``."""
    lvl = status.level
    return lvl[0] if isinstance(lvl, (bytes, bytearray)) else int(lvl)


def decode_defects(msg: Any) -> list[dict]:
    out = []
    for st in msg.status:
        if st.name != DEFECT_STATUS_NAME:
            continue
        v = {kv.key: kv.value for kv in st.values}
        out.append({"chainage_m": float(v["chainage_m"]), "rail": v["rail"], "kind": v["kind"],
                    "amplitude_mm": float(v["amplitude_mm"]), "length_m": float(v["length_m"]),
                    "score": float(v.get("score", 0.0)), "level": v.get("level", ""),
                    "confidence": float(v.get("confidence", 1.0)), "alt_kind": v.get("alt_kind", ""),
                    **{k: float(v[k]) for k in DEFECT_BOUNDS if k in v}})
    return out


def msg_class(msgtype: str):
    """The generated (rclpy) message class of 'pkg/msg/Name'; needs the ROS message packages."""
    import importlib
    pkg, _, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)
