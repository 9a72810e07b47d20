"""``recorder_node``: chosen topics to a rosbag2 MCAP bag, raw CDR (no deserialisation), through rosbags.

Types are found on the graph (as ``ros2 bag record`` does): every
``discovery_period_s`` the node looks for the listed topics and subscribes
to each once its type is known, transient local where every publisher
offers it (latched ground truth). Messages are written with their receive
time as log time. The bag grows in a hidden ``.NAME.*.partial`` folder and
is renamed into place on a clean shutdown (Ctrl-C, SIGTERM); the open chunk
is closed every ``flush_period_s``, so after a SIGKILL everything up to the
last flush can be recovered with ``train-track-monitor recover NAME``.

A write that fails (a full disk, a lost device) stops the recording cleanly:
ERROR on /diagnostics with the one-line reason, no traceback, and what was
flushed before stays in the ``.partial`` folder for ``recover``.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy

from ..io import messages as m
from ..io.bags import BagWriter, qos
from .common import Diagnostics, declare, qos_profile, run
from .params import RECORDER
from .usage import usage


class RecorderNode(Node):
    def __init__(self, **kwargs):
        super().__init__("recorder_node", **kwargs)
        self.p = declare(self, RECORDER)
        path = Path(self.p["bag"] or time.strftime("ttm_%Y%m%d-%H%M%S"))
        self.bag = BagWriter(path)                       # BagError (a ValueError) if it exists
        self.path = path
        self.count: dict[str, int] = {}
        self._subs = {}
        self._wanted = {self.resolve_topic_name(t): t for t in self.p["topics"]}
        self._closed = False
        self.failed = ""                                  # why the recording stopped, if it did
        self.create_timer(self.p["discovery_period_s"], self._discover)
        self.create_timer(self.p["flush_period_s"], self._flush)
        Diagnostics(self, self._statuses)
        self.get_logger().info(f"recording {len(self._wanted)} topics to {path} "
                               f"(growing in {self.bag.partial_path.parent})")
        self._discover()

    def _discover(self) -> None:
        if self.failed:
            return
        for full, types in self.get_topic_names_and_types():
            name = self._wanted.get(full)
            if name is None or name in self._subs or not types:
                continue
            msgtype = types[0]
            pubs = self.get_publishers_info_by_topic(full)
            latched = bool(pubs) and all(p.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in pubs)
            self.bag.add_topic(name, msgtype, qos(depth=self.p["qos_depth"], transient_local=latched))
            self.count[name] = 0
            self._subs[name] = self.create_subscription(
                m.msg_class(msgtype), name, lambda data, n=name: self._write(n, data),
                qos_profile(1 if latched else self.p["qos_depth"], transient_local=latched), raw=True)
            self.get_logger().info(f"recording {name} ({msgtype}{', latched' if latched else ''})")

    def _statuses(self) -> list:
        missing = [name for name in self._wanted.values() if name not in self._subs]
        values = {"bag": str(self.path), "partial": str(self.bag.partial_path),
                  "messages": sum(self.count.values()), **{f"messages {t}": n for t, n in self.count.items()},
                  "topics_not_seen": ",".join(missing)}
        level = "WARN" if missing else "OK"
        msg = f"recording {len(self._subs)} of {len(self._wanted)} topics" + (
            f"; not on the graph yet: {', '.join(missing)}" if missing else "")
        if self.failed:
            level, msg = "ERROR", f"recording stopped: {self.failed}"
            values["stopped"] = self.failed
        return [m.status(level, "train_track_monitor/recorder", msg, str(self.path), values)]

    def _write(self, topic: str, data: bytes) -> None:
        if self._closed or self.failed:
            return
        try:
            self.bag.write(topic, time.time_ns(), data)
        except OSError as exc:
            self._fail(exc)
            return
        self.count[topic] += 1

    def _flush(self) -> None:
        if self._closed or self.failed:
            return
        try:
            self.bag.flush()
        except OSError as exc:
            self._fail(exc)

    def _fail(self, exc: OSError) -> None:
        """Stop recording: keep what was flushed (the partial folder), report why."""
        self.failed = (f"cannot write {self.bag.partial_path}: {exc.strerror or exc}; what was flushed is kept: "
                       f"train-track-monitor recover {self.path}")
        self.bag.abandon()
        self.get_logger().error(self.failed)

    def close(self) -> None:
        """Finish the bag (metadata, summary) and move it into place."""
        if self._closed:
            return
        self._closed = True
        if not self.failed:
            try:
                self.bag.close()
            except OSError as exc:     # the partial folder was removed, or its disk filled or went away
                self.exit_code = 1
                kept = self.bag.partial_path.is_dir()
                self.bag.abandon() if kept else self.bag.abort()
                tail = (f"what was flushed is kept: train-track-monitor recover {self.path}" if kept else
                        "the recording is lost")
                print(f"[recorder_node] error: cannot finish {self.path}: {exc.strerror or exc} "
                      f"({getattr(exc, 'filename', None) or self.bag.partial_path}); {tail}", file=sys.stderr)
                return
        if self.failed:                # a write failed while recording: reported then, the flushed data kept
            self.exit_code = 1
            print(f"[recorder_node] error: {self.failed}", file=sys.stderr)
            return
        msg = f"wrote {self.path}: " + ", ".join(f"{t} {n}" for t, n in self.count.items())
        if self.context.ok():
            self.get_logger().info(msg)
        else:                      # after Ctrl-C the context is gone: /rosout cannot take it
            print(f"[recorder_node] {msg}", file=sys.stderr)


def main(args: list[str] | None = None) -> int:
    """``recorder_node``; ``--help`` lists the parameters."""
    return run(RecorderNode, args, lambda: usage("recorder_node", RECORDER, __doc__, "recorder.yaml",
                                                 "recorder_node"))


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
