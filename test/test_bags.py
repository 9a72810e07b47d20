"""Bags written by `simulate`: read back by the project, by rosbags and by the
official mcap + mcap-ros2-support decoder, for both input forms."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from train_track_monitor.io import cdr, messages as m
from train_track_monitor.cli import main
from train_track_monitor.pipeline.recording import load_recording

FS = 1000.0
DURATION = 2.0


@pytest.fixture(scope="module", params=["block", "imu"])
def bag(request, tmp_path_factory):
    out = tmp_path_factory.mktemp("bags") / f"run_{request.param}"
    assert main(["simulate", "--out", str(out), "--duration", str(DURATION), "--seed", "4", "--input",
                 request.param, "--noise-rel", "0.01", "--defect", "weld:left:40:0.5:1.0"]) == 0
    return request.param, out


def test_project_reader(bag):
    form, path = bag
    rec = load_recording(path)
    assert rec.input_form == form
    n = int(DURATION * FS)
    assert rec.accel.shape == (n, 8) and np.isfinite(rec.accel).all()
    np.testing.assert_array_equal(np.diff(rec.stamps_ns), 1_000_000)
    assert rec.fs_Hz == pytest.approx(FS)
    # odometry: 100 Hz, chainage is the integral of speed
    assert rec.odom_stamps_ns.size == n // 10
    dt = np.diff(rec.odom_stamps_ns) * 1e-9
    integ = rec.odom_chainage_m[0] + np.concatenate([[0], np.cumsum(rec.odom_speed_mps[:-1] * dt)])
    np.testing.assert_allclose(rec.odom_chainage_m, integ, atol=1e-9)
    assert rec.has_truth and rec.truth_x_m[0] <= 0.0 + 1e-9
    assert rec.truth_defects == [{"chainage_m": 40.0, "rail": "left", "kind": "weld", "amplitude_mm": 0.5,
                                  "length_m": 1.0, "score": 1.0, "level": "",
                                  "confidence": 1.0, "alt_kind": ""}]


def _rosbags_messages(path: Path):
    from rosbags.highlevel import AnyReader
    out = {}
    with AnyReader([path]) as reader:
        for conn, ts, raw in reader.messages():
            out.setdefault(conn.topic, []).append((ts, reader.deserialize(raw, conn.msgtype)))
        qos = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
    return out, qos


def _mcap_messages(path: Path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    out = {}
    (f,) = path.glob("*.mcap")
    with open(f, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            out.setdefault(channel.topic, []).append((message.log_time, decoded))
    return out


def _accel_from(msgs_by_topic, form):
    if form == "block":
        t, a = [], []
        for _, msg in msgs_by_topic[m.ACCEL_TOPIC]:
            blk = m.decode_accel_block(msg)
            t.append(blk.stamp_ns + np.round(blk.t_s * 1e9).astype(np.int64))
            a.append(blk.accel)
        return np.concatenate(t), np.vstack(a)
    cols = []
    for c in m.CHANNELS:
        msgs = msgs_by_topic[m.imu_topic(c)]
        assert all(x.header.frame_id == m.imu_frame(c) for _, x in msgs)
        assert all(x.orientation_covariance[0] == -1 for _, x in msgs)
        cols.append(([m.stamp_ns(x.header) for _, x in msgs], [x.linear_acceleration.z for _, x in msgs]))
    for s, _ in cols[1:]:
        assert s == cols[0][0]  # the eight samples of one instant carry the same stamp
    return np.array(cols[0][0]), np.column_stack([z for _, z in cols])


def test_rosbags_reads_the_same(bag):
    form, path = bag
    rec = load_recording(path)
    msgs, qos = _rosbags_messages(path)
    st, acc = _accel_from(msgs, form)
    np.testing.assert_array_equal(st, rec.stamps_ns)
    np.testing.assert_array_equal(acc, rec.accel)
    assert qos[m.TRUTH_DEFECTS_TOPIC][0].durability.name == "TRANSIENT_LOCAL"
    assert qos["odom"][0].reliability.name == "RELIABLE"
    assert len(msgs["odom"]) == rec.odom_stamps_ns.size


def test_official_mcap_decoder_reads_the_same(bag):
    form, path = bag
    rec = load_recording(path)
    msgs = _mcap_messages(path)
    st, acc = _accel_from(msgs, form)
    np.testing.assert_array_equal(st, rec.stamps_ns)
    np.testing.assert_array_equal(acc, rec.accel)
    od = msgs["odom"]
    np.testing.assert_array_equal([o.pose.pose.position.x for _, o in od], rec.odom_chainage_m)
    assert all(o.header.frame_id == "track" and o.child_frame_id == "base_link" for _, o in od)
    truth = msgs[m.TRUTH_PROFILE_TOPIC]
    assert sum(t.width for _, t in truth) == 2 * rec.truth_x_m.size


def test_metadata_complete(bag):
    from train_track_monitor.io.yamlio import load_yaml
    form, path = bag
    info = load_yaml((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["storage_identifier"] == "mcap" and info["version"] == 9
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]}
    n = int(DURATION * FS)
    if form == "block":
        assert counts[m.ACCEL_TOPIC] == n // 50
    else:
        assert all(counts[m.imu_topic(c)] == n for c in m.CHANNELS)
    assert info["message_count"] == sum(counts.values())
    assert "train_track_monitor/simulation" in info["custom_data"]


def test_same_seed_same_bag(tmp_path):
    a, b = tmp_path / "a" / "run", tmp_path / "b" / "run"
    for p in (a, b):
        p.parent.mkdir()
        assert main(["simulate", "--out", str(p), "--duration", "1", "--seed", "9"]) == 0
    assert (a / "run.mcap").read_bytes() == (b / "run.mcap").read_bytes()


def test_zstd_chunks(bag):
    from mcap.reader import make_reader
    _, path = bag
    (f,) = path.glob("*.mcap")
    with open(f, "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary.chunk_indexes and all(c.compression == "zstd" for c in summary.chunk_indexes)


def test_truncated_bag_reads_what_is_complete(tmp_path):
    path = tmp_path / "long"
    assert main(["simulate", "--out", str(path), "--duration", "8"]) == 0
    cut = tmp_path / "cut"
    cut.mkdir()
    (f,) = path.glob("*.mcap")
    data = f.read_bytes()
    (cut / f.name).write_bytes(data[: len(data) // 2])
    (cut / "metadata.yaml").write_bytes((path / "metadata.yaml").read_bytes())
    rec = load_recording(cut)
    assert rec.truncated and any("truncated" in n for n in rec.notes)
    full = load_recording(path)
    assert 0.3 * full.stamps_ns.size < rec.stamps_ns.size < 0.7 * full.stamps_ns.size
    # truth was written as the train reached it: the cut keeps it up to the data
    reached = np.interp(rec.stamps_ns[-1], rec.odom_stamps_ns, rec.odom_chainage_m)
    assert rec.has_truth and reached - 20.0 <= rec.truth_x_m[-1] <= reached + 2 * 20.0  # blocks of 20 m
    np.testing.assert_array_equal(rec.accel, full.accel[: rec.stamps_ns.size])


def test_imu_batch_decoding_equals_the_deserialiser():
    datas = [m.encode_imu(1_700_000_000_123_456_789 + k * 1_000_000, c, 0.1 * k + j + 0.5, 0.01)
             for k in range(20) for j, c in enumerate(m.CHANNELS)]
    datas.append(m.encode_imu(5, "w1_left", 1.25).replace(b"axle_box_1_left", b"axle_box_1_lefT"))
    st, az, frames = cdr.decode_imu_batch(datas)
    for d, s, a, f in zip(datas, st, az, frames):
        ref = m.deserialize(d, m.IMU)
        assert (s, a, f) == (m.stamp_ns(ref.header), ref.linear_acceleration.z, ref.header.frame_id)


def test_odometry_batch_decoding_equals_the_deserialiser():
    datas = [m.encode_odometry(1_700_000_000_123_456_789 + k * 10_000_000, 100.0 + 0.4 * k, 41.0 + 0.01 * k)
             for k in range(30)]
    other = m.deserialize(datas[0], m.ODOMETRY)
    other.header.frame_id = "map"                       # other string lengths: the deserialiser path
    other.child_frame_id = "base_footprint"
    datas.append(m.serialize(other))
    st, s, v = cdr.decode_odometry_batch(datas)
    for d, a, b, c in zip(datas, st, s, v):
        assert (a, b, c) == m.decode_odometry(m.deserialize(d, m.ODOMETRY))


def test_accel_block_batch_decoding_equals_the_deserialiser():
    rng = np.random.default_rng(3)
    datas = [m.encode_accel_block(1_700_000_000_000_000_000 + k * 50_000_000, np.arange(50) * 1e-3,
                                  rng.normal(size=(50, 8))) for k in range(6)]
    datas.append(m.encode_accel_block(5, np.arange(7) * 1e-3, rng.normal(size=(7, 8))))     # a short last block
    cols = {"t": np.arange(50) * 1e-3, **{c: rng.normal(size=50) for c in reversed(m.CHANNELS)}}
    datas.append(m.encode_cloud(9, "base_link", cols))                                         # fields reordered
    for got, d in zip(cdr.decode_accel_blocks(datas), datas):
        ref = m.decode_accel_block(m.deserialize(d, m.POINTCLOUD2))
        assert got.stamp_ns == ref.stamp_ns and got.frame_id == ref.frame_id
        assert np.array_equal(got.t_s, ref.t_s) and np.array_equal(got.accel, ref.accel)


def test_imu_fixed_layout_reader():
    lay = cdr.ImuLayout(m.imu_frame("w3_right"))
    d = m.encode_imu(1_700_000_000_987_654_321, "w3_right", -3.25, 0.01)
    assert lay.read(d) == (1_700_000_000_987_654_321, -3.25)
    assert lay.read(m.encode_imu(5, "w3_left", 1.0)) is None          # another frame: not this layout


def test_padded_accel_blocks_take_the_batch_path_and_equal_the_deserialiser():
    """The middleware may end a message with 0-3 bytes of padding: the batch reader finds the
    data as the node's ``AccelBlockLayout`` does (``AccelLayout``, one rule), not one by one."""
    rng = np.random.default_rng(5)
    for pad in range(4):
        datas = [m.encode_accel_block(1_700_000_000_000_000_000 + k * 50_000_000, np.arange(50) * 1e-3,
                                      rng.normal(size=(50, 8))) + b"\0" * pad for k in range(5)]
        groups = cdr.decode_accel_batch(datas)
        assert len(groups) == 1 and groups[0].index.tolist() == list(range(5))     # one strided read
        lay = cdr.AccelBlockLayout()
        lay.learn(datas[0], m.deserialize(datas[0], m.POINTCLOUD2))
        for k, d in enumerate(datas):
            ref = m.decode_accel_block(m.deserialize(d, m.POINTCLOUD2))
            node = lay.read(d)
            assert groups[0].stamp_ns[k] == ref.stamp_ns == node.stamp_ns
            assert np.array_equal(groups[0].t_s[k], ref.t_s) and np.array_equal(groups[0].accel[k], ref.accel)
            assert np.array_equal(node.t_s, ref.t_s) and np.array_equal(node.accel, ref.accel)


def test_accel_blocks_of_another_dtype_are_refused_by_both_readers():
    cols = {"t": np.arange(4) * 1e-3, **{c: np.zeros(4) for c in m.CHANNELS}}
    msg = m.deserialize(m.encode_cloud(1, "base_link", cols), m.POINTCLOUD2)
    msg.fields[3].datatype = 7                                      # float32: not interfaces.md
    data = m.serialize(msg)
    assert cdr.AccelLayout.of(data, msg) is None
    with pytest.raises(m.MessageError):
        cdr.decode_accel_batch([data, data])


def test_one_odometry_layout_for_the_node_and_the_bag_reader():
    datas = [m.encode_odometry(1_700_000_000_000_000_000 + k * 10_000_000, 100.0 + k, 40.0 - k, 0.01 * k)
             for k in range(4)]
    st, s, v, var = cdr.decode_odometry_batch(datas, variance=True)
    for k, d in enumerate(datas):
        assert cdr.read_odometry(d) == (st[k], s[k], v[k], var[k])


def test_the_small_type_store_is_rosbags_jazzy_for_our_messages():
    """``rostypes`` (no import of every distribution's store) holds rosbags' Jazzy definitions:
    the same CDR bytes and the same message definitions (and hashes) in a bag."""
    from train_track_monitor.io import rostypes
    full = rostypes.from_rosbags()
    assert set(rostypes.FIELDDEFS) == set(full)
    for name, (consts, fields) in full.items():
        assert list(rostypes.FIELDDEFS[name][0]) == list(consts) and list(rostypes.FIELDDEFS[name][1]) == list(fields)
    small, jazzy = m.typestore(), m.jazzy_typestore()
    for name in rostypes.ROOTS:
        assert small.generate_msgdef(name) == jazzy.generate_msgdef(name)
        assert small.hash_rihs01(name) == jazzy.hash_rihs01(name)
    d = m.encode_odometry(1_700_000_000_000_000_001, 12.5, 40.0, 0.25)
    assert bytes(jazzy.serialize_cdr(jazzy.deserialize_cdr(d, m.ODOMETRY), m.ODOMETRY)) == d
    assert m.typestore_for("std_msgs/msg/String") is jazzy and m.typestore_for(m.IMU) is small


def test_columnar_chunk_reading_gives_rosbags_messages(bag):
    """``read_bag`` (chunks read as runs of equal records, ``mcap_scan.Records``) gives every
    message rosbags' own reader gives, in file order, byte for byte."""
    from rosbags.rosbag2 import Reader
    from train_track_monitor.io.bags import read_bag
    _, path = bag
    with Reader(path) as reader:
        ref = [(c.topic, t, bytes(d)) for c, t, d in reader.messages()]
    got = [(r.topic, r.log_time_ns, r.data) for r in read_bag(path).messages]
    assert sorted(got, key=lambda x: x[1]) == sorted(ref, key=lambda x: x[1]) and len(got) == len(ref)
    for topic in {t for t, _, _ in ref}:                      # each topic in its file order
        assert [g for g in got if g[0] == topic] == [r for r in ref if r[0] == topic]


def test_odd_imu_messages_stream_as_the_whole_reading(tmp_path):
    """Imu messages of other lengths (another frame id), big-endian ones and a repeated stamp
    amid runs of plain ones: the streamed reading (all channels decoded at once, in batches
    that cut the runs) gives the whole reading's samples, NaN where a channel lacks an instant."""
    from train_track_monitor.io.bags import BagWriter
    from train_track_monitor.pipeline.recording import BagStream, run_topics
    rng = np.random.default_rng(7)
    t0, n = 1_700_000_000_000_000_000, 400
    with BagWriter(tmp_path / "imu") as bw:
        for topic, msgtype, q in run_topics("imu")[:-2]:
            bw.add_topic(topic, msgtype, q)
        for k in range(n):
            st = t0 + k * 1_000_000
            if k % 10 == 0:
                bw.write(m.ODOM_TOPIC, st, m.encode_odometry(st, 0.04 * k, 40.0))
            for j, c in enumerate(m.CHANNELS):
                if (k, j) == (50, 3):
                    continue                                  # a hole
                d = m.encode_imu(st, c, float(rng.normal()), 0.01)
                if j == 2 and 100 <= k < 130:                 # another frame id: another length
                    msg = m.deserialize(d, m.IMU)
                    msg.header.frame_id = "imu_w2l_mount_b"
                    d = m.serialize(msg)
                elif j == 5 and k % 37 == 0:                  # big-endian CDR
                    msg = m.deserialize(d, m.IMU)
                    d = bytes(m.typestore().serialize_cdr(msg, m.IMU, little_endian=False))
                bw.write(m.imu_topic(c), st, d)
                if (k, j) == (200, 6):                        # the same stamp again: its later value counts
                    bw.write(m.imu_topic(c), st, m.encode_imu(st, c, 99.0, 0.01))
    whole = load_recording(tmp_path / "imu")
    bs = BagStream(tmp_path / "imu", batch_bytes=60_000)
    parts = list(bs.batches())
    assert not bs.inexact and len(parts) > 3
    st = np.concatenate([p.stamps_ns for p in parts])
    acc = np.concatenate([p.accel for p in parts])
    np.testing.assert_array_equal(st, whole.stamps_ns)
    np.testing.assert_array_equal(acc, whole.accel)
    assert np.isnan(acc[50, 3]) and acc[200, 6] == 99.0 and bs.imu_holes == 1


def test_profile_batch_decoding_equals_the_deserialiser():
    """Profile messages (with and without ``valid``, blocks of other lengths) decoded together:
    each message's points as ``decode_profile`` gives them, joined in message order."""
    rng = np.random.default_rng(2)
    datas = []
    for k in range(7):
        n = 30 if k != 4 else 11
        x = 20.0 + 0.04 * (np.arange(n) + 30 * k)
        valid = rng.random(n) > 0.2 if k % 3 else None
        datas.append(m.encode_rails(1_700_000_000_000_000_000 + k, x, rng.normal(size=n), rng.normal(size=n), 0.75,
                                    np.abs(rng.normal(size=n)), np.abs(rng.normal(size=n)), valid))
    got = cdr.decode_profile_batch(datas)
    refs = [m.decode_profile(m.deserialize(d, m.POINTCLOUD2)) for d in datas]
    for key in ("x", "y", "z", "sigma", "valid"):
        np.testing.assert_array_equal(got[key], np.concatenate([r[key] for r in refs]))
        assert got[key].dtype == refs[0][key].dtype


@pytest.mark.parametrize("frame_id", ["", "track", "base_link", "abcdefg"])
def test_cloud_bytes_are_the_type_stores(frame_id):
    """``encode_cloud`` lays a PointCloud2 out from a cached prefix: byte for byte what the
    rosbags type store serialises for the same message, at any frame id, fields and size."""
    rng = np.random.default_rng(0)
    pf = m.T("sensor_msgs/msg/PointField")
    for names in (("x",), ("x", "y", "z", "sigma", "valid"), ("t", *m.CHANNELS), ("ab", "c")):
        for n in (0, 1, 3, 50):
            cols = {k: rng.normal(size=n) for k in names}
            arr = np.column_stack([cols[k] for k in names]).astype("<f8")
            for stamp in (0, 1_700_000_000_123_456_789, -3):
                msg = m.T(m.POINTCLOUD2)(
                    header=m.header(stamp, frame_id), height=1, width=n, is_bigendian=False,
                    fields=[pf(name=k, offset=8 * i, datatype=m.FLOAT64, count=1) for i, k in enumerate(names)],
                    point_step=8 * len(names), row_step=8 * len(names) * n,
                    data=np.frombuffer(arr.tobytes(), np.uint8), is_dense=True)
                assert m.encode_cloud(stamp, frame_id, cols) == m.serialize(msg)


def test_crc32_is_zlibs():
    """The CRC the bags are written and checked with (ISA-L's where installed) is zlib's CRC-32,
    on bytes, a running value and the buffers the writer and reader hand it."""
    import io as _io
    import zlib

    from train_track_monitor.io import mcap_scan
    data = np.random.default_rng(3).integers(0, 256, 300_001, dtype=np.uint8).tobytes()
    assert mcap_scan.crc32(data) == zlib.crc32(data)
    assert mcap_scan.crc32(data[1000:], mcap_scan.crc32(data[:1000])) == zlib.crc32(data)
    assert mcap_scan.crc32(_io.BytesIO(data).getbuffer()) == zlib.crc32(data) and mcap_scan.crc32(b"") == 0
