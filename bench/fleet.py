"""Benchmark: the fleet layer (issue 16) on the simulated fleet.

    python bench/fleet.py [--runs 16] [--trains 16] [--length 5000] [--bags 200] [--bag-seconds 60]
                          [--skip-fleet] [--skip-throughput] [--work DIR]

1. Fleet (16 runs over the 5 km line, 2 % noise, six months, odometry ±5 m / ±0.5 %):
   - alignment: |aligned chainage − true chainage| over every profile point of every run
     (median, max);
   - fusion: short-band and D1 scores of the fused profile against the runs' mean truth,
     beside one run's (each run against its own day's truth; the mean over runs);
   - trend (`map`): the growing weld's rate against the truth, the worsening segment, the
     repaired weld, and every other segment and defect.
2. Throughput: N bags of 60 s (5 of every 100 corrupted), the same job with a 1-worker and a
   2-worker LocalCluster into fresh stores; bags/s and the ratio; the corrupt bags reported;
   peak RSS per worker for half the bags and for all of them.
"""
from __future__ import annotations

import argparse
import resource
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from train_track_monitor.evaluation.scoring import score_profile
from train_track_monitor.fleet import store as st
from train_track_monitor.fleet.align import line_grid_profile
from train_track_monitor.fleet.job import dask_client, run_fleet
from train_track_monitor.fleet.mapping import write_map
from train_track_monitor.fleet.simfleet import FleetSpec, line_track, simulate_fleet, true_chainage


def fleet_part(work: Path, runs: int, length_m: float, workers: int, trains: int) -> None:
    spec = FleetSpec(line="L1", length_m=length_m, runs=runs, noise_rel=(0.02, 0.02), trains=trains)
    bags = work / "fleet_bags"
    t0 = time.perf_counter()
    with dask_client(None, workers) as client:
        recs = simulate_fleet(spec, bags, client)
    t_sim = time.perf_counter() - t0
    store = work / "fleet_store"
    t0 = time.perf_counter()
    res = run_fleet(sorted(str(p) for p in bags.glob("run_*")), store, spec.line, workers=workers)
    t_job = time.perf_counter() - t0
    print(f"fleet: {runs} runs ({trains} trains) x {length_m:.0f} m simulated in {t_sim:.0f} s, "
          f"fleet job {t_job:.0f} s ({len(res.ok)} ok, {len(res.failed)} failed)")
    truth = {r["bag"]: r for r in recs}
    rows = [r for r in pq.read_table(store / "runs.parquet").to_pylist() if r["status"] == "ok"]
    errs, single = [], {"short": [], "D1": []}
    dx = 0.04
    mean_truth = {}
    for r in rows:
        t = pq.read_table(st.partition(store, "profile", spec.line, r["run_id"]) / st.PART)
        x_al = t.column("chainage_m").to_numpy()
        tr = truth[Path(r["bag"]).name]
        errs.append(np.abs(x_al - true_chainage((x_al - r["offset_m"]) / r["scale"], tr)))
        g, (left,), _ = line_grid_profile(x_al, [t.column("left_m").to_numpy()], dx)
        track = line_track(spec, tr["day"])
        sc = score_profile(g, left, g, track("left", g))
        for band in single:
            single[band].append(sc[band]["nrmse"])
        mean_truth[r["run_id"]] = (g, track("left", g))
    errs = np.concatenate(errs)
    print(f"alignment: chainage error median {np.median(errs) * 100:.2f} cm, max {errs.max() * 100:.2f} cm "
          f"(bars 5 cm, 20 cm); offsets {min(r['offset_m'] for r in rows):.2f}..{max(r['offset_m'] for r in rows):.2f}"
          f" m, scale errors {1e2 * (min(r['scale'] for r in rows) - 1):.3f}.."
          f"{1e2 * (max(r['scale'] for r in rows) - 1):.3f} %")
    fused = pq.read_table(st.partition(store, "fused", spec.line) / st.PART)
    xf, zf, n = (fused.column(c).to_numpy() for c in ("chainage_m", "left_m", "n_runs"))
    full = n == len(rows)
    xf, zf = xf[full], zf[full]
    truth_mean = np.mean([np.interp(xf, g, z) for g, z in mean_truth.values()], axis=0)
    sc = score_profile(xf, zf, xf, truth_mean)
    one = {b: float(np.mean(v)) for b, v in single.items()}
    print(f"fusion of {len(rows)} runs (left rail, where all runs overlap, {xf[-1] - xf[0]:.0f} m): short nrmse "
          f"{sc['short']['nrmse']:.4f} vs one run's {one['short']:.4f} "
          f"(ratio {sc['short']['nrmse'] / one['short']:.3f}, "
          f"bar 0.4); D1 corr {sc['D1']['corr']:.5f} (bar 0.998), nrmse {sc['D1']['nrmse']:.4f} vs one run's "
          f"{one['D1']:.4f}")
    t0 = time.perf_counter()
    files = write_map(store, spec.line, out=work / "map")
    print(f"map: {time.perf_counter() - t0:.1f} s -> {files[0].parent}")
    tr_dir = st.partition(store, "trend", spec.line)
    segs = pq.read_table(tr_dir / "segments.parquet").to_pylist()
    dfx = pq.read_table(tr_dir / "defects.parquet").to_pylist()
    flagged = sorted({(s["start_m"], s["rail"], s["status"]) for s in segs if s["status"] != "stable"})
    print(f"segments flagged: {flagged} (truth: {spec.segment_m[0]:.0f}-{spec.segment_m[1]:.0f} m, roughness "
          f"x{spec.roughening} over {spec.days:.0f} days)")
    for s in segs:
        if s["start_m"] == spec.segment_m[0]:
            print(f"  {s['start_m']:.0f} m {s['rail']}: {100 * s['rel_rate_per_year']:.1f} %/year "
                  f"(CI {100 * s['rel_rate_ci_lo_per_year']:.1f}..{100 * s['rel_rate_ci_hi_per_year']:.1f}; truth "
                  f"{100 * (spec.roughening - 1) * 365.25 / spec.days:.1f}), alert {s['alert_day']:.0f} d "
                  f"[{s['alert_day_earliest']:.0f}, {s['alert_day_latest']:.0f}]")
    rate = (spec.weld_mm[1] - spec.weld_mm[0]) / spec.days * 365.25 / 12
    for d in dfx:
        tag = "growing weld" if abs(d["chainage_m"] - spec.weld_at_m) < 1 else \
            "repaired weld" if abs(d["chainage_m"] - spec.repaired_at_m) < 1 else "other"
        if tag != "other" or d["status"] not in ("stable",):
            extra = f", {d['growth_mm_per_month']:.4f} mm/month vs truth {rate:.4f} " \
                    f"({100 * (d['growth_mm_per_month'] / rate - 1):+.1f} %)" if tag == "growing weld" else ""
            print(f"defect {d['chainage_m']:.1f} m {d['rail']} ({tag}): {d['status']}{extra}")
    print(f"other defects: {sum(1 for d in dfx if d['status'] == 'stable')} stable of {len(dfx)}")


def throughput_part(work: Path, n_bags: int, seconds: float, distinct: int) -> None:
    spec = FleetSpec(line="T1", length_m=5000.0, runs=distinct, duration_s=seconds, noise_rel=(0.01, 0.02),
                     days=30.0)
    src = work / "tp_src"
    t0 = time.perf_counter()
    with dask_client(None, 2) as client:
        simulate_fleet(spec, src, client)
    bags_dir = work / "tp_bags"
    bags = []
    for i in range(n_bags):                          # distinct bags (run ids) from a few simulations
        b = bags_dir / f"bag_{i:04d}"
        shutil.copytree(src / f"run_{i % distinct:03d}", b)
        with open(b / "metadata.yaml", "a") as fh:
            fh.write(f"# copy {i}\n")                # a YAML comment: a new content hash, the same data
        bags.append(str(b))
    bad = [bags[k] for k in range(7, n_bags, 20)]    # 5 of every 100: garbage instead of MCAP
    for b in bad:
        for f in Path(b).glob("*.mcap"):
            f.write_bytes(b"corrupt" * 1000)
    print(f"throughput: {n_bags} bags of {seconds:.0f} s ({distinct} distinct simulations, {len(bad)} corrupt) "
          f"made in {time.perf_counter() - t0:.0f} s")
    rates = {}
    for workers in (1, 2):
        store = work / f"tp_store_{workers}"
        shutil.rmtree(store, ignore_errors=True)
        rss = []
        with dask_client(None, workers) as client:
            for part in (bags[: n_bags // 2], bags):
                t0 = time.perf_counter()
                run_fleet(part, store, spec.line, client=client)
                dt = time.perf_counter() - t0
                rss.append(max(client.run(lambda: resource.getrusage(resource.RUSAGE_SELF).ru_maxrss).values()))
                if part is bags:
                    dt_all = dt
        runs = pq.read_table(store / "runs.parquet").to_pylist()
        failed = [r for r in runs if r["status"] == "failed"]
        rates[workers] = (n_bags - n_bags // 2) / dt_all
        print(f"  {workers} worker(s): second half ({n_bags - n_bags // 2} bags) in {dt_all:.1f} s = "
              f"{rates[workers]:.2f} bags/s; {sum(r['status'] == 'ok' for r in runs)} ok, {len(failed)} failed "
              f"({', '.join(sorted({r['reason'].split(': ')[-1][:50] for r in failed}))}); peak RSS per worker after "
              f"{n_bags // 2} bags {rss[0] / 1024:.0f} MB, after {n_bags} {rss[1] / 1024:.0f} MB")
        assert {r["bag"] for r in failed} == set(bad)
    print(f"throughput ratio 2 workers / 1 worker: {rates[2] / rates[1]:.2f} (bar 1.6)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=16)
    ap.add_argument("--length", type=float, default=5000.0)
    ap.add_argument("--bags", type=int, default=200)
    ap.add_argument("--bag-seconds", type=float, default=60.0)
    ap.add_argument("--distinct", type=int, default=8, help="distinct simulations behind the throughput bags")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--trains", type=int, default=16, help="distinct trains among the fleet runs (default 16)")
    ap.add_argument("--skip-fleet", action="store_true")
    ap.add_argument("--skip-throughput", action="store_true")
    ap.add_argument("--work", help="work folder (default: a temporary one, removed)")
    a = ap.parse_args()
    work = Path(a.work) if a.work else Path(tempfile.mkdtemp(prefix="ttm-bench-fleet-"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        if not a.skip_fleet:
            fleet_part(work, a.runs, a.length, a.workers, a.trains)
        if not a.skip_throughput:
            throughput_part(work, a.bags, a.bag_seconds, a.distinct)
    finally:
        if not a.work:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
