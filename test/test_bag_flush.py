"""BagWriter.flush puts every message written so far on disk, with the writer still open.

The writer reaches into the bag library to close its open chunk; if that ever
stops working, flushing (and so recovery after a SIGKILL) would silently
write nothing. This test reads the growing file itself.
"""
from __future__ import annotations

import pytest

from train_track_monitor.io import messages as m
from train_track_monitor.io.bags import BagWriter


def _messages_on_disk(path) -> int:
    from mcap.exceptions import McapError
    from mcap.records import Message
    from mcap.stream_reader import StreamReader
    n = 0
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f, skip_magic=False).records:
                n += isinstance(rec, Message)
        except (McapError, EOFError, ValueError):   # the file has no end yet
            pass
    return n


@pytest.mark.parametrize("count", [1, 25])
def test_flush_writes_the_open_chunk(tmp_path, count):
    bw = BagWriter(tmp_path / "bag")
    bw.add_topic(m.ODOM_TOPIC, m.ODOMETRY)
    for k in range(count):
        bw.write(m.ODOM_TOPIC, 1_000 + k, m.encode_odometry(1_000 + k, float(k), 40.0))
    files = sorted(bw.partial_path.glob("*.mcap"))
    assert files, "the partial bag has no MCAP file"
    assert _messages_on_disk(files[0]) == 0          # still in the open chunk
    bw.flush()
    assert _messages_on_disk(files[0]) == count
    bw.abort()
