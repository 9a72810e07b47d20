"""Runs as editable message items, for fault injection (node tests and the command matrix)."""
from __future__ import annotations

from pathlib import Path

from train_track_monitor.io import messages as m
from train_track_monitor.io.bags import BagWriter
from train_track_monitor.pipeline.recording import DEFAULT_START_NS, run_messages, run_topics


def items(run, start_ns: int = DEFAULT_START_NS, truth: bool = False) -> list[list]:
    """The run as items: ["odom", stamp, s, v], ["accel", stamp, t_rel, accel] (and, with
    ``truth``, ["raw", stamp, topic, data] for the ground-truth topics)."""
    out = []
    for _, msgs in run_messages(run, "block", 50, start_ns):
        for topic, st, data in msgs:
            if topic == m.ODOM_TOPIC:
                out.append(["odom", *m.decode_odometry(m.deserialize(data, m.ODOMETRY))])
            elif topic == m.ACCEL_TOPIC:
                b = m.decode_accel_block(m.deserialize(data, m.POINTCLOUD2))
                out.append(["accel", b.stamp_ns, b.t_s, b.accel])
            elif truth:
                out.append(["raw", st, topic, data])
    return out


def encode(item) -> tuple[str, str, bytes]:
    """(topic, type, CDR bytes) of an item."""
    if item[0] == "odom":
        return m.ODOM_TOPIC, m.ODOMETRY, m.encode_odometry(int(item[1]), item[2], item[3])
    if item[0] == "accel":
        return m.ACCEL_TOPIC, m.POINTCLOUD2, m.encode_accel_block(int(item[1]), item[2], item[3])
    return item[2], dict((t, ty) for t, ty, _ in run_topics("block"))[item[2]], item[3]


def index_of_block(its: list[list], k: int) -> int:
    """The position of the k-th accel block among the items."""
    return [i for i, it in enumerate(its) if it[0] == "accel"][k]


def write_bag(its: list[list], path: Path) -> Path:
    """The items as a bag, in item order (log time: a counter, so any stamps go in as they are)."""
    with BagWriter(path) as bw:
        for topic, ty, q in run_topics("block"):
            bw.add_topic(topic, ty, q)
        for k, it in enumerate(its):
            topic, _, data = encode(it)
            bw.write(topic, DEFAULT_START_NS + k, data)
    return path
