"""One bag → one run's tables, with the existing estimate pipeline in-process.

This is also the fleet's one adapter to the rest of the package: every import
of project code used by ``fleet/`` is here (the other fleet modules take
these names from this module), so a move of the pipeline is a one-file fix.

``process_bag`` is what a Dask task runs. It never raises for bad input: a
bag that cannot be read, is too short, or does not match the line comes back
as a failed run with a one-line reason. The tables are written by
``store.commit_run`` (temp dir + rename), so a worker that dies leaves no
half-written partition.
"""
from __future__ import annotations

import hashlib
import json
import os
import socket
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv

# --- the pipeline's modules: the one place to fix when they move ---------------------------------------
from ..pipeline.errors import UsageError  # noqa: F401  (re-exported)
from ..pipeline.estimate import _faults as input_faults  # the counters estimate's summary.json reports
from ..pipeline.estimate import feed_recording, write_defects_csv, write_quality_csv
from ..pipeline.progress import Progress  # noqa: F401  (re-exported)
from ..pipeline.recording import DEFAULT_START_NS, load_recording, write_run_bag  # noqa: F401  (re-exported)
# --- core modules
from ..detection.quality import QualityConfig, quality_of
from ..estimation.setup import build_estimator, load_params
from ..estimation.streaming import ProfileBlock
from ..io.bags import BagError
from ..io.yamlio import load_yaml
from ..sim.simulation import KMH
# -------------------------------------------------------------------------------------------------------

from . import store as st
from .align import AlignError, Reference, align_profile, line_grid_profile

MIN_PROFILE_M = 150.0          # a shorter profile cannot be aligned (three 100 m windows at 50 m hop)
SIM_CUSTOM_KEY = "train_track_monitor/simulation"


def run_id_of(bag: str | Path) -> str:
    """A run's id from its bag's content (file names, sizes and bytes): the same bag gives the
    same id wherever it is stored; a changed (e.g. recovered) bag gives a new one."""
    p = Path(bag)
    files = sorted(f for f in p.rglob("*") if f.is_file()) if p.is_dir() else [p]
    h = hashlib.sha256()
    for f in files:
        h.update(f.relative_to(p).as_posix().encode() if p.is_dir() else f.name.encode())
        with open(f, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                h.update(chunk)
    stem = "".join(c if c.isalnum() or c in "-_." else "_" for c in p.name)[:40] or "bag"
    return f"{stem}-{h.hexdigest()[:10]}"


def bag_info(bag: Path) -> dict:
    """Train and line a bag declares (metadata.yaml custom data of ``simulate-fleet``), if any."""
    try:
        info = load_yaml((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        sim = json.loads((info.get("custom_data") or {}).get(SIM_CUSTOM_KEY, "{}"))
    except (OSError, ValueError, KeyError, TypeError, AttributeError):   # no or odd metadata: nothing declared
        return {}
    return dict(sim.get("fleet") or {})


def estimate_tables(bag: Path, params: str | None = None, modes: int | None = 16) -> tuple[ProfileBlock, dict,
                                                                                           pa.Table, pa.Table]:
    """The estimator over one bag, as the ``estimate`` command runs it; the defects and quality
    segments come back as tables with exactly the columns of defects.csv and quality.csv (they are
    written by the same writers and read back by name, so columns added there pass through)."""
    rec = load_recording(bag)
    cfg = load_params(params)
    veh, est, info = build_estimator(None, modes, rec.fs_Hz, cfg)
    prof = ProfileBlock.concat(feed_recording(rec, est))
    with tempfile.TemporaryDirectory(prefix="ttm-fleet-") as tmp:
        write_defects_csv(Path(tmp) / "defects.csv", prof.defects)
        write_quality_csv(Path(tmp) / "quality.csv", prof.quality)
        defects = _read_csv(Path(tmp) / "defects.csv")
        quality = _read_csv(Path(tmp) / "quality.csv")
    speed = rec.odom_speed_mps
    meta = {"start_time_ns": int(rec.stamps_ns[0]), "duration_s": rec.duration_s, "fs_Hz": rec.fs_Hz,
            "input": rec.input_form, "truncated": bool(rec.truncated), "notes": list(rec.notes),
            "speed_min_kmh": float(speed.min() / KMH) if speed.size else float("nan"),
            "speed_max_kmh": float(speed.max() / KMH) if speed.size else float("nan"),
            "vehicle": veh.name, "estimator": info["model"], "dx_m": cfg.dx_m,
            "input_faults": json.dumps(input_faults(est), sort_keys=True),
            "quality_segment_m": cfg.quality.segment_m or QualityConfig.segment_m}
    return prof, meta, defects, quality


def _read_csv(path: Path) -> pa.Table:
    """A CSV of the estimate with its own header; rail/kind/level stay strings."""
    text = path.read_text()
    header = text.splitlines()[0].split(",")
    strings = {c: pa.string() for c in header if c in ("rail", "kind", "level")}
    if text.count("\n") <= 1:  # header only: an empty table with the header's columns
        return pa.table({c: pa.array([], strings.get(c, pa.float64())) for c in header})
    return pacsv.read_csv(path, convert_options=pacsv.ConvertOptions(column_types=strings))


def process_bag(bag: str, run_id: str, line: str, store: str, reference: Reference | None,
                params: str | None = None) -> dict:
    """One Dask task: estimate, align to the line's reference (or become it), commit the run's
    partitions atomically; returns the run's row of runs.parquet. Never raises for bad input."""
    t0 = time.perf_counter()
    base = {"run_id": run_id, "bag": str(bag), "line": line, "worker": f"{socket.gethostname()}:{os.getpid()}"}
    try:
        declared = bag_info(Path(bag))
        prof, meta, defects, quality = estimate_tables(Path(bag), params)
        if prof.x_m.size < 2 or prof.x_m[-1] - prof.x_m[0] < MIN_PROFILE_M:
            raise ValueError(f"profile is {0 if prof.x_m.size < 2 else prof.x_m[-1] - prof.x_m[0]:.0f} m long, "
                             f"alignment needs {MIN_PROFILE_M:.0f} m")
        if reference is None:
            offset, scale, resid, windows = 0.0, 1.0, 0.0, 0
        else:
            al = align_profile(prof.x_m, prof.left_m, prof.right_m, reference)
            offset, scale, resid, windows = al.offset_m, al.scale, al.residual_m, al.windows
        x_al = offset + scale * prof.x_m
        tables = {"profile": pa.table({"chainage_m": x_al, "left_m": prof.left_m, "right_m": prof.right_m,
                                       "left_sigma_m": prof.left_sigma_m, "right_sigma_m": prof.right_sigma_m}),
                  "defects": _aligned(defects, ["chainage_m"], offset, scale),
                  "quality": _aligned(quality, ["start_m", "end_m"], offset, scale),
                  "segments": _segments(x_al, prof, meta["dx_m"], meta["quality_segment_m"])}
        row = {**base, "status": "ok", "reason": "; ".join(meta["notes"]),
               "start_time_ns": meta["start_time_ns"], "duration_s": meta["duration_s"],
               "chainage_from_m": float(x_al[0]), "chainage_to_m": float(x_al[-1]),
               "offset_m": offset, "scale": scale, "align_residual_m": resid, "align_windows": windows,
               "odom_chainage_from_m": float(prof.x_m[0]), "odom_chainage_to_m": float(prof.x_m[-1]),
               "train": str(declared.get("train", "")), "vehicle": meta["vehicle"],
               "speed_min_kmh": meta["speed_min_kmh"], "speed_max_kmh": meta["speed_max_kmh"],
               "fs_Hz": meta["fs_Hz"], "input": meta["input"], "truncated": meta["truncated"],
               "input_faults": meta["input_faults"],
               "profile_points": int(prof.x_m.size), "defects": int(defects.num_rows),
               "is_reference": reference is None}
    except (BagError, ValueError, AlignError, OSError) as exc:
        tables, row = {}, {**base, "status": "failed", "reason": _one_line(exc)}
    except Exception as exc:  # noqa: BLE001 - an unexpected failure of one bag must not stop the fleet
        tables, row = {}, {**base, "status": "failed", "reason": f"internal error: {type(exc).__name__}: "
                                                                 f"{_one_line(exc)}"}
    row["task_s"] = time.perf_counter() - t0
    row["processed_at_ns"] = time.time_ns()
    st.commit_run(store, line, run_id, tables, row)
    return st.normalise_run_row(row)


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


def _aligned(table: pa.Table, columns: list[str], offset: float, scale: float) -> pa.Table:
    """A run table with its chainage columns mapped to the line (aligned = offset + scale × odometry);
    the odometry chainage is kept beside as odom_<column>."""
    for c in columns:
        if c in table.column_names:
            x = table.column(c).to_numpy(zero_copy_only=False).astype(float)
            table = table.set_column(table.column_names.index(c), c, pa.array(offset + scale * x))
            table = table.append_column(f"odom_{c}", pa.array(x))
    return table


def _segments(x_al: np.ndarray, prof: ProfileBlock, dx_m: float, segment_m: float) -> pa.Table:
    """The quality index on the line's fixed segments [k·L, (k+1)·L) of aligned chainage (the run's
    own quality.csv segments are on its odometry chainage): the series the trend is fitted to."""
    g, (left, right), valid = line_grid_profile(x_al, [prof.left_m, prof.right_m], dx_m)
    segs = []
    if valid.all() and g.size > 100:
        segs = quality_of(g, left, right, dx_m, segment_m)
    else:  # a profile with holes: each contiguous piece on its own
        cuts = np.flatnonzero(~valid)
        for a, b in zip(np.r_[0, cuts], np.r_[cuts, g.size]):
            if b - a > 100:
                segs += quality_of(g[a:b], left[a:b], right[a:b], dx_m, segment_m)
    cols = ("start_m", "end_m", "left_sd_mm", "right_sd_mm", "coverage", "complete")
    return pa.table({c: pa.array([s[c] for s in segs], pa.bool_() if c == "complete" else pa.float64())
                     for c in cols})
