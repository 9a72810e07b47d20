"""``train-track-monitor simulate``: a full-model run written as a bag with ground truth."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from ..io.bags import BagError
from .errors import UsageError
from .progress import Progress
from .recording import write_run_bag
from ..sim.scenarios import SCENARIOS, Scenario, simulate_scenario
from ..sim.simulation import KMH


def run_simulate(args: argparse.Namespace) -> int:
    scn = SCENARIOS[args.scenario] if args.scenario else Scenario("custom")
    out = Path(args.out)
    if out.exists() and not args.overwrite:
        raise UsageError(f"{out} exists (use --overwrite to replace it)")
    if not out.parent.is_dir():
        raise UsageError(f"folder {out.parent} does not exist")
    if args.welds is not None and args.welds < 0:
        raise UsageError(f"--welds must not be negative, got {args.welds}")
    speed = (args.speed, args.speed) if args.speed else args.speed_profile
    try:
        res = simulate_scenario(scn, seed=args.seed, duration_s=args.duration, vehicle_path=args.vehicle,
                                fs_Hz=args.fs, oversample=args.oversample, noise_rel=args.noise_rel,
                                noise_sigma=args.noise_sigma, welds=args.welds, defects=args.defect,
                                spectrum=args.spectrum, speed_kmh=speed)
        write_run_bag(res, out, args.input, block_len=max(1, int(round(args.fs / 20))),
                      overwrite=args.overwrite, progress=Progress("writing bag"))
    except (ValueError, BagError) as exc:
        raise UsageError(str(exc)) from exc
    lo, hi = res.truth_range_m()
    print(f"wrote {out}: {res.duration_s:.1f} s at {res.fs_Hz:g} Hz, {args.input} input, "
          f"{res.speed_mps[0] / KMH:.0f}->{res.speed_mps[-1] / KMH:.0f} km/h, chainage {lo:.1f}-{hi:.1f} m, "
          f"{len(res.track.defects)} defects, noise sigma {np.mean(res.noise_sigma):.3g} m/s^2", file=sys.stdout)
    return 0
