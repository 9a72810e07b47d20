"""The ``fleet``, ``map`` and ``simulate-fleet`` sub-commands (argparse only; the work is in fleet/)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Callable


def add_fleet_commands(sub, positive: Callable[[type], Callable[[str], float]]) -> None:
    """Register the three sub-commands on ``sub`` (``positive(kind)``: the CLI's positive-number type)."""
    p = sub.add_parser("fleet", help="estimate many bags as Dask tasks into a Parquet store; align, fuse")
    p.add_argument("bags", nargs="+", help="bag folders (one run each)")
    p.add_argument("--store", required=True, help="the fleet store folder (created if missing)")
    p.add_argument("--line", default="L1", help="line id the bags ran on (default L1)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--workers", type=positive(int), default=2,
                   help="worker processes of the embedded LocalCluster, 1 thread each (default 2)")
    g.add_argument("--scheduler", metavar="ADDRESS", help="run on this Dask scheduler (tcp://host:port) instead")
    p.add_argument("--params", help="estimator parameters YAML (as for estimate --params)")
    p.add_argument("--overwrite", action="store_true", help="redo runs already in the store")
    p.set_defaults(func=_cmd_fleet)

    p = sub.add_parser("map", help="quality map, fused profile, defect growth PNGs and a worklist from a store")
    p.add_argument("--store", required=True, help="the fleet store folder")
    p.add_argument("--line", required=True, help="line id")
    p.add_argument("--from", dest="x_from", type=float, metavar="M", help="first chainage shown, m")
    p.add_argument("--to", dest="x_to", type=float, metavar="M", help="last chainage shown, m")
    p.add_argument("--out", help="output folder (default STORE/map/line=LINE)")
    p.add_argument("--alert-sd-mm", type=positive(float), help="D1 standard deviation alert limit, mm (default 1.5)")
    p.add_argument("--worsening-rate", type=positive(float), metavar="PER_YEAR",
                   help="relative worsening of a segment that is flagged, per year (default 0.10)")
    p.set_defaults(func=_cmd_map)

    p = sub.add_parser("simulate-fleet", help="bags of N runs over one line on different days (tests, demo)")
    p.add_argument("--out", required=True, help="output folder for the bags and fleet_truth.json")
    p.add_argument("--runs", type=positive(int), default=16, help="number of runs (default 16)")
    p.add_argument("--length", type=positive(float), default=5000.0, help="line length, m (default 5000)")
    p.add_argument("--days", type=positive(float), default=180.0, help="period the runs spread over (default 180)")
    p.add_argument("--noise-rel", type=float, nargs=2, metavar=("MIN", "MAX"), default=(0.01, 0.02),
                   help="per-run noise range, std / channel RMS (default 0.01 0.02)")
    p.add_argument("--seed", type=int, default=7, help="seed of the line and the runs (default 7)")
    p.add_argument("--line", default="L1", help="line id written into the bags (default L1)")
    p.add_argument("--workers", type=positive(int), default=2, help="LocalCluster workers (default 2; 1: in-process)")
    p.add_argument("--overwrite", action="store_true", help="write into a non-empty folder")
    p.set_defaults(func=_cmd_simulate_fleet)


def _cmd_fleet(args: argparse.Namespace) -> int:
    from .job import run_fleet
    from .run import Progress, UsageError
    from .store import StoreError
    try:
        res = run_fleet(args.bags, args.store, args.line, args.scheduler, args.workers, args.overwrite,
                        args.params, progress=Progress("fleet"))
    except StoreError as exc:
        raise UsageError(str(exc)) from exc
    on = f" on {res.workers} workers" if res.workers else " (nothing to do)"
    print(f"fleet: {len(res.ok)} runs processed, {len(res.failed)} failed, {len(res.skipped)} already in the store"
          f"{on}; line {args.line}: reference run {res.reference}, fused profile {res.fused_points} points "
          f"-> {args.store}")
    for row in res.failed:
        print(f"failed: {row['bag']}: {row['reason']}")
    return 0


def _cmd_map(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from .mapping import write_map
    from .run import UsageError
    from .store import StoreError
    from .trend import TrendConfig
    cfg = TrendConfig()
    if args.alert_sd_mm is not None:
        cfg = replace(cfg, alert_sd_mm=args.alert_sd_mm)
    if args.worsening_rate is not None:
        cfg = replace(cfg, worsening_rate_per_year=args.worsening_rate)
    try:
        files = write_map(args.store, args.line, args.x_from, args.x_to, args.out, cfg)
    except StoreError as exc:
        raise UsageError(str(exc)) from exc
    n = max(0, sum(1 for _ in open(files[-2])) - 1)
    print(f"map: {len(files)} files in {files[0].parent} ({', '.join(f.name for f in files)}); worklist: {n} items")
    return 0


def _cmd_simulate_fleet(args: argparse.Namespace) -> int:
    from .job import dask_client
    from .run import Progress, UsageError
    from .simfleet import FleetSpec, simulate_fleet
    out = Path(args.out)
    if out.exists() and any(out.iterdir()) and not args.overwrite:
        raise UsageError(f"{out} exists and is not empty (use --overwrite)")
    lo, hi = args.noise_rel
    if not 0 <= lo <= hi:
        raise UsageError(f"--noise-rel needs 0 <= MIN <= MAX, got {lo} {hi}")
    if args.length < 400:
        raise UsageError(f"--length must be at least 400 m (alignment and 200 m segments), got {args.length}")
    spec = FleetSpec(line=args.line, length_m=args.length, runs=args.runs, days=args.days, seed=args.seed,
                     noise_rel=(lo, hi))
    prog = Progress("simulate-fleet")
    try:
        if args.workers == 1:
            recs = simulate_fleet(spec, out, progress=prog)
        else:
            with dask_client(None, args.workers) as client:
                recs = simulate_fleet(spec, out, client, progress=prog)
    except ValueError as exc:
        raise UsageError(str(exc)) from exc
    print(f"simulate-fleet: {len(recs)} runs of line {spec.line} ({spec.length_m:.0f} m, {spec.days:.0f} days) "
          f"-> {out} (truth: {out / 'fleet_truth.json'})", file=sys.stdout)
    return 0
