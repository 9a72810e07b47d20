"""rosbag2 MCAP bags: writing (rosbags) and reading back to numpy.

Bags are rosbag2 folders (``metadata.yaml`` + one ``.mcap``, zstd chunks)
that ``ros2 bag``, ``rosbags`` and the ``mcap`` + ``mcap-ros2-support``
readers all read. A bag is written into a hidden temporary folder beside the
target and renamed into place on success, so a crash never leaves a
half-written bag under the final name.

A complete bag is read through its index (``rosbags``); a bag whose tail is
missing (a crash, a copy cut short) goes record by record through the
``mcap`` stream reader instead and yields everything up to the last complete
chunk, and says so (``BagContents.truncated``); ``recover_bag`` rewrites that
as a complete bag.
"""
from __future__ import annotations

import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

from .messages import is_latched, typestore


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


class BagWriter:
    """Write CDR messages to a new rosbag2 MCAP bag (zstd chunk compression).

    Use as a context manager; on an exception the partial bag is removed.
    ``overwrite=True`` replaces an existing bag at ``path`` only on success.
    """

    def __init__(self, path: str | Path, overwrite: bool = False):
        self.path = Path(path)
        if self.path.exists() and not overwrite:
            raise BagError(f"{self.path} exists (use --overwrite to replace it)")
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
        self._conns: dict[str, object] = {}

    def add_topic(self, topic: str, msgtype: str, offered_qos=None) -> None:
        self._conns[topic] = self._writer.add_connection(
            topic, msgtype, typestore=typestore(), offered_qos_profiles=[offered_qos or qos()])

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
        if self.path.exists():
            shutil.rmtree(self.path)
        (self._tmp / self.path.name).rename(self.path)
        shutil.rmtree(self._tmp, ignore_errors=True)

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
    file_size: int = 0
    _index: dict | None = field(default=None, repr=False, compare=False)
    _indexed: int = field(default=0, repr=False, compare=False)

    def of(self, topic: str) -> list[RawMessage]:
        """The messages of one topic, in file order (indexed on first use)."""
        if self._index is None or self._indexed != len(self.messages):
            self._index = {}
            for msg in self.messages:
                self._index.setdefault(msg.topic, []).append(msg)
            self._indexed = len(self.messages)
        return self._index.get(topic, [])


def mcap_files(path: str | Path) -> list[Path]:
    """The .mcap files of a rosbag2 folder (from metadata.yaml where readable)."""
    p = Path(path)
    if p.is_file() and p.suffix == ".mcap":
        return [p]
    if not p.is_dir():
        raise BagError(f"{p} is not a bag (no such folder)")
    files: list[Path] = []
    meta = p / "metadata.yaml"
    if meta.is_file():
        try:
            from .yamlio import load_yaml
            info = load_yaml(meta.read_text())["rosbag2_bagfile_information"]
            if info.get("storage_identifier", "mcap") != "mcap":
                raise BagError(f"{p}: storage {info.get('storage_identifier')!r}, only mcap is read")
            files = [p / f for f in info.get("relative_file_paths", [])]
        except (KeyError, TypeError, AttributeError):
            files = []
    if not files:
        files = sorted(p.glob("*.mcap"))
    files = [f for f in files if f.is_file()]
    if not files:
        raise BagError(f"{p} is not a bag (no .mcap file)")
    return files


def iter_records(path: Path) -> Iterator:
    from mcap.stream_reader import StreamReader
    with open(path, "rb") as fh:
        yield from StreamReader(fh, skip_magic=False, emit_chunks=False).records


def iter_top_records(path: Path, opcodes: frozenset[int]) -> Iterator[tuple[int, bytes]]:
    """(opcode, body) of the top-level MCAP records of a file whose opcode is in ``opcodes``,
    read sequentially with the others skipped: a bag of any size in bounded memory, and
    ~100x fewer Python calls than the ``mcap`` stream reader (which also parses every
    message index). Ends after the data section (DataEnd, opcode 0x0f, is yielded if
    asked for); raises ValueError where the file ends inside a record."""
    import struct
    with open(path, "rb") as fh:
        if fh.read(8) != b"\x89MCAP0\r\n":
            raise ValueError("no MCAP magic")
        while True:
            head = fh.read(9)
            if len(head) < 9:
                if head:
                    raise ValueError(f"the file ends inside a record header at byte {fh.tell() - len(head)}")
                return
            op, length = struct.unpack("<BQ", head)
            if op in opcodes:
                body = fh.read(length)
                if len(body) < length:
                    raise ValueError(f"the file ends inside a record ({length - len(body)} bytes missing)")
                yield op, body
            else:
                fh.seek(length, 1)
            if op in (0x0F, 0x02):                  # data end, footer: the summary follows
                return


def read_bag(path: str | Path) -> BagContents:
    """Every message of a bag, tolerating a truncated tail.

    A complete bag is read through its index by ``rosbags`` (fast); where that
    fails (a cut file has no summary) the files are streamed record by record
    and whatever was complete is kept.
    """
    files = mcap_files(path)
    if (Path(path) / "metadata.yaml").is_file():
        try:
            return _read_indexed(Path(path), files)
        except Exception:  # noqa: BLE001 - truncated or odd: the streaming reader decides
            pass
    return _read_streamed(Path(path), files)


def _read_indexed(path: Path, files: list[Path]) -> BagContents:
    from rosbags.rosbag2 import Reader
    out = BagContents(path)
    out.file_size = sum(f.stat().st_size for f in files)
    with Reader(path) as reader:
        for c in reader.connections:
            out.topics[c.topic] = c.msgtype
        out.messages = [RawMessage(c.topic, c.msgtype, ts, data) for c, ts, data in reader.messages()]
    return out


def _read_streamed(path: Path, files: list[Path]) -> BagContents:
    from mcap.records import Channel, Message, Schema
    out = BagContents(path)
    for f in files:
        out.file_size += f.stat().st_size
        schemas: dict[int, str] = {}
        channels: dict[int, tuple[str, str]] = {}
        try:
            for rec in iter_records(f):
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec.name
                elif isinstance(rec, Channel):
                    channels[rec.id] = (rec.topic, schemas.get(rec.schema_id, ""))
                    out.topics[rec.topic] = schemas.get(rec.schema_id, "")
                elif isinstance(rec, Message):
                    topic, msgtype = channels[rec.channel_id]
                    out.messages.append(RawMessage(topic, msgtype, rec.log_time, rec.data))
        except Exception as exc:  # noqa: BLE001 - a cut or corrupt tail: keep what was read
            if isinstance(exc, OSError):
                raise BagError(f"{f}: {exc}") from exc
            if not out.messages and not channels:
                raise BagError(f"{f} is not an MCAP file ({type(exc).__name__}: {exc})") from exc
            out.truncated = True
            out.truncation_reason = f"{type(exc).__name__}: {exc}"
    return out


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
    raw = _read_streamed(src, mcap_files(src))
    if not raw.messages:
        raise BagError(f"{src}: nothing readable to recover")
    with BagWriter(out, overwrite=overwrite) as bw:
        for topic, msgtype in raw.topics.items():
            bw.add_topic(topic, msgtype, qos(transient_local=is_latched(topic)))
        for msg in raw.messages:
            bw.write(msg.topic, msg.log_time_ns, msg.data)
    return len(raw.messages), raw
