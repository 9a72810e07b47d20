"""Shared by the fleet tests: a small simulated fleet, bad bags, store comparison."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import pyarrow.parquet as pq

from train_track_monitor.fleet import store as st
from train_track_monitor.fleet.simfleet import FleetSpec, simulate_fleet

# a 1 km line, 6 runs over six months: the three changes, alignment windows, five 200 m segments
SMALL = FleetSpec(line="T1", length_m=1000.0, runs=6, days=180.0, seed=11, static_welds=3)


def make_fleet(root: Path) -> tuple[list[str], list[str], dict]:
    """(good bags, bad bags, truth): the simulated runs plus a bag that is not MCAP and one cut to 10 %."""
    bags = root / "bags"
    simulate_fleet(SMALL, bags)
    truth = json.loads((bags / "fleet_truth.json").read_text())
    good = sorted(str(p) for p in bags.glob("run_*"))
    bad_dir = root / "bad"
    garbage = bad_dir / "garbage"
    shutil.copytree(good[1], garbage)
    for f in garbage.glob("*.mcap"):
        f.write_bytes(b"this is not an mcap file" * 100)
    cut = bad_dir / "cut"
    shutil.copytree(good[2], cut)
    for f in cut.glob("*.mcap"):
        data = f.read_bytes()
        f.write_bytes(data[: len(data) // 10])
    (cut / "metadata.yaml").unlink()
    return good, [str(garbage), str(cut)], truth


def store_files(store: Path) -> dict[str, bytes]:
    """Every data file of a store by relative path, without the run metadata (meta/, runs.parquet)."""
    out = {}
    for f in sorted(store.rglob("*.parquet")):
        rel = f.relative_to(store).as_posix()
        if rel.startswith(("meta/", "map/", "trend/")) or rel == "runs.parquet":
            continue
        out[rel] = f.read_bytes()
    return out


def runs_without_processing(store: Path) -> list[dict]:
    t = pq.read_table(store / "runs.parquet")
    return t.drop_columns(list(st.PROCESSING_COLUMNS)).to_pylist()
