"""Damaged bags (issue 11): CRCs written and checked, a damaged chunk skipped and named, the rest read."""
from __future__ import annotations

import json
import shutil
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest

from train_track_monitor.cli import main
from train_track_monitor.io import messages as m
from train_track_monitor.io.bags import read_bag
from train_track_monitor.pipeline.recording import load_recording


def _chunks(path: Path):
    from mcap.reader import make_reader
    (f,) = path.glob("*.mcap")
    with open(f, "rb") as fh:
        summary = make_reader(fh).get_summary()
    return f, sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset), summary


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    root = tmp_path_factory.mktemp("damage")
    path = root / "run"
    assert main(["simulate", "--out", str(path), "--scenario", "S5", "--duration", "20", "--seed", "2"]) == 0
    assert main(["estimate", str(path), "--out", str(root / "clean")]) == 0
    return path, root


def _damaged_copy(src: Path, dst: Path, edit) -> Path:
    shutil.copytree(src, dst)
    (f,) = dst.glob("*.mcap")
    buf = bytearray(f.read_bytes())
    edit(buf)
    f.write_bytes(bytes(buf))
    return dst


def _flip(buf: bytearray, at: int, n: int = 4) -> None:
    for k in range(n):
        buf[at + k] ^= 0x5A


def _rows(folder: Path) -> int:
    return len((folder / "profile.csv").read_text().splitlines()) - 1


def test_every_chunk_and_the_summary_carry_crcs(bag):
    from mcap.stream_reader import StreamReader
    path, _ = bag
    f, chunks, summary = _chunks(path)
    buf = f.read_bytes()
    for c in chunks:
        assert struct.unpack_from("<I", buf, c.chunk_start_offset + 33)[0] != 0
    # the official reader checks chunk and data-section CRCs
    assert sum(1 for _ in StreamReader(open(f, "rb"), validate_crcs=True).records) > len(chunks)
    footer = len(buf) - 8 - 29
    start, _, crc = struct.unpack_from("<QQI", buf, footer + 9)
    assert crc == zlib.crc32(buf[start:footer + 25]) != 0


@pytest.mark.parametrize("where", ["payload", "length"])
def test_estimate_skips_a_damaged_chunk_and_names_its_seconds(bag, where, capsys):
    path, root = bag
    f, chunks, summary = _chunks(path)
    c = chunks[len(chunks) // 2]
    at = c.chunk_start_offset + (c.chunk_length // 2 if where == "payload" else 3)
    dmg = _damaged_copy(path, root / f"dmg_{where}", lambda b: _flip(b, at))
    capsys.readouterr()
    assert main(["estimate", str(dmg), "--out", str(root / f"est_{where}")]) == 0
    out = capsys.readouterr().out
    t0 = summary.statistics.message_start_time
    lo, hi = (c.message_start_time - t0) * 1e-9, (c.message_end_time - t0) * 1e-9
    summary = json.loads((root / f"est_{where}" / "summary.json").read_text())
    notes = summary["notes"]
    assert summary["damaged"]
    damage = [n for n in notes if n.startswith("bag damaged")]
    assert len(damage) == 1 and f"{lo:.2f}-{hi:.2f} s lost" in damage[0] and "bag damaged" in out
    assert _rows(root / f"est_{where}") >= 0.8 * _rows(root / "clean")


def test_recover_writes_a_bag_without_the_damaged_chunk(bag):
    from mcap.stream_reader import StreamReader
    path, root = bag
    f, chunks, _ = _chunks(path)
    c = chunks[len(chunks) // 3]
    dmg = _damaged_copy(path, root / "dmg_recover", lambda b: _flip(b, c.chunk_start_offset + c.chunk_length // 2))
    assert main(["recover", str(dmg), "--out", str(root / "recovered")]) == 0
    good, full = read_bag(root / "recovered"), read_bag(path)
    assert not good.damage and not good.truncated
    lost = len(full.messages) - len(good.messages)
    assert 0 < lost < 0.1 * len(full.messages)
    gone = {(r.topic, r.log_time_ns) for r in full.messages} - {(r.topic, r.log_time_ns) for r in good.messages}
    assert len(gone) == lost and all(c.message_start_time <= t <= c.message_end_time for _, t in gone)
    (rf,) = (root / "recovered").glob("*.mcap")
    assert sum(1 for _ in StreamReader(open(rf, "rb"), validate_crcs=True).records) > 0


def test_a_cut_and_damaged_bag_reads_both_ways(bag):
    """Without a summary (cut), the chunk after a destroyed record is found by its shape."""
    path, root = bag
    f, chunks, _ = _chunks(path)
    c = chunks[len(chunks) // 4]

    def edit(b):
        _flip(b, c.chunk_start_offset + 3)                 # the chunk's length: framing lost
        del b[int(len(b) * 0.8):]
    raw = read_bag(_damaged_copy(path, root / "dmg_cut", edit))
    assert raw.truncated and len(raw.damage) == 1
    full = read_bag(path)
    assert 0.6 * len(full.messages) < len(raw.messages) < 0.8 * len(full.messages)


def _rosbags_only(src: Path, dst: Path) -> Path:
    """The same messages written by rosbags alone: no CRCs anywhere."""
    from rosbags.rosbag2 import Writer
    from rosbags.rosbag2.enums import CompressionFormat, CompressionMode, StoragePlugin
    from train_track_monitor.io.bags import qos
    raw = read_bag(src)
    w = Writer(dst, version=9, storage_plugin=StoragePlugin.MCAP)
    w.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    w.open()
    conns = {t: w.add_connection(t, ty, typestore=m.typestore(), offered_qos_profiles=[qos()])
             for t, ty in raw.topics.items()}
    for r in raw.messages:
        w.write(conns[r.topic], r.log_time_ns, r.data)
    w.close()
    return dst


def test_bags_without_crcs_still_read_and_damage_is_not_blamed_on_the_data(bag, capsys):
    path, root = bag
    plain = _rosbags_only(path, root / "plain")
    f, chunks, _ = _chunks(plain)
    buf = f.read_bytes()
    assert all(struct.unpack_from("<I", buf, c.chunk_start_offset + 33)[0] == 0 for c in chunks)
    rec, full = load_recording(plain), load_recording(path)
    np.testing.assert_array_equal(rec.accel, full.accel)
    c = chunks[len(chunks) // 2]
    # without a CRC most flipped bytes in a zstd payload decode to slightly wrong values (not detectable);
    # whatever they decode to, estimate goes on and blames no data fault on them
    for k, frac in enumerate((0.3, 0.5, 0.7, 0.97)):
        at = c.chunk_start_offset + int(c.chunk_length * frac)
        dmg = _damaged_copy(plain, root / f"plain_dmg{k}", lambda b: _flip(b, at, 2))
        capsys.readouterr()
        assert main(["estimate", str(dmg), "--out", str(root / f"plain_est{k}")]) == 0
        io = capsys.readouterr()
        assert "not increasing" not in io.out + io.err
    # a damaged zstd frame header is detectable: named as damage, the rest estimated
    payload = c.chunk_start_offset + 9 + 28 + 4 + len("zstd") + 8
    dmg = _damaged_copy(plain, root / "plain_dmg_frame", lambda b: _flip(b, payload))
    capsys.readouterr()
    assert main(["estimate", str(dmg), "--out", str(root / "plain_est_frame")]) == 0
    assert "bag damaged" in capsys.readouterr().out
    assert _rows(root / "plain_est_frame") >= 0.6 * _rows(root / "clean")    # rosbags' chunks: 1 MiB, ~6 s


def test_an_unreadable_metadata_file_is_noted_and_the_mcap_read(bag, capsys):
    path, root = bag
    broken = root / "bad_meta"
    shutil.copytree(path, broken)
    (broken / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed\n")
    capsys.readouterr()
    assert main(["estimate", str(broken), "--out", str(root / "bad_meta_est")]) == 0
    assert "metadata.yaml is unreadable" in capsys.readouterr().out
    assert main(["recover", str(broken), "--out", str(root / "bad_meta_rec")]) == 0


def test_an_undecodable_odometry_message_is_dropped_with_its_variance():
    """The whole-bag reader decodes the odometry once: a damaged message goes, and the chainage
    variance keeps one value per kept message (it was decoded a second time, without the fallback)."""
    from types import SimpleNamespace

    from train_track_monitor.pipeline.recording import _odometry
    msgs = [m.encode_odometry(10**9 + i * 10**7, 100.0 + 0.4 * i, 40.0, 0.01 * i) for i in range(5)]
    msgs[2] = b"\x00\x01\x00\x00damaged"
    notes: list[str] = []
    st, s, v, var = _odometry(SimpleNamespace(of=lambda topic: [SimpleNamespace(data=d) for d in msgs], path="x"),
                              notes)
    assert st.size == s.size == v.size == var.size == 4
    assert np.allclose(var, [0.0, 0.01, 0.03, 0.04]) and np.allclose(s, [100.0, 100.4, 101.2, 101.6])
    assert notes == [f"1 of 5 {m.ODOM_TOPIC} messages undecodable (damaged?): dropped"]


def _message_records(cids, logs, size=40):
    return b"".join(struct.pack("<BQHIQQ", 0x05, 22 + size, c, k, t, t) + bytes([k % 256]) * size
                    for k, (c, t) in enumerate(zip(cids, logs)))


@pytest.mark.parametrize("where", [0, 5, 17, 29])
def test_a_foreign_record_inside_a_run_of_equal_records_damages_its_chunk(where):
    """Records of one length are read as one strided view and checked together: a message on an
    unknown channel or outside the chunk's time range anywhere among them fails the chunk with
    the record-by-record reason, as when each was read alone; intact ones read back exactly."""
    from train_track_monitor.io import mcap_scan
    out = mcap_scan.ScanResult(channels={1: ("a", "t"), 2: ("b", "t")})
    cids, logs = [1 + k % 2 for k in range(30)], [1000 + k for k in range(30)]
    good = mcap_scan._records(_message_records(cids, logs), 0, len(_message_records(cids, logs)), out, (1000, 1029))
    assert good.tuples() == [(c, t, bytes([k % 256]) * 40) for k, (c, t) in enumerate(zip(cids, logs))]
    assert len(good.runs) == 1 and good.runs[0][4] == 30              # one view
    for edit, reason in ((lambda: cids.__setitem__(where, 9), "unknown channel 9"),
                         (lambda: logs.__setitem__(where, 5000), "outside the chunk's time range")):
        c0, l0 = list(cids), list(logs)
        edit()
        buf = _message_records(cids, logs)
        with pytest.raises(mcap_scan.FormatError, match=reason):
            mcap_scan._records(buf, 0, len(buf), out, (1000, 1029))
        cids[:], logs[:] = c0, l0
