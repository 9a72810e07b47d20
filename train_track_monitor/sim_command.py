"""``train-track-monitor simulate``: a full-model run written as a bag with ground truth."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from .bags import BagError
from .cli import UsageError
from .progress import Progress
from .recording import write_run_bag
from .roughness import Defect, Track, random_welds
from .scenarios import SCENARIOS, Scenario
from .simulation import KMH, SimResult, SpeedProfile, simulate
from .vehicle import build_vehicle, load_vehicle_data, perturbed

EDGE_M = 55.0  # random defects stay clear of the 50 m the scoring drops at each end


def scenario_setup(scn: Scenario, seed: int = 1, duration_s: float | None = None,
                   vehicle_path: str | None = None, welds: int | None = None, defects: list[dict] | None = None,
                   spectrum: str = "low", speed_kmh: tuple[float, float] | None = None):
    """(truth vehicle, track with defects, speed profile, start chainage) of a scenario run."""
    data, src = load_vehicle_data(vehicle_path)
    truth_vehicle = build_vehicle(perturbed(data, **scn.truth_perturbation) if scn.truth_perturbation else data, src)
    duration = duration_s if duration_s is not None else scn.duration_s
    v0, v1 = speed_kmh if speed_kmh is not None else scn.speed_kmh
    speed = SpeedProfile(v0 * KMH, v1 * KMH, duration)
    s0 = float(truth_vehicle.wheel_delay_m.max())
    lo, hi = s0 - float(truth_vehicle.wheel_delay_m.max()), s0 + float(speed.distance(duration))
    track = Track.random(seed, spectrum)
    n_welds = scn.welds if welds is None else welds
    if n_welds:
        rng = np.random.default_rng([seed, 0xDEF])
        track.defects.extend(random_welds(rng, n_welds, (lo + EDGE_M, hi - EDGE_M)))
    for d in defects or []:
        if not lo <= d["chainage_m"] <= hi:
            raise ValueError(f"defect at {d['chainage_m']} m is outside the run ({lo:.1f}-{hi:.1f} m)")
        track.defects.append(Defect(wheel_radius_m=truth_vehicle.wheel_radius_m, **d))
    return truth_vehicle, track, speed, s0


def simulate_scenario(scn: Scenario, seed: int = 1, duration_s: float | None = None,
                      vehicle_path: str | None = None, fs_Hz: float = 1000.0, oversample: int = 1,
                      noise_rel: float | None = None, noise_sigma: float | None = None,
                      welds: int | None = None, defects: list[dict] | None = None,
                      spectrum: str = "low", speed_kmh: tuple[float, float] | None = None) -> SimResult:
    """The simulation behind ``simulate`` (and the tests and benchmarks)."""
    truth_vehicle, track, speed, s0 = scenario_setup(scn, seed, duration_s, vehicle_path, welds, defects,
                                                     spectrum, speed_kmh)
    res = simulate(truth_vehicle, track, speed, fs_Hz=fs_Hz, oversample=oversample,
                   noise_rel=scn.noise_rel if noise_rel is None else noise_rel,
                   noise_sigma_mps2=noise_sigma, seed=seed, start_chainage_m=s0)
    res.config.update({"scenario": scn.name, "estimator_model": scn.estimator_model,
                       "truth_perturbation": scn.truth_perturbation})
    return res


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
