"""The fleet store: a versioned Parquet dataset (docs/fleet_store.md is its contract).

    STORE/_schema.json                              {"name": ..., "version": SCHEMA_VERSION}
    STORE/runs.parquet                              one row per run (rebuilt from meta/)
    STORE/meta/line=L/run=R/part-0.parquet          the run's row: its commit record, written last
    STORE/profile/line=L/run=R/part-0.parquet       chainage_m (aligned), left_m, right_m, *_sigma_m
    STORE/defects/line=L/run=R/part-0.parquet       defects.csv columns, chainage aligned (+ odom_chainage_m)
    STORE/quality/line=L/run=R/part-0.parquet       quality.csv columns, start/end aligned (+ odom_*)
    STORE/segments/line=L/run=R/part-0.parquet      the quality index on the line's fixed segments
    STORE/reference/line=L/part-0.parquet           the line's chainage reference (a run's profile)
    STORE/fused/line=L/part-0.parquet               the fused profile (profile columns + n_runs)
    STORE/trend/line=L/{segments,defects,quality_time}.parquet   written by ``map``

A run is in the store when its meta partition is. ``commit_run`` writes every
partition of a run into a temporary folder first and renames them into place,
meta last: a reader never sees half a run, a task killed mid-way leaves only
a temporary folder (removed by the next job) or data partitions without meta
(orphans, removed by the next job and redone).
"""
from __future__ import annotations

import json
import os
import re
import shutil
import uuid
from pathlib import Path

import duckdb
import pyarrow as pa
import pyarrow.parquet as pq

SCHEMA_NAME = "train_track_monitor fleet store"
SCHEMA_VERSION = 1
RUN_TABLES = ("profile", "defects", "quality", "segments")
PART = "part-0.parquet"
LINE_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")

# runs.parquet: column → Arrow type (the interface; docs/fleet_store.md)
RUN_SCHEMA = pa.schema([
    ("run_id", pa.string()), ("bag", pa.string()), ("line", pa.string()), ("status", pa.string()),
    ("reason", pa.string()), ("start_time", pa.timestamp("us", tz="UTC")), ("duration_s", pa.float64()),
    ("chainage_from_m", pa.float64()), ("chainage_to_m", pa.float64()), ("offset_m", pa.float64()),
    ("scale", pa.float64()), ("align_residual_m", pa.float64()), ("align_windows", pa.int64()),
    ("odom_chainage_from_m", pa.float64()), ("odom_chainage_to_m", pa.float64()), ("train", pa.string()),
    ("vehicle", pa.string()), ("speed_min_kmh", pa.float64()), ("speed_max_kmh", pa.float64()),
    ("fs_Hz", pa.float64()), ("input", pa.string()), ("truncated", pa.bool_()), ("input_faults", pa.string()),
    ("profile_points", pa.int64()),
    ("defects", pa.int64()), ("is_reference", pa.bool_()),
    # run metadata of the processing itself (differs between two runs of the same job)
    ("worker", pa.string()), ("task_s", pa.float64()), ("processed_at", pa.timestamp("us", tz="UTC")),
])
PROCESSING_COLUMNS = ("worker", "task_s", "processed_at")
WRITE_OPTIONS = {"compression": "zstd", "write_statistics": True}


class StoreError(ValueError):
    """A folder that is not a fleet store of this version, or a bad line name."""


def check_line(line: str) -> str:
    if not LINE_RE.match(line or ""):
        raise StoreError(f"line id {line!r}: use letters, digits, '_', '-', '.' (at most 64)")
    return line


def open_store(path: str | Path, create: bool = False) -> Path:
    """The store at ``path``; ``create`` makes a new one in a missing or empty folder."""
    p = Path(path)
    marker = p / "_schema.json"
    if marker.is_file():
        try:
            info = json.loads(marker.read_text())
        except ValueError as exc:
            raise StoreError(f"{marker}: not JSON ({exc})") from exc
        if info.get("name") != SCHEMA_NAME or info.get("version") != SCHEMA_VERSION:
            raise StoreError(f"{p}: store schema {info.get('name')!r} v{info.get('version')}, this program "
                             f"reads v{SCHEMA_VERSION} (see docs/fleet_store.md)")
        return p
    if not create:
        raise StoreError(f"{p} is not a fleet store (no _schema.json)")
    if p.exists() and (not p.is_dir() or any(p.iterdir())):
        raise StoreError(f"{p} exists and is not a fleet store")
    p.mkdir(parents=True, exist_ok=True)
    write_json_atomic(marker, {"name": SCHEMA_NAME, "version": SCHEMA_VERSION})
    return p


def write_json_atomic(path: Path, obj) -> None:
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}")
    tmp.write_text(json.dumps(obj, indent=2, sort_keys=True) + "\n")
    os.replace(tmp, path)


def write_table_atomic(table: pa.Table, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}")
    pq.write_table(table, tmp, **WRITE_OPTIONS)
    os.replace(tmp, path)


def partition(store: str | Path, kind: str, line: str, run_id: str | None = None) -> Path:
    p = Path(store) / kind / f"line={line}"
    return p if run_id is None else p / f"run={run_id}"


def normalise_run_row(row: dict) -> dict:
    """A run row with every column of RUN_SCHEMA (missing ones None), times as UTC timestamps."""
    out = {c: row.get(c) for c in RUN_SCHEMA.names}
    if row.get("start_time_ns") is not None:
        out["start_time"] = int(row["start_time_ns"])
    if row.get("processed_at_ns") is not None:
        out["processed_at"] = int(row["processed_at_ns"])
    return out


def row_table(rows: list[dict]) -> pa.Table:
    """Run rows (times as int ns since the epoch) as a table of RUN_SCHEMA (times in µs)."""
    cols = {f.name: pa.array([None if r.get(f.name) is None else int(r[f.name]) // 1000 for r in rows],
                             pa.int64()).cast(f.type)
            if pa.types.is_timestamp(f.type) else pa.array([r.get(f.name) for r in rows], f.type)
            for f in RUN_SCHEMA}
    return pa.table(cols, schema=RUN_SCHEMA)


def commit_run(store: str | Path, line: str, run_id: str, tables: dict[str, pa.Table], row: dict) -> None:
    """Write a run's partitions atomically (see the module docstring); replaces an older copy."""
    store = Path(store)
    tmp = store / ".tmp" / f"{run_id}.{uuid.uuid4().hex}"
    for kind, table in tables.items():
        if kind not in RUN_TABLES:
            raise ValueError(f"unknown run table {kind!r}")
        (tmp / kind).mkdir(parents=True)
        pq.write_table(table, tmp / kind / PART, **WRITE_OPTIONS)
    (tmp / "meta").mkdir(parents=True)
    pq.write_table(row_table([normalise_run_row(row)]), tmp / "meta" / PART, **WRITE_OPTIONS)
    _remove(partition(store, "meta", line, run_id))        # an older copy stops counting first
    for kind in RUN_TABLES:
        _remove(partition(store, kind, line, run_id))
    for kind in [*tables, "meta"]:                         # meta last: the run's commit
        dest = partition(store, kind, line, run_id)
        dest.parent.mkdir(parents=True, exist_ok=True)
        os.rename(tmp / kind, dest)
    shutil.rmtree(tmp, ignore_errors=True)


def _remove(path: Path) -> None:
    if path.exists():
        shutil.rmtree(path)


def committed_runs(store: str | Path) -> dict[str, dict]:
    """run_id → row of every committed run (from meta/)."""
    files = sorted(Path(store).glob(f"meta/line=*/run=*/{PART}"))
    if not files:
        return {}
    rows = pq.ParquetDataset(files, schema=RUN_SCHEMA, partitioning=None).read().to_pylist()
    return {r["run_id"]: r for r in rows}


def clean(store: str | Path) -> list[Path]:
    """Remove what an interrupted job left: temporary folders and data partitions without meta."""
    store = Path(store)
    removed = []
    if (store / ".tmp").exists():
        removed.append(store / ".tmp")
        shutil.rmtree(store / ".tmp")
    for kind in RUN_TABLES:
        for d in store.glob(f"{kind}/line=*/run=*"):
            line, run = d.parent.name[5:], d.name[4:]
            if not partition(store, "meta", line, run).is_dir():
                shutil.rmtree(d)
                removed.append(d)
    return removed


def remove_run(store: str | Path, line: str, run_id: str) -> None:
    for kind in ("meta", *RUN_TABLES):
        _remove(partition(store, kind, line, run_id))


def write_runs(store: str | Path) -> pa.Table:
    """Rebuild STORE/runs.parquet from the meta partitions (sorted by line, start time, run id)."""
    rows = sorted(committed_runs(store).values(),
                  key=lambda r: (r["line"], r["start_time"] is None, r["start_time"] or 0, r["run_id"]))
    table = pa.Table.from_pylist(rows, schema=RUN_SCHEMA) if rows else RUN_SCHEMA.empty_table()
    write_table_atomic(table, Path(store) / "runs.parquet")
    return table


def query(store: str | Path, sql: str, params: list | None = None) -> pa.Table:
    """A DuckDB query over the store; the views runs, meta, profile, defects, quality, segments,
    fused and reference exist where the store has files for them (hive columns line, run)."""
    con = connect(store)
    try:
        return con.sql(sql, params=params or None).to_arrow_table()
    finally:
        con.close()


def connect(store: str | Path) -> duckdb.DuckDBPyConnection:
    store = Path(store)
    con = duckdb.connect()
    con.execute("SET threads TO 1")
    if (store / "runs.parquet").is_file():
        con.execute(f"CREATE VIEW runs AS SELECT * FROM read_parquet('{_sql_path(store / 'runs.parquet')}')")
    for kind in ("meta", *RUN_TABLES):
        if any(store.glob(f"{kind}/line=*/run=*/{PART}")):
            con.execute(f"CREATE VIEW {kind} AS SELECT * FROM read_parquet("
                        f"'{_sql_path(store)}/{kind}/line=*/run=*/*.parquet', hive_partitioning = true, "
                        f"union_by_name = true)")
    for kind in ("fused", "reference"):
        if any(store.glob(f"{kind}/line=*/{PART}")):
            con.execute(f"CREATE VIEW {kind} AS SELECT * FROM read_parquet("
                        f"'{_sql_path(store)}/{kind}/line=*/*.parquet', hive_partitioning = true)")
    return con


def _sql_path(p: Path) -> str:
    return str(p.resolve()).replace("'", "''")
