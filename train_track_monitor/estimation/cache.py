"""A disk cache of the estimator's model: what every start would otherwise rebuild.

The modal reduction (eigen-decomposition), the FOH discretisation (a matrix
exponential) and the steady-state DKF gains (two DAREs) depend only on the
inputs of ``setup.build_estimator``; a start with the same inputs loads them
instead (``estimate`` on a short bag, a node restart on the train).

- **Key**: a SHA-256 over a canonical form of *every* argument
  ``build_estimator`` was given (the built vehicle's matrices and data, the
  model choice, the rate, the whole ``EstimatorConfig``, any argument added
  later, e.g. a track model; a path to an existing file counts by its content)
  and the package version. A new input is in the key by construction.
- **Verified on load**: a file is ``TTM-MODEL-CACHE 2 <sha256 of the payload>``
  then the payload: an 8-byte length, a JSON header (the key, the metadata, each
  array's name, dtype, shape and offset) and the arrays' raw bytes (no pickles;
  read with ``np.frombuffer``, no zip archive to open: format 1's ``.npz`` cost a
  start ~3 ms of ``zipfile`` and ``np.load``); a payload that does not match its
  checksum or its key, or cannot be read, is rebuilt and rewritten, never used.
- **Folder**: ``$TTM_CACHE_DIR``, else ``~/.cache/train_track_monitor``; a
  folder that cannot be written only costs the rebuild (``stats.errors``).

``stats`` counts builds, hits and rejected files (tests count builds).
"""
from __future__ import annotations

import dataclasses
import json
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from .. import __version__

try:     # CPython's own SHA-256 (3.10, 3.11; _sha2 from 3.12): hashlib loads OpenSSL, 6-12 ms of a start,
    from _sha256 import sha256          # for the key's parts and one file (~0.1-0.2 MB: ~1 ms here, 0.1 in OpenSSL)
except ImportError:  # pragma: no cover - another Python
    try:
        from _sha2 import sha256
    except ImportError:
        from hashlib import sha256

MAGIC = b"TTM-MODEL-CACHE 2 "
SUFFIX = ".ttm"                         # format 1 was .npz (another name: the two never overwrite each other)
MAX_FILES = 64                          # oldest entries beyond this are removed


@dataclass
class CacheStats:
    builds: int = 0                     # models built (cache miss, corrupt file, or no cache)
    hits: int = 0                       # models loaded and verified
    rejected: int = 0                   # files that failed verification (rebuilt)
    errors: int = 0                     # cache folder or file not writable


stats = CacheStats()


def cache_dir() -> Path:
    env = os.environ.get("TTM_CACHE_DIR")
    return Path(env) if env else Path.home() / ".cache" / "train_track_monitor"


def _canon(obj: Any, put: Callable[[bytes], None], files: dict[str, bytes | None], depth: int = 0) -> None:
    """Feed a canonical, type-tagged form of ``obj`` to ``put``; ``files``: each string's
    content digest where it names an existing file (None where not), looked up once."""
    if depth > 12:
        raise ValueError("model cache key: object nested too deeply")
    if obj is None or isinstance(obj, (bool, int, str)):
        digest = _file_digest(obj, files) if isinstance(obj, str) else None
        if digest is not None:
            put(b"file:" + digest)
        else:
            put(f"{type(obj).__name__}:{obj!r};".encode())
    elif isinstance(obj, float):
        put(f"float:{obj!r};".encode())
    elif isinstance(obj, Path):
        _canon(str(obj), put, files, depth + 1)
    elif isinstance(obj, np.ndarray):
        a = np.ascontiguousarray(obj)
        put(f"nd:{a.dtype.str}:{a.shape};".encode())
        put(a.tobytes() if a.dtype != object else repr(a.tolist()).encode())
    elif isinstance(obj, np.generic):
        _canon(obj.item(), put, files, depth + 1)
    elif isinstance(obj, (list, tuple)):
        put(f"{type(obj).__name__}[{len(obj)}]".encode())
        for x in obj:
            _canon(x, put, files, depth + 1)
    elif isinstance(obj, dict):
        put(f"dict[{len(obj)}]".encode())
        for k in sorted(obj, key=repr):
            _canon(k, put, files, depth + 1)
            _canon(obj[k], put, files, depth + 1)
    elif dataclasses.is_dataclass(obj):
        put(f"dc:{type(obj).__qualname__}".encode())
        _canon({f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}, put, files, depth + 1)
    elif hasattr(obj, "__dict__"):
        put(f"obj:{type(obj).__qualname__}".encode())
        _canon(vars(obj), put, files, depth + 1)
    else:
        put(f"{type(obj).__qualname__}:{obj!r};".encode())


def _file_digest(text: str, files: dict[str, bytes | None]) -> bytes | None:
    """The SHA-256 of the file ``text`` names, None where it names none (a short,
    non-empty string only); each string is looked up once per key."""
    if not text or len(text) >= 4096:
        return None
    if text not in files:
        files[text] = sha256(Path(text).read_bytes()).digest() if _is_file(text) else None
    return files[text]


def _is_file(text: str) -> bool:
    try:
        return os.path.isfile(text)
    except (OSError, ValueError):
        return False


def model_key(inputs: dict[str, Any]) -> str:
    """The cache key of a model built from ``inputs`` (the builder's arguments)."""
    parts = [f"train_track_monitor {__version__};".encode()]
    _canon(inputs, parts.append, {})
    return sha256(b"".join(parts)).hexdigest()    # the digest of the parts fed one by one


ALIGN = 64                              # each array's offset in the payload


def _encode(key: str, arrays: dict[str, np.ndarray], meta: dict) -> bytes:
    index, raw, at = [], [], 0
    for name, arr in arrays.items():
        a = np.ascontiguousarray(arr)
        if a.dtype.hasobject:
            raise ValueError(f"model cache: {name} holds Python objects")
        index.append([name, a.dtype.str, list(a.shape), at])
        pad = -a.nbytes % ALIGN
        raw += [a.tobytes(), bytes(pad)]
        at += a.nbytes + pad
    head = json.dumps({"key": key, "meta": {"key": key, **meta}, "arrays": index}).encode()
    head += b" " * (-(8 + len(head)) % ALIGN)          # JSON allows the padding
    payload = len(head).to_bytes(8, "little") + head + b"".join(raw)
    return MAGIC + sha256(payload).hexdigest().encode() + b"\n" + payload


def _decode(key: str, blob: bytes) -> tuple[dict[str, np.ndarray], dict] | None:
    """The arrays and metadata of a cache file, or None when it does not verify."""
    head, sep, payload = blob.partition(b"\n")
    if not sep or not head.startswith(MAGIC) or head[len(MAGIC):] != sha256(payload).hexdigest().encode():
        return None
    try:
        n = int.from_bytes(payload[:8], "little")
        index = json.loads(payload[8:8 + n])
        if index["key"] != key:
            return None
        body = memoryview(payload)[8 + n:]
        arrays = {}
        for name, dtype, shape, at in index["arrays"]:
            dt = np.dtype(dtype)
            count = int(np.prod(shape, dtype=np.int64))
            if dt.hasobject or at < 0 or at + count * dt.itemsize > len(body):
                return None
            arrays[name] = np.frombuffer(body, dt, count, at).reshape(shape).copy()   # writable, its own
        return arrays, index["meta"]
    except Exception:  # noqa: BLE001 - unreadable payload: rebuild
        return None


def cached(inputs: dict[str, Any], build: Callable[[], tuple[dict[str, np.ndarray], dict]]
           ) -> tuple[dict[str, np.ndarray], dict]:
    """``build()`` → (arrays, JSON-able metadata), from the cache when a verified entry
    for ``inputs`` exists; otherwise built and stored."""
    key = model_key(inputs)
    folder = cache_dir()
    path = folder / f"model-{key[:32]}{SUFFIX}"
    try:
        blob = path.read_bytes()
    except OSError:
        blob = None
    if blob is not None:
        got = _decode(key, blob)
        if got is not None:
            stats.hits += 1
            return got
        stats.rejected += 1
    stats.builds += 1
    arrays, meta = build()
    try:
        blob = _encode(key, arrays, meta)
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".model-", suffix=".tmp", dir=folder)
        with os.fdopen(fd, "wb") as fh:
            fh.write(blob)
        os.replace(tmp, path)                       # atomic: a reader never sees half a file
        _prune(folder)
    except (OSError, ValueError):                   # not writable, or an array of objects: not stored
        stats.errors += 1
    return arrays, meta


def _prune(folder: Path) -> None:
    files = sorted(folder.glob(f"model-*{SUFFIX}"), key=lambda p: p.stat().st_mtime, reverse=True)
    for old in files[MAX_FILES:]:
        old.unlink(missing_ok=True)


def estimator_model(inputs: dict[str, Any], vehicle, modes: int | None, fs_Hz: float, cfg,
                    with_fidelity: bool = False):
    """(discrete FOH model, number of states, steady-state DKF gains or None, meta) of
    ``build_estimator``, through the cache; ``inputs`` are its arguments, ``vehicle`` the
    (track-coupled) vehicle; ``meta['fidelity']`` the reduced model's, when asked for."""
    from ..model.modal import fidelity, reduced_model
    from ..model.statespace import DiscreteModel, continuous_model, discretise
    from .dkf import steady_state_gains

    fields = ("Phi", "Gamma", "C", "D", "Gamma2")

    def build():
        full = continuous_model(vehicle)
        ss = full if modes is None else reduced_model(vehicle, full, modes)[0]
        model = discretise(ss, 1.0 / fs_Hz, cfg.discretisation)
        arrays = {f"model_{k}": getattr(model, k) for k in fields}
        if cfg.method == "dkf":
            arrays.update({f"gain_{k}": v for k, v in steady_state_gains(model, cfg.dkf).items()})
        meta = {"states": ss.n_states, "dt": model.dt, "method": model.method, "n_physical": model.n_physical}
        if with_fidelity:
            meta["fidelity"] = fidelity(full, ss)
        return arrays, meta

    arrays, meta = cached({**inputs, "vehicle": vehicle, "config": cfg, "with_fidelity": with_fidelity}, build)
    model = DiscreteModel(*(arrays[f"model_{k}"] for k in fields[:4]), meta["dt"], meta["method"],
                          arrays["model_Gamma2"], meta.get("n_physical"))
    gains = {k[5:]: v for k, v in arrays.items() if k.startswith("gain_")} or None
    return model, int(meta["states"]), gains, meta
