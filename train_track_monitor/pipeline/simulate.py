"""``train-track-monitor simulate``: a full-model run written as a bag with ground truth."""
from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..io.bags import BagError, check_replaceable
from .errors import UsageError
from .progress import Progress
from .recording import write_run_bag
from ..io.messages import CHANNELS
from ..sim.faults import ChannelFaults, OdometryFaults, Slide
from ..sim.scenarios import SCENARIOS, Scenario, simulate_scenario
from ..sim.field import INTERNAL_HZ
from ..sim.simulation import KMH


FS_RANGE_HZ = (100.0, 20000.0)      # the model's band needs >= 100 Hz; the node's simulator range too
SPEED_RANGE_KMH = (1.0, 400.0)
MAX_SIM_STEPS = 8_000_000           # fs x oversample x duration: ~300 bytes each while simulating (~2.4 GB)


def check_run_size(duration_s: float, fs_Hz: float, oversample: int) -> None:
    """Refuse a run that exceeds the stated memory bound, before anything is allocated."""
    steps = duration_s * fs_Hz * oversample
    if not steps <= MAX_SIM_STEPS:
        raise UsageError(f"{duration_s:g} s at {fs_Hz:g} Hz x {oversample} is {steps:.3g} simulation steps, more "
                         f"than the {MAX_SIM_STEPS:.0e} this command holds in memory (~300 bytes each)")


def faults_of(args: argparse.Namespace, scn: Scenario) -> tuple[OdometryFaults | None, ChannelFaults | None]:
    """The scenario's measurement faults, replaced by the ones given on the command line."""
    odo, ch = scn.odometry, scn.channels
    given = {k: getattr(args, k, None) for k in ("odom_scale", "odom_slide", "odom_fix_every")}
    if any(v is not None for v in given.values()):
        odo = replace(odo or OdometryFaults(),
                      **({"scale_error": args.odom_scale} if args.odom_scale is not None else {}),
                      **({"slides": tuple(Slide(*x) for x in args.odom_slide)} if args.odom_slide else {}),
                      **({"fix_every_m": args.odom_fix_every} if args.odom_fix_every is not None else {}))
    kw: dict = {}
    for opt, key in (("channel_gain", "gain"), ("channel_drift", "drift"), ("channel_stuck", "stuck_s")):
        for name, val in getattr(args, opt, None) or []:
            if name not in CHANNELS:
                raise UsageError(f"--{opt.replace('_', '-')}: unknown channel {name!r} (one of {', '.join(CHANNELS)})")
            kw.setdefault(key, {})[CHANNELS.index(name)] = val
    if kw:
        ch = replace(ch or ChannelFaults(), **kw)
    return odo, ch


def run_simulate(args: argparse.Namespace) -> int:
    scn = SCENARIOS[args.scenario] if args.scenario else Scenario("custom")
    out = Path(args.out)
    if out.exists() and not args.overwrite:
        raise UsageError(f"{out} exists (use --overwrite to replace it)")
    if out.exists():
        try:
            check_replaceable(out)
        except BagError as exc:
            raise UsageError(str(exc)) from exc
    if not out.parent.is_dir():
        raise UsageError(f"folder {out.parent} does not exist")
    if args.welds is not None and args.welds < 0:
        raise UsageError(f"--welds must not be negative, got {args.welds}")
    if not FS_RANGE_HZ[0] <= args.fs <= FS_RANGE_HZ[1]:
        raise UsageError(f"--fs {args.fs:g} Hz is outside {FS_RANGE_HZ[0]:g}-{FS_RANGE_HZ[1]:g} Hz")
    speed = (args.speed, args.speed) if args.speed else args.speed_profile
    scn = field_options(scn, args)
    if scn.simulator == "field" and args.oversample not in (None, 1):
        raise UsageError("--oversample is for the model simulator; the field simulator runs at --internal-rate")
    for v in speed or scn.speed_kmh:
        if not SPEED_RANGE_KMH[0] <= v <= SPEED_RANGE_KMH[1]:
            raise UsageError(f"speed {v:g} km/h is outside {SPEED_RANGE_KMH[0]:g}-{SPEED_RANGE_KMH[1]:g} km/h")
    duration = args.duration if args.duration is not None else scn.duration_s
    if scn.simulator == "field":
        check_run_size(duration, args.internal_rate or INTERNAL_HZ, 1)
    else:
        check_run_size(duration, args.fs, args.oversample or scn.oversample)
    try:
        odo, ch = faults_of(args, scn)
        res = simulate_scenario(scn, seed=args.seed, duration_s=args.duration, vehicle_path=args.vehicle,
                                fs_Hz=args.fs, oversample=args.oversample, noise_rel=args.noise_rel,
                                noise_sigma=args.noise_sigma, welds=args.welds, defects=args.defect,
                                spectrum=args.spectrum, speed_kmh=speed, internal_Hz=args.internal_rate,
                                odometry=odo, channels=ch)
        write_run_bag(res, out, args.input, block_len=max(1, int(round(args.fs / 20))),
                      overwrite=args.overwrite, progress=Progress("writing bag"))
    except (ValueError, BagError) as exc:
        raise UsageError(str(exc)) from exc
    lo, hi = res.truth_range_m()
    print(f"wrote {out}: {res.duration_s:.1f} s at {res.fs_Hz:g} Hz, {args.input} input, "
          f"{res.speed_mps[0] / KMH:.0f}->{res.speed_mps[-1] / KMH:.0f} km/h, chainage {lo:.1f}-{hi:.1f} m, "
          f"{len(res.track.defects)} defects, noise sigma {np.mean(res.noise_sigma):.3g} m/s^2", file=sys.stdout)
    if res.config.get("simulator") == "field":
        losses = res.config["loss_of_contact"]
        given = res.config.get("estimator_given") or {}
        print(f"field simulator at {res.config['internal_Hz']:g} Hz, {res.config['contact']} contact, track "
              f"{(res.config['track'] or {}).get('name', 'rigid')}; wheel force "
              f"{res.config['wheel_force_min_over_P0']:.2f}-"
              f"{res.config['wheel_force_max_over_P0']:.2f} x static; {len(losses)} losses of contact"
              + "".join(f"\n  {e['wheel']} at {e['start_chainage_m']:.2f}-{e['end_chainage_m']:.2f} m, "
                        f"{e['duration_s'] * 1e3:.2f} ms" for e in losses)
              + (f"\nthe estimator is given: {given}" if given else ""), file=sys.stdout)
    return 0


def field_options(scn: Scenario, args: argparse.Namespace) -> Scenario:
    """The scenario with the field simulator's command-line options; any of them selects that simulator."""
    sensor = dict(scn.sensor)
    if args.accel_lowpass is not None:
        sensor["lowpass_order"], sensor["lowpass_Hz"] = args.accel_lowpass
    if args.sensitivity_error is not None:
        sensor["sensitivity_error"] = args.sensitivity_error
    if args.accel_bias is not None:
        sensor["bias_mps2"] = args.accel_bias
    changes = {k: v for k, v in (("track", args.track), ("contact", args.contact)) if v is not None}
    if args.track is not None:                   # a track given here: the estimator is given the same
        changes["estimator_track"] = args.track
    if sensor != scn.sensor:
        changes["sensor"] = sensor
    if changes or args.internal_rate is not None:
        changes["simulator"] = "field"
    return replace(scn, **changes) if changes else scn
