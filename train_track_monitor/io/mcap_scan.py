"""A damage-tolerant MCAP reader: every intact chunk, and a list of what was damaged.

An MCAP file is read record by record from its bytes. Each chunk is checked
on its own: its header and compressed size must be consistent, the data must
decompress to the stated size, its ``uncompressed_crc`` must match (where the
writer wrote one; ``bags.BagWriter`` does, rosbags alone writes 0), and its
records must parse, refer to known channels and lie in the chunk's time range.
A chunk that fails any check is *damaged*: none of its messages are used,
the span of log time it held is reported (from the summary's chunk index
where the summary is intact, else from its neighbours), and reading goes on
with the next chunk. A record framing destroyed by the damage is skipped to
the next chunk the summary lists, or, without a summary, to the next bytes
that parse as a chunk. A file that ends inside a record, or without its end
of data, is *truncated*: what was complete is kept.

The data section CRC (``DataEnd``) covers everything outside the chunks as
well (message indexes, metadata); the summary CRC (``Footer``) covers the
chunk index. A summary that fails its CRC is not used.

Allocation is bounded: a chunk stating more than ``MAX_CHUNK_BYTES``
uncompressed is damaged, not decompressed.
"""
from __future__ import annotations

import os
import struct
from dataclasses import dataclass, field

import numpy as np


def _crc32():
    """``zlib.crc32``, or ISA-L's where python-isal is installed: the same CRC-32 (a test), 15x
    faster (72 against 4.6 GB/s here; the Imu form's 600 s are 1.8 GB of chunks)."""
    try:
        from isal.isal_zlib import crc32 as fast
    except ImportError:
        from zlib import crc32 as plain
        return plain
    return fast


crc32 = _crc32()

MAGIC = b"\x89MCAP0\r\n"
MAX_CHUNK_BYTES = 1 << 30
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_STATISTICS, OP_DATA_END = 0x07, 0x08, 0x0B, 0x0F
KNOWN_OPS = frozenset(range(0x01, 0x11))
COMPRESSIONS = ("", "zstd", "lz4")
FOOTER_BYTES = 1 + 8 + 20


class FormatError(ValueError):
    """Bytes that do not parse as the record they should be."""


@dataclass
class Damage:
    """A stretch of a file that could not be used, and the log time it held."""

    file: str
    offset: int                 # byte offset of the damaged record
    reason: str
    start_ns: int | None = None  # log time lost (from the chunk index, else the neighbours)
    end_ns: int | None = None

    def describe(self, t0_ns: int | None = None) -> str:
        if self.start_ns is None and self.end_ns is None:
            span = "an unknown span"
        elif self.end_ns is None:
            span = "from " + (f"{(self.start_ns - t0_ns) * 1e-9:.2f} s" if t0_ns is not None else
                              f"log time {self.start_ns} ns") + " to the end"
        elif self.start_ns is None:
            span = "up to " + (f"{(self.end_ns - t0_ns) * 1e-9:.2f} s" if t0_ns is not None else
                               f"log time {self.end_ns} ns")
        elif t0_ns is None:
            span = f"log time {self.start_ns}-{self.end_ns} ns"
        else:
            span = f"{(self.start_ns - t0_ns) * 1e-9:.2f}-{(self.end_ns - t0_ns) * 1e-9:.2f} s"
        return f"{self.file} byte {self.offset}: {self.reason}; {span} lost"


@dataclass
class ScanResult:
    schemas: dict[int, str] = field(default_factory=dict)               # id → type name
    channels: dict[int, tuple[str, str]] = field(default_factory=dict)  # id → (topic, type)
    messages: list[tuple[int, int, bytes]] = field(default_factory=list)  # (channel id, log time, data)
    damage: list[Damage] = field(default_factory=list)
    truncated: bool = False
    truncation_reason: str = ""
    notes: list[str] = field(default_factory=list)
    crc_checked_chunks: int = 0
    chunks: int = 0
    summary_message_count: int | None = None
    position: int = 0           # bytes read so far (scan_iter)
    _known: np.ndarray | None = field(default=None, repr=False, compare=False)   # _known_table
    _known_n: int = field(default=0, repr=False, compare=False)


class _Cursor:
    """Little-endian reads from a bytes-like object, bounds-checked."""

    def __init__(self, buf, pos: int = 0, end: int | None = None):
        self.buf, self.pos, self.end = buf, pos, len(buf) if end is None else end

    def take(self, n: int):
        if n < 0 or self.pos + n > self.end:
            raise FormatError(f"record ends early ({n} bytes wanted, {self.end - self.pos} left)")
        out = self.buf[self.pos:self.pos + n]
        self.pos += n
        return out

    def u16(self) -> int:
        return struct.unpack("<H", self.take(2))[0]

    def u32(self) -> int:
        return struct.unpack("<I", self.take(4))[0]

    def u64(self) -> int:
        return struct.unpack("<Q", self.take(8))[0]

    def text(self) -> str:
        try:
            return bytes(self.take(self.u32())).decode("utf-8")
        except UnicodeDecodeError as exc:
            raise FormatError("a string is not UTF-8") from exc

    def skip_sized(self) -> None:
        self.take(self.u32())


def _schema(c: _Cursor) -> tuple[int, str]:
    sid, name = c.u16(), c.text()
    c.text()                 # encoding
    c.skip_sized()           # data
    return sid, name


def _channel(c: _Cursor) -> tuple[int, int, str]:
    cid, sid, topic = c.u16(), c.u16(), c.text()
    c.text()                 # message encoding
    c.skip_sized()           # metadata map
    return cid, sid, topic


def _decompress(compression: str, data, size: int, unzstd: list | None = None) -> bytes:
    if compression == "":
        return bytes(data)
    if compression == "zstd":
        import zstandard
        unzstd = [] if unzstd is None else unzstd
        if not unzstd:
            unzstd.append(zstandard.ZstdDecompressor())
        try:
            return unzstd[0].decompress(bytes(data), max_output_size=size)
        except zstandard.ZstdError as exc:
            unzstd.clear()                                # a fresh one for the next chunk
            raise FormatError(f"zstd data do not decompress ({exc})") from exc
    import lz4.frame
    try:
        return lz4.frame.decompress(bytes(data))
    except RuntimeError as exc:
        raise FormatError(f"lz4 data do not decompress ({exc})") from exc


@dataclass
class _Summary:
    chunk_spans: dict[int, tuple[int, int, int]]   # chunk offset → (length, start ns, end ns)
    schemas: dict[int, str]
    channels: dict[int, tuple[int, str]]
    summary_start: int
    message_count: int | None


def _summary(buf, name: str, notes: list[str]) -> _Summary | None:
    """The summary section through the footer, or None (absent, or failing its CRC)."""
    n = len(buf)
    if n < 8 + FOOTER_BYTES + 8 or bytes(buf[-8:]) != MAGIC:
        return None
    fpos = n - 8 - FOOTER_BYTES
    c = _Cursor(buf, fpos)
    if c.take(1)[0] != OP_FOOTER or c.u64() != 20:
        return None
    summary_start, summary_offset_start, crc = c.u64(), c.u64(), c.u32()
    if summary_start == 0:
        return None
    if not 8 <= summary_start <= fpos:
        notes.append(f"{name}: footer damaged (summary start {summary_start}); the chunk index is not used")
        return None
    if crc and crc32(buf[summary_start:fpos + 1 + 8 + 16]) != crc:
        notes.append(f"{name}: summary fails its CRC; the chunk index is not used")
        return None
    end = summary_offset_start if summary_start < summary_offset_start <= fpos else fpos
    out = _Summary({}, {}, {}, summary_start, None)
    c = _Cursor(buf, summary_start, end)
    try:
        while c.pos < end:
            op, length = c.take(1)[0], c.u64()
            body = _Cursor(buf, c.pos, c.pos + length)
            c.take(length)
            if op == OP_SCHEMA:
                sid, tname = _schema(body)
                out.schemas[sid] = tname
            elif op == OP_CHANNEL:
                cid, sid, topic = _channel(body)
                out.channels[cid] = (sid, topic)
            elif op == OP_CHUNK_INDEX:
                t0, t1, off, ln = body.u64(), body.u64(), body.u64(), body.u64()
                out.chunk_spans[off] = (ln, t0, t1)
            elif op == OP_STATISTICS:
                out.message_count = body.u64()
    except FormatError as exc:
        notes.append(f"{name}: summary unreadable ({exc}); the chunk index is not used")
        return None
    return out


def _plausible_chunk(buf, pos: int) -> bool:
    """Whether a chunk record starts at ``pos`` (used to find the next one after damage)."""
    c = _Cursor(buf, pos)
    try:
        if c.take(1)[0] != OP_CHUNK:
            return False
        length = c.u64()
        end = pos + 9 + length
        if end > len(buf):
            return False
        t0, t1, usize, _ = c.u64(), c.u64(), c.u64(), c.u32()
        clen = c.u32()
        if clen > 8 or bytes(c.take(clen)).decode("ascii", "replace") not in COMPRESSIONS or t0 > t1:
            return False
        if c.pos + 8 + c.u64() != end or usize > MAX_CHUNK_BYTES:
            return False
        return end == len(buf) or buf[end] in KNOWN_OPS
    except FormatError:
        return False


def _next_chunk(buf, after: int, limit: int, summary: _Summary | None) -> int | None:
    """Offset of the next chunk after a damaged record (from the index, else by searching)."""
    if summary is not None:
        later = [o for o in summary.chunk_spans if o > after]
        return min(later) if later else None
    pos = after
    while True:
        pos = buf.find(bytes([OP_CHUNK]), pos + 1, limit)
        if pos < 0:
            return None
        if _plausible_chunk(buf, pos):
            return pos


def scan(buf, name: str) -> ScanResult:
    """Every intact message of an MCAP file's bytes, and what was damaged or cut."""
    out = ScanResult()
    for msgs in scan_iter(buf, name, out):
        out.messages.extend(msgs)
    return out


CRC_STEP = 16 << 20          # the data-section CRC is taken this many bytes at a time (no copy of the file)


def scan_iter(buf, name: str, out: ScanResult, release=None, columns: bool = False):
    """``scan`` as a generator: the intact messages of each chunk (or top-level record) as
    they are read, in file order; ``out`` gets everything else (channels, damage, notes,
    truncation) as the reading finds it (a damage's end is set when the next good message
    comes). ``buf`` may be an mmap; ``release(upto)`` is called with the offset below which
    the bytes are no longer needed (a caller may drop them from memory). Each chunk's
    messages come as [(channel id, log time, data)], or with ``columns`` as ``Records``
    (whose views hold the chunk's decompressed bytes, never the mmap)."""
    if bytes(buf[:8]) != MAGIC:
        raise FormatError(f"{name} is not an MCAP file (no magic)")
    summary = _summary(buf, name, out.notes)
    if summary is not None:
        out.schemas.update(summary.schemas)
        out.channels.update({cid: (topic, summary.schemas.get(sid, "")) for cid, (sid, topic) in
                             summary.channels.items()})
        out.summary_message_count = summary.message_count
    n = len(buf)
    limit = summary.summary_start if summary is not None else n
    pending: list[Damage] = []          # damage whose end is the next good message
    last_good: int | None = None
    pos, ended = 8, False
    crc = [0, 0]                        # running CRC of buf[:crc[1]]
    unzstd: list = []                   # one zstd decompressor for the file, made at the first zstd chunk

    def damaged(offset: int, reason: str, span: tuple[int, int] | None) -> None:
        d = Damage(name, offset, reason)
        if span is not None:
            d.start_ns, d.end_ns = span
        else:
            d.start_ns = last_good
            pending.append(d)
        out.damage.append(d)

    def commit(msgs: Records):
        nonlocal last_good
        for d in pending:
            d.end_ns = int(msgs.log_ns[0])
        pending.clear()
        last_good = int(msgs.log_ns[-1])
        return msgs if columns else msgs.tuples()

    def crc_to(upto: int) -> int:
        while crc[1] < upto:
            step = min(upto, crc[1] + CRC_STEP)
            crc[0] = crc32(buf[crc[1]:step], crc[0])
            crc[1] = step
            if release is not None:
                release(crc[1])
        return crc[0]

    while pos < limit:
        if pos + 9 > n:
            out.truncated, out.truncation_reason = True, f"the file ends inside a record header at byte {pos}"
            break
        op = buf[pos]
        length = struct.unpack_from("<Q", buf, pos + 1)[0]
        end = pos + 9 + length
        if op not in KNOWN_OPS or end > n:
            nxt = _next_chunk(buf, pos, limit, summary)
            if nxt is None and op in KNOWN_OPS and summary is None:
                out.truncated = True
                out.truncation_reason = f"the file ends inside a record at byte {pos} ({end - n} bytes missing)"
                break
            span = summary.chunk_spans.get(pos) if summary is not None else None
            if summary is not None and span is None:
                out.notes.append(f"{name}: unreadable record at byte {pos} outside the chunks (a message "
                                 f"index): skipped, no messages lost")
            else:
                damaged(pos, f"unreadable record (opcode {op:#x}, length {length})",
                        span[1:] if span is not None else None)
            if nxt is None:
                break
            pos = nxt
            continue
        if op == OP_CHUNK:
            out.chunks += 1
            span = summary.chunk_spans.get(pos) if summary is not None else None
            try:
                msgs, checked = _chunk(buf, pos + 9, end, out, unzstd)
                out.crc_checked_chunks += checked
                if msgs:
                    yield commit(msgs)
            except FormatError as exc:
                damaged(pos, f"chunk damaged ({exc})", span[1:] if span is not None else None)
        elif op in (OP_SCHEMA, OP_CHANNEL, OP_MESSAGE):
            try:
                msgs = _records(bytes(buf[pos:end]), 0, end - pos, out, None)
                if msgs:
                    yield commit(msgs)
            except FormatError as exc:
                damaged(pos, f"record damaged ({exc})", None)
        elif op == OP_DATA_END:
            stated = struct.unpack_from("<I", buf, pos + 9)[0] if length >= 4 else 0
            if stated and not out.damage and crc_to(pos) != stated:
                unchecked = out.chunks - out.crc_checked_chunks
                out.notes.append(f"{name}: the data section fails its CRC, but every chunk passed its own: "
                                 f"the damage is in a message index or the metadata, not in the messages"
                                 if not unchecked else
                                 f"{name}: the data section fails its CRC; {unchecked} chunks without a CRC "
                                 f"cannot be checked and may hold damaged messages")
            ended = True
            break
        elif op == OP_FOOTER:
            ended = True
            break
        pos = end
        out.position = pos
        if pos - crc[1] >= CRC_STEP:
            crc_to(pos)
    if not ended and not out.truncated:
        out.truncated, out.truncation_reason = True, "no end-of-data record (the writer did not finish)"
    # damage still pending: lost from its start to the end


def _chunk(buf, start: int, end: int, out: ScanResult, unzstd: list | None = None) -> tuple[Records, int]:
    """The messages of one chunk, all or nothing; and 1 if its CRC was checked. ``unzstd``: a
    list holding the reading's zstd decompressor (made here at the first zstd chunk)."""
    c = _Cursor(buf, start, end)
    t0, t1, usize, crc = _CHUNK_HEAD.unpack(c.take(28))
    comp = c.text()
    if comp not in COMPRESSIONS:
        raise FormatError(f"unknown compression {comp[:16]!r}")
    if usize > MAX_CHUNK_BYTES:
        raise FormatError(f"states {usize} bytes uncompressed, more than the {MAX_CHUNK_BYTES} read")
    data = c.take(c.u64())
    if c.pos != end:
        raise FormatError("sizes in the chunk header disagree with its length")
    raw = _decompress(comp, data, usize, unzstd)
    if len(raw) != usize:
        raise FormatError(f"decompresses to {len(raw)} bytes, the header says {usize}")
    if crc and crc32(raw) != crc:
        raise FormatError("CRC mismatch")
    return _records(raw, 0, len(raw), out, (t0, t1)), int(crc != 0)


_CHUNK_HEAD = struct.Struct("<QQQI")       # message start and end time, uncompressed size and CRC
_MESSAGE_HEAD = struct.Struct("<BQHIQ")    # opcode, length, channel id, sequence, log time (publish time follows)
_LENGTH = struct.Struct("<Q")
RUN_PROBE = 8               # records of one length read as one view from this many on (shorter runs: one by one)
# a message record's head (opcode, length, channel id, sequence, log time), read at a stride over many records
_RECORD = np.dtype({"names": ["op", "length", "cid", "log"], "formats": ["u1", "<u8", "<u2", "<u8"],
                    "offsets": [0, 1, 9, 15], "itemsize": 31})


class Records:
    """The message records of one chunk (or top-level record) in file order, columnar: the
    channel id and log time of each (``cid``, ``log_ns``), and where their bytes lie as
    ``runs`` (buffer, offset of the first message's data, record stride, data bytes, count):
    records of one length back to back are one run, read as one strided view (``rows``)."""

    __slots__ = ("cid", "log_ns", "runs")

    def __init__(self, cid: np.ndarray, log_ns: np.ndarray, runs: list[tuple]):
        self.cid, self.log_ns, self.runs = cid, log_ns, runs

    def __len__(self) -> int:
        return int(self.cid.size)

    @staticmethod
    def rows(run: tuple) -> np.ndarray:
        """A run's messages as a (count, data bytes) uint8 view of its buffer (no copy)."""
        buf, off, stride, size, k = run
        return np.ndarray((k, size), np.uint8, buf, off, (stride, 1))

    @property
    def data_bytes(self) -> int:
        return sum(r[3] * r[4] for r in self.runs)

    def tuples(self) -> list[tuple[int, int, bytes]]:
        """(channel id, log time, data) per message."""
        datas: list[bytes] = []
        for buf, off, stride, size, k in self.runs:
            if k == 1:
                datas.append(bytes(buf[off:off + size]))
            else:
                datas.extend(bytes(buf[o:o + size]) for o in range(off, off + k * stride, stride))
        return list(zip(self.cid.tolist(), self.log_ns.tolist(), datas))


def _known_table(out: ScanResult) -> np.ndarray:
    """A lookup table of the channel ids ``out`` knows (rebuilt when a channel is added)."""
    if out._known is None or out._known_n != len(out.channels):
        out._known = np.zeros(1 << 16, bool)
        out._known[list(out.channels)] = True
        out._known_n = len(out.channels)
    return out._known


def _run_length(buf, pos: int, end: int, stride: int, length: int) -> np.ndarray:
    """The heads of the message records of ``length`` back to back from ``pos`` (the first
    is one): by induction each is a record as long as the ones before are of that length."""
    view = np.ndarray(((end - pos) // stride,), _RECORD, buf, pos, (stride,))
    same = (view["op"] == OP_MESSAGE) & (view["length"] == length)
    return view if same.all() else view[:int(same.argmin())]


def _single(cids: list, logs: list, cid: int, log_time: int) -> None:
    """One message's id and log time onto ``_records``' pieces (consecutive ones in one list)."""
    if cids and type(cids[-1]) is list:
        cids[-1].append(cid)
        logs[-1].append(log_time)
    else:
        cids.append([cid])
        logs.append([log_time])


def _records(buf, pos: int, end: int, out: ScanResult, window: tuple[int, int] | None) -> Records:
    """Schema, channel and message records in buf[pos:end]. Schemas and channels are
    committed at once (a later chunk needs them); messages are returned. A message record
    is read with one ``struct`` call, and records of its length that follow it with one
    strided ``numpy`` view; anything else (and any record that does not fit) goes through
    ``_records_checked``, which says what is wrong."""
    cids: list = []                     # per message an int, per run an array
    logs: list = []
    runs: list[tuple] = []
    head = _MESSAGE_HEAD.unpack_from
    known = out.channels
    lo, hi = window if window is not None else (0, (1 << 64) - 1)
    start, viewed = pos, False
    while pos < end:
        if buf[pos] != OP_MESSAGE or pos + 31 > end:
            break
        _, length, cid, _, log_time = head(buf, pos)
        stride = 9 + length
        stop = pos + stride
        if length < 22 or stop > end or cid not in known or not lo <= log_time <= hi:
            break
        probe = pos + RUN_PROBE * stride                  # a run worth a view: the record that far on alike
        if probe + 31 <= end and buf[probe] == OP_MESSAGE and _LENGTH.unpack_from(buf, probe + 1)[0] == length:
            view = _run_length(buf, pos, end, stride, length)
            cids.append(view["cid"])                      # channels and times: checked for all at the end
            logs.append(view["log"])
            runs.append((buf, pos + 31, stride, length - 22, view.size))
            pos += view.size * stride
            viewed = True
            continue
        _single(cids, logs, cid, log_time)
        last = runs[-1] if runs else None
        if last is not None and last[2] == stride and last[1] + last[4] * stride == pos + 31 and last[0] is buf:
            runs[-1] = (buf, last[1], stride, last[3], last[4] + 1)     # the run before it goes on
        else:
            runs.append((buf, pos + 31, stride, length - 22, 1))
        pos = stop
    if pos < end:
        for cid, log_time, data in _records_checked(buf, pos, end, out, window):
            _single(cids, logs, cid, log_time)
            runs.append((data, 0, len(data), len(data), 1))
    if not runs:
        return Records(np.zeros(0, np.int64), np.zeros(0, np.uint64), runs)
    cid_a = np.concatenate(cids, dtype=np.int64, casting="unsafe")
    log_a = np.concatenate(logs, dtype=np.uint64, casting="unsafe")
    if viewed and not (_known_table(out)[cid_a].all() and lo <= int(log_a.min()) and int(log_a.max()) <= hi):
        _records_checked(buf, start, end, out, window)    # raises, saying which record and why
        raise FormatError("a message on an unknown channel or outside the chunk's time range")
    return Records(cid_a, log_a, runs)


def _records_checked(buf, pos: int, end: int, out: ScanResult, window: tuple[int, int] | None
                     ) -> list[tuple[int, int, bytes]]:
    """``_records`` record by record, every field bounds-checked."""
    msgs: list[tuple[int, int, bytes]] = []
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[int, str]] = {}
    c = _Cursor(buf, pos, end)
    while c.pos < end:
        op, length = c.take(1)[0], c.u64()
        body = _Cursor(buf, c.pos, c.pos + length)
        c.take(length)
        if op == OP_MESSAGE:
            cid, _, log_time = body.u16(), body.u32(), body.u64()
            body.u64()                                       # publish time
            if cid not in out.channels and cid not in channels:
                raise FormatError(f"a message on unknown channel {cid}")
            if window is not None and not window[0] <= log_time <= window[1]:
                raise FormatError("a message outside the chunk's time range")
            msgs.append((cid, log_time, bytes(body.buf[body.pos:body.end])))
        elif op == OP_SCHEMA:
            sid, name = _schema(body)
            schemas[sid] = name
        elif op == OP_CHANNEL:
            cid, sid, topic = _channel(body)
            channels[cid] = (sid, topic)
        elif op not in KNOWN_OPS:
            raise FormatError(f"unknown record opcode {op:#x}")
    out.schemas.update(schemas)
    for cid, (sid, topic) in channels.items():
        out.channels[cid] = (topic, out.schemas.get(sid, ""))
    return msgs


def chunk_crc_offset(chunk_index_record: bytes) -> int:
    """Where the uncompressed_crc of a chunk lies, from the chunk's index record body
    (message_start_time, message_end_time, chunk_start_offset, …): start + opcode,
    length and three u64 fields."""
    chunk_start = struct.unpack_from("<Q", chunk_index_record, 16)[0]
    return chunk_start + 1 + 8 + 24


def finish_crcs(path) -> None:
    """Write the data-section CRC (DataEnd) and the summary CRC (Footer) of a complete
    MCAP file in place (rosbags writes both as 0). The data section is read
    ``CRC_STEP`` bytes at a time: memory does not grow with the file (an hour's
    estimate bag is ~120 MB)."""
    with open(path, "r+b") as fh:
        n = fh.seek(0, os.SEEK_END)
        fpos = n - 8 - FOOTER_BYTES
        if n < 8 + FOOTER_BYTES + 8 or _read_at(fh, fpos, 1)[0] != OP_FOOTER:
            raise FormatError(f"{path}: no footer to complete")
        summary_start = struct.unpack("<Q", _read_at(fh, fpos + 9, 8))[0]
        de = summary_start - 13                            # DataEnd: opcode, length 4, crc
        head = _read_at(fh, de, 9) if 0 <= de <= n - 9 else b""
        if len(head) < 9 or head[0] != OP_DATA_END or struct.unpack_from("<Q", head, 1)[0] != 4:
            raise FormatError(f"{path}: no data-end record before the summary")
        crc, pos = 0, 0
        fh.seek(0)
        while pos < de:
            block = fh.read(min(CRC_STEP, de - pos))
            crc = crc32(block, crc)
            pos += len(block)
        fh.seek(de + 9)
        fh.write(struct.pack("<I", crc))
        summary = _read_at(fh, summary_start, fpos + 1 + 8 + 16 - summary_start)
        fh.seek(fpos + 1 + 8 + 16)
        fh.write(struct.pack("<I", crc32(summary)))


def _read_at(fh, offset: int, size: int) -> bytes:
    fh.seek(offset)
    return fh.read(size)
