"""The fleet job on Dask: a LocalCluster, a `dask scheduler` + 2 `dask worker` processes on 127.0.0.1,
a worker killed mid-job, bad bags among good ones, resume; then `map` on the result.

One small simulated fleet (1 km, 6 runs over six months, with the growing weld, the roughening segment
and the repaired weld) plus two bad bags is shared by the module.
"""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from fleet_util import SMALL, make_fleet, runs_without_processing, store_files
from train_track_monitor.cli import main
from train_track_monitor.fleet import store as st
from train_track_monitor.fleet.job import run_fleet
from train_track_monitor.fleet.simfleet import true_chainage

ONE_THREAD = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    root = tmp_path_factory.mktemp("fleet")
    good, bad, truth = make_fleet(root)
    store = root / "store_local"
    # bad bags in the middle of the list: they must not stop the others
    res = run_fleet(good[:3] + bad + good[3:], store, SMALL.line, workers=2)
    return {"root": root, "good": good, "bad": bad, "truth": truth, "store": store, "res": res}


def test_local_cluster_processes_good_bags_and_reports_bad_ones(fleet):
    res = fleet["res"]
    assert len(res.ok) == len(fleet["good"]) and len(res.failed) == 2 and res.workers == 2
    runs = pq.read_table(fleet["store"] / "runs.parquet").to_pylist()
    failed = {r["bag"]: r["reason"] for r in runs if r["status"] == "failed"}
    assert "not an MCAP file" in failed[fleet["bad"][0]]
    assert "alignment needs" in failed[fleet["bad"][1]]                  # cut to 10 %: too short to align
    assert all("\n" not in r for r in failed.values())
    assert sum(r["is_reference"] for r in runs if r["status"] == "ok") == 1
    assert runs[0]["bag"] == fleet["good"][0]                             # the survey run is the first


def test_alignment_error_against_the_truth(fleet):
    truth = {r["bag"]: r for r in fleet["truth"]["runs"]}
    store = fleet["store"]
    errs = []
    for r in pq.read_table(store / "runs.parquet").to_pylist():
        if r["status"] != "ok":
            continue
        x_al = pq.read_table(st.partition(store, "profile", SMALL.line, r["run_id"]) / st.PART,
                             columns=["chainage_m"]).column(0).to_numpy()
        x_odom = (x_al - r["offset_m"]) / r["scale"]
        errs.append(np.abs(x_al - true_chainage(x_odom, truth[Path(r["bag"]).name])))
    errs = np.concatenate(errs)
    assert np.median(errs) <= 0.05 and errs.max() <= 0.2, (np.median(errs), errs.max())


def test_resume_skips_finished_runs_and_overwrite_redoes_them(fleet, tmp_path):
    store = tmp_path / "store"
    good = fleet["good"]
    first = run_fleet(good[:4], store, SMALL.line, workers=1)
    stamps = {r["run_id"]: r["processed_at"] for r in pq.read_table(store / "runs.parquet").to_pylist()}
    again = run_fleet(good, store, SMALL.line, workers=1)                  # the interrupted job, resumed
    assert sorted(again.skipped) == sorted(r["run_id"] for r in first.ok)
    assert len(again.ok) == len(good) - 4
    runs = pq.read_table(store / "runs.parquet").to_pylist()
    assert all(r["processed_at"] == stamps[r["run_id"]] for r in runs if r["run_id"] in stamps)
    assert store_files(store) == store_files(fleet["store"])               # the same as one job (bad bags aside)
    redo = run_fleet(good[4:], store, SMALL.line, workers=1, overwrite=True)
    assert len(redo.ok) == len(good) - 4 and not redo.skipped


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _dask(args: list[str], log: Path) -> subprocess.Popen:
    env = {**os.environ, **ONE_THREAD}
    dask = Path(sys.executable).with_name("dask")                        # the `dask` command of this venv
    return subprocess.Popen([str(dask), *args], env=env,
                            stdout=open(log, "w"), stderr=subprocess.STDOUT)


@pytest.fixture()
def cluster(tmp_path):
    """`dask scheduler` and two `dask worker` processes (no nanny: a killed worker stays dead)."""
    port = _port()
    addr = f"tcp://127.0.0.1:{port}"
    procs = [_dask(["scheduler", "--host", "127.0.0.1", "--port", str(port), "--dashboard-address", ":0"],
                   tmp_path / "scheduler.log")]
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            time.sleep(0.2)
        procs += [_dask(["worker", addr, "--nthreads", "1", "--no-nanny", "--host", "127.0.0.1",
                         "--dashboard-address", ":0", "--name", f"w{k}"], tmp_path / f"worker{k}.log")
                  for k in range(2)]
        from distributed import Client
        with Client(addr, timeout="30s") as c:
            c.wait_for_workers(2, timeout=60)
        yield addr, procs[1:]
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in procs:
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()


def _fleet_cli(bags: list[str], store: Path, addr: str, log: Path) -> subprocess.Popen:
    code = "import sys; from train_track_monitor.cli import main; sys.exit(main(sys.argv[1:]))"
    return subprocess.Popen([sys.executable, "-c", code, "fleet", *bags, "--store", str(store), "--line",
                             SMALL.line, "--scheduler", addr], stdout=open(log, "w"), stderr=subprocess.STDOUT,
                            env={**os.environ, **ONE_THREAD})


def test_scheduler_gives_the_same_store_and_survives_a_killed_worker(fleet, cluster, tmp_path):
    addr, workers = cluster
    bags = fleet["good"][:3] + fleet["bad"] + fleet["good"][3:]
    same = tmp_path / "store_sched"
    p = _fleet_cli(bags, same, addr, tmp_path / "fleet1.log")
    assert p.wait(timeout=240) == 0, (tmp_path / "fleet1.log").read_text()
    assert store_files(same) == store_files(fleet["store"])              # byte for byte
    assert runs_without_processing(same) == runs_without_processing(fleet["store"])

    killed = tmp_path / "store_kill"
    p = _fleet_cli(bags, killed, addr, tmp_path / "fleet2.log")
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(list(killed.glob("meta/line=*/run=*"))) < 2:
        time.sleep(0.05)
    assert p.poll() is None, "the job finished before a worker could be killed"
    workers[0].kill()                                                     # SIGKILL, mid-job
    assert p.wait(timeout=240) == 0, (tmp_path / "fleet2.log").read_text()
    assert workers[0].wait(timeout=10) != 0 and workers[1].poll() is None
    assert store_files(killed) == store_files(fleet["store"])
    assert not (killed / ".tmp").exists()


def test_map_flags_the_changes_and_nothing_else(fleet, tmp_path):
    out = tmp_path / "map"
    assert main(["map", "--store", str(fleet["store"]), "--line", SMALL.line, "--out", str(out)]) == 0
    assert {f.name for f in out.iterdir()} == {"quality_map.png", "fused_profile.png", "defect_growth.png",
                                               "worklist.csv", "worklist.md"}
    spec = fleet["truth"]["spec"]
    segs = pq.read_table(fleet["store"] / f"trend/line={SMALL.line}/segments.parquet").to_pylist()
    flagged = {(s["start_m"], s["rail"]) for s in segs if s["status"] in ("worsening", "over alert limit")}
    a, b = spec["segment_m"]
    assert flagged == {(a, "left"), (a, "right")}
    dfx = pq.read_table(fleet["store"] / f"trend/line={SMALL.line}/defects.parquet").to_pylist()
    weld = next(d for d in dfx if abs(d["chainage_m"] - spec["weld_at_m"]) < 1.0)
    rate = (spec["weld_mm"][1] - spec["weld_mm"][0]) / spec["days"] * 365.25 / 12
    assert weld["status"] == "growing" and weld["growth_mm_per_month"] == pytest.approx(rate, rel=0.2)
    gone = next(d for d in dfx if abs(d["chainage_m"] - spec["repaired_at_m"]) < 1.0)
    assert gone["status"] == "gone"
    others = [d for d in dfx if d is not weld and d is not gone]
    assert others and all(d["status"] in ("stable", "intermittent") for d in others)
    text = (out / "worklist.md").read_text()
    assert "weld growing" in text and "weld gone" in text and "track quality worsening" in text
    fused = pq.read_table(st.partition(fleet["store"], "fused", SMALL.line) / st.PART)
    assert fused.column("n_runs").to_numpy().max() == len(fleet["good"])
