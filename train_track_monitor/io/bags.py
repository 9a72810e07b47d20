"""rosbag2 MCAP bags: writing (rosbags, with CRCs) and reading back to numpy.

Bags are rosbag2 folders (``metadata.yaml`` + one ``.mcap``, zstd chunks)
that ``ros2 bag``, ``rosbags`` and the ``mcap`` + ``mcap-ros2-support``
readers all read. A bag is written into a hidden temporary folder beside the
target and renamed into place on success, so a crash never leaves a
half-written bag under the final name. Every chunk carries the CRC-32 of its
uncompressed records, the end of data the CRC of the data section (message
indexes included) and the footer the CRC of the summary (rosbags alone
writes 0 for all three; ``BagWriter`` fills them in).

Reading goes through ``mcap_scan.scan``: chunk by chunk, each checked on its
own (CRC where written, sizes, framing, channels, time range). A damaged
chunk is skipped and reported with the seconds it held
(``BagContents.damage``); a bag whose tail is missing (a crash, a copy cut
short) yields everything up to the last complete chunk and says so
(``BagContents.truncated``); ``recover_bag`` rewrites what is readable as a
complete bag.
"""
from __future__ import annotations

import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import numpy as np

from . import mcap_scan
from .messages import is_latched, typestore_for


class BagError(ValueError):
    """A path that is not a readable bag, or a bag that cannot be written."""


def qos(reliable: bool = True, depth: int = 100, transient_local: bool = False):
    """A rosbags Qos record for the offered QoS of a topic."""
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
    zero = QosTime(0, 0)
    return Qos(QosHistory.KEEP_LAST, depth,
               QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
               QosDurability.TRANSIENT_LOCAL if transient_local else QosDurability.VOLATILE,
               zero, zero, QosLiveliness.AUTOMATIC, zero, False)


CHUNK_BYTES = 128 * 1024  # uncompressed; small chunks lose little when a recording is cut
ZSTD_LEVEL = 1            # chunk compression: the fastest of the standard levels


class BagWriter:
    """Write CDR messages to a new rosbag2 MCAP bag (zstd chunk compression).

    Use as a context manager; on an exception the partial bag is removed.
    ``overwrite=True`` replaces an existing bag at ``path`` only on success.
    """

    def __init__(self, path: str | Path, overwrite: bool = False):
        self.path = Path(path)
        if self.path.exists() and not overwrite:
            raise BagError(f"{self.path} exists (use --overwrite to replace it)")
        if self.path.exists():
            check_replaceable(self.path)
        parent = self.path.parent
        if not parent.is_dir():
            raise BagError(f"folder {parent} does not exist")
        try:
            self._tmp = Path(tempfile.mkdtemp(prefix=f".{self.path.name}.", suffix=".partial", dir=parent))
        except OSError as exc:
            raise BagError(f"cannot write in {parent}: {exc.strerror}") from exc
        from rosbags.rosbag2 import Writer
        from rosbags.rosbag2.enums import CompressionFormat, CompressionMode, StoragePlugin
        self._writer = Writer(self._tmp / self.path.name, version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self._writer.open()
        self._fast_zstd()
        self._add_chunk_crcs()
        self._conns: dict[str, object] = {}

    def _fast_zstd(self) -> None:
        """Chunks compressed at zstd level ``ZSTD_LEVEL`` by one reused compressor (rosbags: level
        3, a new context per chunk): a 600 s estimate bag's 50 MB in 0.09 s instead of 0.14, 8 %
        larger; any zstd reader reads it."""
        storage = getattr(self._writer, "storage", None)
        if getattr(storage, "compression", None) == "zstd" and hasattr(storage, "compressor"):
            import zstandard
            storage.compressor = zstandard.ZstdCompressor(level=ZSTD_LEVEL).compress

    def _add_chunk_crcs(self) -> None:
        """Every chunk rosbags closes (ours at CHUNK_BYTES, its own at 1 MiB, the last at
        close) gets the CRC-32 of its uncompressed records, written into its header."""
        storage = getattr(self._writer, "storage", None)
        close_chunk = getattr(storage, "close_chunk", None)
        if close_chunk is None:
            return

        def close_with_crc() -> None:
            crc = mcap_scan.crc32(storage.chunk.bio.getbuffer())
            close_chunk()
            at = mcap_scan.chunk_crc_offset(storage.chunks[-1].getbuffer())
            end = storage.bio.tell()
            storage.bio.seek(at)
            storage.bio.write(crc.to_bytes(4, "little"))
            storage.bio.seek(end)
        storage.close_chunk = close_with_crc

    def add_topic(self, topic: str, msgtype: str, offered_qos=None) -> None:
        self._conns[topic] = self._writer.add_connection(
            topic, msgtype, typestore=typestore_for(msgtype), offered_qos_profiles=[offered_qos or qos()])

    def write(self, topic: str, stamp_ns: int, data: bytes) -> None:
        self._writer.write(self._conns[topic], int(stamp_ns), data)
        # rosbags closes MCAP chunks at 1 MiB; closing them sooner bounds what a crash can lose
        if self._open_chunk_bytes() > CHUNK_BYTES:
            self.flush()

    def _open_chunk_bytes(self) -> int:
        """Uncompressed bytes in the open chunk (0 where the storage has none to close)."""
        storage = getattr(self._writer, "storage", None)
        chunk = getattr(storage, "chunk", None)
        return chunk.bio.tell() if chunk is not None and hasattr(storage, "close_chunk") else 0

    def flush(self) -> None:
        """Close the open chunk (if it holds messages) and flush the file: after a
        SIGKILL everything written before this call can be recovered (``recover_bag``)."""
        storage = getattr(self._writer, "storage", None)
        if self._open_chunk_bytes() > 0:
            storage.close_chunk()
        bio = getattr(storage, "bio", None)
        if bio is not None:
            bio.flush()

    @property
    def partial_path(self) -> Path:
        """Where the bag grows until ``close`` renames it into place."""
        return self._tmp / self.path.name

    def set_custom_data(self, key: str, value: str) -> None:
        self._writer.set_custom_data(key, value)

    def close(self) -> None:
        self._writer.close()
        for f in (self._tmp / self.path.name).glob("*.mcap"):
            mcap_scan.finish_crcs(f)
        if self.path.exists():
            shutil.rmtree(self.path)
        (self._tmp / self.path.name).rename(self.path)
        shutil.rmtree(self._tmp, ignore_errors=True)

    def abandon(self) -> None:
        """Stop writing after a failed write: close the file without a summary and keep the
        partial folder (what was flushed before is there for ``recover_bag``)."""
        storage = getattr(self._writer, "storage", None)
        bio = getattr(storage, "bio", None)
        try:
            if bio is not None:
                bio.close()
        except OSError:
            pass                                          # the buffered tail is lost; the flushed data stay

    def abort(self) -> None:
        try:
            self._writer.close()
        except Exception:  # noqa: BLE001 - the bag is being thrown away
            pass
        shutil.rmtree(self._tmp, ignore_errors=True)

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def check_replaceable(path: Path) -> None:
    """A path ``--overwrite`` may replace: a bag folder (metadata.yaml and .mcap files, nothing
    else) or an empty folder. Anything else is the user's and stays: BagError."""
    if not path.is_dir():
        raise BagError(f"{path} is a file, not a bag: not replaced")
    names = [f.name for f in path.iterdir()]
    if not names:
        return                                            # an empty folder holds nothing to lose
    others = [n for n in names if n != "metadata.yaml" and not n.endswith(".mcap")]
    if "metadata.yaml" not in names or not any(n.endswith(".mcap") for n in names) or others:
        what = f"it holds {', '.join(sorted(others)[:3])}" if others else "no metadata.yaml and .mcap"
        raise BagError(f"{path} is not a bag ({what}): not replaced")


@dataclass
class RawMessage:
    topic: str
    msgtype: str
    log_time_ns: int
    data: bytes


@dataclass
class BagContents:
    """All messages of a bag, in file order, and what the reading found."""

    path: Path
    messages: list[RawMessage] = field(default_factory=list)
    topics: dict[str, str] = field(default_factory=dict)   # topic → type
    truncated: bool = False
    truncation_reason: str = ""
    damage: list[mcap_scan.Damage] = field(default_factory=list)   # chunks skipped, with their log time
    notes: list[str] = field(default_factory=list)
    file_size: int = 0
    bytes_done: int = 0            # of the files, read so far (iter_bag)
    _index: dict | None = field(default=None, repr=False, compare=False)
    _indexed: int = field(default=0, repr=False, compare=False)

    def damage_notes(self) -> list[str]:
        """One line per damaged stretch, its span in seconds from the first message read."""
        t0 = min((msg.log_time_ns for msg in self.messages), default=None)
        return [f"bag damaged: {d.describe(t0)}" for d in self.damage]

    def of(self, topic: str) -> list[RawMessage]:
        """The messages of one topic, in file order (indexed on first use)."""
        if self._index is None or self._indexed != len(self.messages):
            self._index = {}
            for msg in self.messages:
                self._index.setdefault(msg.topic, []).append(msg)
            self._indexed = len(self.messages)
        return self._index.get(topic, [])


def mcap_files(path: str | Path, notes: list[str] | None = None) -> list[Path]:
    """The .mcap files of a rosbag2 folder (from metadata.yaml where readable; an
    unreadable one is noted and the folder's .mcap files are read instead)."""
    p = Path(path)
    if p.is_file() and p.suffix == ".mcap":
        return [p]
    if not p.is_dir():
        raise BagError(f"{p} is not a bag (no such folder)")
    files: list[Path] = []
    meta = p / "metadata.yaml"
    if meta.is_file():
        from .yamlio import load_yaml
        try:
            info = load_yaml(meta.read_text())["rosbag2_bagfile_information"]
            if info.get("storage_identifier", "mcap") != "mcap":
                raise BagError(f"{p}: storage {info.get('storage_identifier')!r}, only mcap is read")
            files = [p / str(f) for f in info.get("relative_file_paths", [])]
        except BagError:
            raise
        except Exception as exc:  # noqa: BLE001 - YAML syntax, wrong structure: the .mcap describes itself
            if notes is not None:
                notes.append(f"{meta} is unreadable ({str(exc).splitlines()[0] if str(exc) else type(exc).__name__}); "
                             f"read the folder's .mcap files")
            files = []
    if not files:
        files = sorted(p.glob("*.mcap"))
    files = [f for f in files if f.is_file()]
    if not files:
        raise BagError(f"{p} is not a bag (no .mcap file)")
    return files


def read_bag(path: str | Path) -> BagContents:
    """Every intact message of a bag, in file order; damaged chunks skipped and
    listed (``damage``), a cut tail noted (``truncated``)."""
    out = BagContents(Path(path))
    for msgs in iter_bag(path, out):
        out.messages += msgs
    return out


def iter_bag(path: str | Path, out: BagContents) -> Iterator[list[RawMessage]]:
    """``read_bag`` as a stream: the intact messages of each chunk as they are read, in
    file order, in bounded memory (each file is mapped, not read, and the pages behind
    the reading are given back). ``out`` gets the topics as they are declared, and the
    damage, notes and truncation as the reading finds them (complete at the end);
    ``out.messages`` stays empty."""
    for names, raw in iter_bag_records(path, out):
        yield [RawMessage(names[cid][0], names[cid][1], t, data) for cid, t, data in raw]


def iter_bag_records(path: str | Path, out: BagContents
                     ) -> Iterator[tuple[dict[int, tuple[str, str]], list[tuple[int, int, bytes]]]]:
    """``iter_bag`` without a record per message: (the file's channels {id: (topic, type)},
    [(channel id, log time, data)]) per chunk."""
    for names, recs in iter_bag_chunks(path, out):
        yield names, recs.tuples()


def iter_bag_chunks(path: str | Path, out: BagContents
                    ) -> Iterator[tuple[dict[int, tuple[str, str]], mcap_scan.Records]]:
    """``iter_bag_records`` with each chunk's messages as ``mcap_scan.Records`` (columnar,
    their bytes as views of the chunk's, no object per message)."""
    for f in mcap_files(path, out.notes):
        res = mcap_scan.ScanResult()
        got = False
        mapped = _Mapped(f)
        done = out.file_size
        try:
            out.file_size += len(mapped.buf)
            try:
                for recs in mcap_scan.scan_iter(mapped.buf, f.name, res, release=mapped.release, columns=True):
                    names = res.channels
                    for ch in names.values():
                        out.topics.setdefault(ch[0], ch[1])
                    got = True
                    out.bytes_done = done + res.position
                    yield names, recs
            except mcap_scan.FormatError as exc:
                raise BagError(str(exc)) from exc
        finally:
            mapped.close()
        if not got and not res.channels:
            raise BagError(f"{f} holds no readable MCAP records"
                           + (f" ({res.truncation_reason})" if res.truncated else ""))
        for ch in res.channels.values():
            out.topics.setdefault(ch[0], ch[1])
        out.damage += res.damage
        out.notes += res.notes
        out.bytes_done = out.file_size
        if res.truncated:
            out.truncated, out.truncation_reason = True, res.truncation_reason


class MessageBatch:
    """The messages of some chunks (``add``), by topic, in the form ``cdr``'s decoders take:
    ``get(topic)`` gives a topic's messages in file order as a ``cdr.Grouped`` (per length,
    their indices and one 2-D uint8 array of their bytes); ``by_length`` gives the arrays
    of all topics at once with each row's topic id (``index_of`` maps them). ``size``: data bytes added."""

    def __init__(self):
        self.size = 0
        self._count = 0
        self._tid: dict[str, int] = {}
        self._luts: dict[int, tuple[int, np.ndarray]] = {}      # id(names) → (len(names), cid → topic id)
        self._pieces: dict[int, list[tuple[np.ndarray, np.ndarray, int]]] = {}   # length → [(rows, topic ids, seq)]
        self._done: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None
        self._present: set[int] = set()

    def add(self, names: dict[int, tuple[str, str]], recs: mcap_scan.Records) -> None:
        got = self._luts.get(id(names))
        if got is None or got[0] != len(names):
            lut = np.full(max(names, default=0) + 1, -1, np.int64)
            for cid, (topic, _) in names.items():
                lut[cid] = self._tid.setdefault(topic, len(self._tid))
            got = self._luts[id(names)] = (len(names), lut)
        tids = got[1][recs.cid]
        i = 0
        for run in recs.runs:
            k = run[4]
            self._pieces.setdefault(run[3], []).append((recs.rows(run), tids[i:i + k], self._count + i))
            i += k
        self._count += i
        self.size += recs.data_bytes
        self._done = None

    def index_of(self, topics: list[str]) -> np.ndarray:
        """Topic id → the index of its topic in ``topics`` (-1 for any other topic)."""
        out = np.full(len(self._tid), -1, np.int64)
        for j, t in enumerate(topics):
            if t in self._tid:
                out[self._tid[t]] = j
        return out

    def __contains__(self, topic: str) -> bool:
        self.by_length()
        return self._tid.get(topic, -1) in self._present

    def __iter__(self):
        self.by_length()
        return iter([t for t, i in self._tid.items() if i in self._present])

    def by_length(self) -> dict[int, "SameLength"]:
        """{data length: the messages of that length (``SameLength``)}."""
        if self._done is None:
            self._done = {length: SameLength(pieces) for length, pieces in self._pieces.items()}
            tids = [d.tids for d in self._done.values()]
            self._present = set(np.flatnonzero(np.bincount(np.concatenate(tids), minlength=len(self._tid))).tolist()) \
                if tids else set()
        return self._done

    def get(self, topic: str, default=()):
        """A topic's messages as a ``cdr.Grouped`` (``default`` where it has none)."""
        from .cdr import Grouped
        by_length = self.by_length()
        t = self._tid.get(topic, -1)
        if t not in self._present:
            return default
        groups, seqs = [], []
        for same in by_length.values():
            sel = same.tids == t
            if sel.all():
                groups.append(same.rows)
                seqs.append(same.seq)
            elif sel.any():
                groups.append(same.rows[sel])
                seqs.append(same.seq[sel])
        if len(groups) == 1:
            return Grouped(seqs[0].size, [(np.arange(seqs[0].size), groups[0])])
        rank = np.argsort(np.argsort(np.concatenate(seqs), kind="stable"), kind="stable")
        cuts = np.cumsum([s.size for s in seqs])[:-1]
        return Grouped(rank.size, list(zip(np.split(rank, cuts), groups)))


class SameLength:
    """The messages of one data length in a ``MessageBatch``: per row its topic id (``tids``)
    and file-order number (``seq``); their bytes joined (``rows``, on first use), or only
    some byte columns of them (``columns``, without joining whole messages)."""

    def __init__(self, pieces: list[tuple[np.ndarray, np.ndarray, int]]):
        self._pieces = pieces
        self.tids = np.concatenate([p[1] for p in pieces])
        k = np.array([p[1].size for p in pieces])
        first = np.array([p[2] for p in pieces])           # each piece's first number, then one by one
        self.seq = np.arange(self.tids.size) + np.repeat(first - (np.cumsum(k) - k), k)
        self._rows: np.ndarray | None = None

    @property
    def rows(self) -> np.ndarray:
        if self._rows is None:
            p = self._pieces
            self._rows = p[0][0] if len(p) == 1 else np.concatenate([q[0] for q in p])
        return self._rows

    def columns(self, start: int, stop: int) -> np.ndarray:
        """Bytes start:stop of every row (rows × (stop - start)), C-contiguous: each row's bytes
        copied as one item (numpy's loops copying a few bytes per row are 3x slower)."""
        if self._rows is not None:
            return self._rows[:, start:stop]
        item = np.dtype(f"V{stop - start}")
        return np.concatenate([q[0][:, start:stop].view(item)[:, 0] for q in self._pieces]) \
            .view(np.uint8).reshape(-1, stop - start)


class _Mapped:
    """A file's bytes as a read-only mmap whose pages before ``release(offset)`` are dropped
    from the process (they stay in the page cache); an empty file is b""."""

    def __init__(self, path: Path):
        import mmap
        try:
            self._fh = open(path, "rb")
            size = os.fstat(self._fh.fileno()).st_size
            self.buf = mmap.mmap(self._fh.fileno(), 0, access=mmap.ACCESS_READ) if size else b""
        except OSError as exc:
            raise BagError(f"{path}: {exc.strerror}") from exc
        self._done = 0

    def release(self, upto: int) -> None:
        import mmap
        page = mmap.PAGESIZE
        end = (upto // page) * page
        if end > self._done and hasattr(self.buf, "madvise"):
            self.buf.madvise(mmap.MADV_DONTNEED, self._done, end - self._done)
            self._done = end

    def close(self) -> None:
        if hasattr(self.buf, "close"):
            self.buf.close()
        self._fh.close()


def partial_bags(path: str | Path) -> list[Path]:
    """Unfinished recordings of ``path`` (left by a killed writer), newest first."""
    p = Path(path)
    found = [d / p.name for d in p.parent.glob(f".{p.name}.*.partial") if (d / p.name).is_dir()]
    return sorted(found, key=lambda d: d.stat().st_mtime, reverse=True)


def recover_bag(source: str | Path, out: str | Path, overwrite: bool = False) -> tuple[int, BagContents]:
    """Rewrite what is readable of an unfinished or cut bag as a complete bag.

    ``source`` is the bag path the writer was given (its hidden ``.partial``
    folder is found), the partial folder itself, or a cut bag. Returns the
    number of messages recovered and what the reading found.
    """
    src = Path(source)
    if not src.exists() or (src.is_dir() and not list(src.glob("*.mcap"))):
        cands = partial_bags(src)
        if not cands:
            raise BagError(f"{src}: no bag and no unfinished recording of it")
        src = cands[0]
    raw = read_bag(src)
    if not raw.messages:
        raise BagError(f"{src}: nothing readable to recover")
    with BagWriter(out, overwrite=overwrite) as bw:
        for topic, msgtype in raw.topics.items():
            bw.add_topic(topic, msgtype, qos(transient_local=is_latched(topic)))
        for msg in raw.messages:
            bw.write(msg.topic, msg.log_time_ns, msg.data)
    return len(raw.messages), raw
