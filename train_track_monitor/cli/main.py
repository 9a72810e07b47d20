"""``train-track-monitor``: the offline commands (model, simulate, estimate, tune, report, recover).

Every sub-command exits 0 on success and 2 on bad usage or bad input, with a
one-line reason on stderr (docs/interfaces.md). The work itself lives in the
core modules; this file only parses, checks and prints.
"""
from __future__ import annotations

import argparse
import math
import sys
from typing import Callable, Sequence

from .. import __version__
from ..estimation.settings import BY_NAME, MODEL
from ..model.modal import DEFAULT_MODES_ON_TRACK
from ..pipeline.errors import UsageError


def _positive(kind: type = float) -> Callable[[str], float]:
    def conv(text: str):
        try:
            val = kind(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from exc
        if not val > 0:
            raise argparse.ArgumentTypeError(f"must be positive, got {text}")
        if not math.isfinite(val):
            raise argparse.ArgumentTypeError(f"must be finite, got {text}")
        return val
    conv.__name__ = kind.__name__
    return conv


def _add_model(sub) -> None:
    p = sub.add_parser("model", help="build a vehicle, print its modal table and the reduced model's fidelity")
    p.add_argument("--vehicle", help="vehicle YAML (default: the reference ICE3-type car)")
    p.add_argument("--modes", type=_positive(int), help="modes kept by the reduction (default 16; 32 with --track)")
    p.add_argument("--track", help="the vehicle on this track (YAML under each wheel); default: a rigid track")
    p.set_defaults(func=_cmd_model)


def _cmd_model(args: argparse.Namespace) -> int:
    from ..pipeline.model_report import model_report
    try:
        print(model_report(args.vehicle, args.modes, args.track))
    except ValueError as exc:  # e.g. more modes than the vehicle has
        raise UsageError(str(exc)) from exc
    return 0


def _non_negative(text: str) -> float:
    try:
        val = float(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from exc
    if val < 0 or val != val:
        raise argparse.ArgumentTypeError(f"must not be negative, got {text}")
    if not math.isfinite(val):
        raise argparse.ArgumentTypeError(f"must be finite, got {text}")
    return val


def _speed_profile(text: str) -> tuple[float, float]:
    try:
        a, b = (float(x) for x in text.split(":"))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected A:B in km/h, got {text!r}") from exc
    if not (a > 0 and b > 0 and math.isfinite(a) and math.isfinite(b)):
        raise argparse.ArgumentTypeError(f"speeds must be positive and finite, got {text}")
    return a, b


def _defect(text: str) -> dict:
    parts = text.split(":")
    if len(parts) != 5:
        raise argparse.ArgumentTypeError(f"expected KIND:RAIL:CHAINAGE_M:AMPLITUDE_MM:LENGTH_M, got {text!r}")
    try:
        d = {"kind": parts[0], "rail": parts[1], "chainage_m": float(parts[2]),
             "amplitude_mm": float(parts[3]), "length_m": float(parts[4])}
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"bad number in defect {text!r}") from exc
    if not all(math.isfinite(d[k]) for k in ("chainage_m", "amplitude_mm", "length_m")):
        raise argparse.ArgumentTypeError(f"defect numbers must be finite, got {text!r}")
    return d


class _ScenarioNames:
    """The scenario names for ``--scenario``, imported only when that option is parsed or
    listed (the simulator's import costs every other command ~0.5 s of start-up)."""

    def _names(self) -> list[str]:
        from ..sim.scenarios import SCENARIOS
        return sorted(SCENARIOS)

    def __contains__(self, name: object) -> bool:
        return name in self._names()

    def __iter__(self):
        return iter(self._names())


def _add_simulate(sub) -> None:
    p = sub.add_parser("simulate", help="full-model run over random rails, written as a bag with ground truth")
    p.add_argument("--out", required=True, help="output bag folder (must not exist unless --overwrite)")
    p.add_argument("--scenario", choices=_ScenarioNames(), metavar="{S0..S6,F1..F6}",
                   help="preset: S0-S6 of docs/evaluation.md, F1-F6 field runs (README); "
                   "options given explicitly override it")
    p.add_argument("--duration", type=_positive(), help="seconds (default 10)")
    sp = p.add_mutually_exclusive_group()
    sp.add_argument("--speed", type=_positive(), help="constant speed, km/h (default 150)")
    sp.add_argument("--speed-profile", type=_speed_profile, metavar="A:B", help="linear ramp from A to B km/h")
    p.add_argument("--seed", type=int, default=1, help="seed of the rails and the noise (default 1)")
    noise = p.add_mutually_exclusive_group()
    noise.add_argument("--noise-rel", type=_non_negative, help="noise std / channel RMS (default 0)")
    noise.add_argument("--noise-sigma", type=_non_negative, help="absolute noise std, m/s^2 (instead of --noise-rel)")
    p.add_argument("--welds", type=int, help="number of random weld dips (a 0.2-0.8 mm, 0.5-1.2 m long)")
    p.add_argument("--defect", type=_defect, action="append", default=[],
                   metavar="KIND:RAIL:X:A:L", help="add a defect: kind weld|dipped_joint|squat, rail left|right, "
                   "chainage m, amplitude mm, length m (repeatable)")
    p.add_argument("--spectrum", choices=["low", "high"], default="low", help="German spectrum level")
    p.add_argument("--vehicle", help="vehicle YAML (default: reference ICE3-type car)")
    p.add_argument("--input", choices=["block", "imu"], default="block", help="axle-box topic form")
    p.add_argument("--fs", type=_positive(), default=1000.0, help="sampling rate, Hz (default 1000)")
    p.add_argument("--oversample", type=_positive(int), default=None,
                   help="simulate at fs x N, then decimate (default: the scenario's, 8: a continuous rail)")
    f = p.add_argument_group("field simulator (the F scenarios; any of these selects it)")
    f.add_argument("--track", help="flexible track YAML under each wheel (e.g. config/track_ballasted.yaml)")
    f.add_argument("--contact", choices=("linear", "hertz"), help="wheel-rail contact (default linear)")
    f.add_argument("--accel-lowpass", type=_lowpass, metavar="ORDER:HZ",
                   help="accelerometer anti-alias Butterworth low-pass (e.g. 4:400)")
    f.add_argument("--sensitivity-error", type=_non_negative, help="per-channel sensitivity error, +-fraction")
    f.add_argument("--accel-bias", type=_non_negative, help="per-channel bias, +-m/s^2")
    f.add_argument("--internal-rate", type=_positive(), help="internal rate of the truth, Hz (default 16000)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing bag")
    _fault_args(p)
    p.set_defaults(func=_cmd_simulate)


def _lowpass(text: str) -> tuple[int, float]:
    parts = text.split(":")
    try:
        order, hz = int(parts[0]), float(parts[1])
    except (ValueError, IndexError) as exc:
        raise argparse.ArgumentTypeError(f"expected ORDER:HZ, got {text!r}") from exc
    if order < 0 or hz <= 0 or len(parts) != 2:
        raise argparse.ArgumentTypeError(f"expected ORDER >= 0 and HZ > 0, got {text!r}")
    return order, hz


def _pair(kinds: tuple, text_help: str):
    def conv(text: str):
        parts = text.split(":")
        try:
            if len(parts) != len(kinds):
                raise ValueError
            return tuple(k(x) for k, x in zip(kinds, parts))
        except ValueError as exc:
            raise argparse.ArgumentTypeError(f"expected {text_help}, got {text!r}") from exc
    conv.__name__ = text_help
    return conv


def _fault_args(p) -> None:
    """Odometry and channel faults of ``simulate`` (sim/faults.py); they replace the scenario's."""
    g = p.add_argument_group("measurement faults (sim/faults.py; T1-T4 preset them)")
    g.add_argument("--odom-scale", type=float, metavar="E", help="odometry scale error (0.01: reads 1 %% fast)")
    g.add_argument("--odom-slide", type=_pair((float, float, float), "T:DURATION:DEPTH"), action="append",
                   metavar="T:DUR:DEPTH", help="a wheel slide from T s lasting DUR s, peak relative speed "
                   "deficit DEPTH (negative: a slip); repeatable")
    g.add_argument("--odom-fix-every", type=_non_negative, metavar="M", help="a position fix every M metres "
                   "(pose.covariance[0] small); 0: at the start only")
    for name, what in (("gain", "CH:G sensitivity factor (0.92: 8 %% low)"),
                       ("drift", "CH:D relative gain change over the run"),
                       ("stuck", "CH:T channel stuck from T s")):
        g.add_argument(f"--channel-{name}", type=_pair((str, float), "CH:VALUE"), action="append",
                       metavar="CH:X", help=f"{what}; CH is w1_left..w4_right; repeatable")


def _cmd_simulate(args: argparse.Namespace) -> int:
    from ..pipeline.simulate import run_simulate
    return run_simulate(args)


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error (no usage block) and exit code 2."""

    def error(self, message: str):  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message}\n")


def _bag_and_model_args(p: argparse.ArgumentParser, out_help: str) -> None:
    """BAG, --out, --modes | --full, --vehicle, --track: shared by estimate and tune."""
    p.add_argument("bag", help="input bag folder (block or Imu axle-box topics, odom)")
    p.add_argument("--out", required=True, help=out_help)
    g = p.add_mutually_exclusive_group()
    g.add_argument("--modes", type=_positive(int),
                   help=f"reduced model with N modes (default {MODEL['modes'].default}; "
                        f"{DEFAULT_MODES_ON_TRACK} with --track)")
    g.add_argument("--full", action="store_true", help="the full 35-DOF model instead")
    p.add_argument("--vehicle", help="vehicle YAML (default: the reference ICE3-type car)")
    p.add_argument("--track", help="the track under each wheel, YAML (e.g. config/track_ballasted.yaml); "
                   "default: rigid")


def _modes(args: argparse.Namespace) -> int | None:
    """--full: None; else --modes or the default for the track (16 rigid, 32 on a track)."""
    from ..model.modal import default_modes
    return None if args.full else (args.modes or default_modes(args.track or None))


METHOD_NAMES = {"dkf": "dual Kalman filter", "akf": "augmented Kalman filter", "dint": "double integration"}
AKF_NOTE = ("the augmented Kalman filter is a rival shown for comparison: on this model its random-walk input is "
            "unobservable at DC from accelerations, so it has no steady state and drifts (correlation near 0 on "
            "the scenarios; docs/evaluation.md); use the default dkf")


def _add_estimate(sub) -> None:
    p = sub.add_parser("estimate", help="the estimator over a bag: profile.csv, defects.csv, summary.json, a bag")
    _bag_and_model_args(p, "output folder")
    p.add_argument("--params", help="estimator parameters YAML (Qv, Qw, Qr, dx_m, ...; e.g. from tune)")
    p.add_argument("--method", choices=BY_NAME["method"].choices, default=None,
                   help="dkf (default), or a rival: akf (augmented KF), dint (double integration, offline)")
    p.add_argument("--overwrite", action="store_true", help="write into a non-empty output folder")
    p.add_argument("--processes", choices=("1", "2", "auto"), default=None,
                   help="1 (default); 2: the outputs (CSV, estimate bag, scoring) in a second process, the same bytes; "
                        "auto: 2 where a second core is idle and the recording is long enough to pay")
    p.set_defaults(func=_cmd_estimate)


def _cmd_estimate(args: argparse.Namespace) -> int:
    from ..io.bags import BagError
    from ..pipeline.estimate import run_estimate
    from ..pipeline.progress import Progress
    from ..pipeline.split import OutputsProcessDied
    try:
        summary = run_estimate(args.bag, args.out, _modes(args), args.vehicle, args.params, args.overwrite,
                               progress=Progress("estimating"), method=args.method, track=args.track,
                               **({"processes": args.processes} if args.processes else {}))
    except (ValueError, BagError, OutputsProcessDied) as exc:
        raise UsageError(str(exc)) from exc
    t = summary["timing"]
    method = summary["estimator"]["method"]
    print(f"estimated {summary['duration_s']:.1f} s ({summary['input']} input, {METHOD_NAMES.get(method, method)}, "
          f"{summary['estimator']['model']}) "
          f"in {t['estimate_s']:.2f} s: real-time factor {t['real_time_factor']:.0f} (data s / wall s); "
          f"{summary['profile_points']} profile points -> {args.out}")
    if summary.get("nis_mean") is not None:
        print(f"filter consistency: NIS {summary['nis_mean']:.3g} per channel (0.1-0.3 on healthy data with the "
              "default Q^v; far above 1: gravity or an offset in the data; docs/evaluation.md)")
    for note in summary["notes"]:
        print(f"note: {note}")
    if method == "akf":
        print(f"note: {AKF_NOTE}")
    if summary.get("seconds_lost") is not None:
        print(f"note: {summary['seconds_lost']:.2f} s of the recording were lost to truncation")
    for rail, sc in (summary.get("scores") or {}).items():
        if isinstance(sc, dict) and "D1" in sc:
            print(f"{rail:>5} rail: " + ", ".join(f"{b} corr {sc[b]['corr']:.4f} nrmse {sc[b]['nrmse']:.3f} "
                                                  f"gain {sc[b]['gain']:.3f}" for b in ("D1", "short", "D2")))
    defects = summary.get("defects") or []
    from ..detection.limits import DEFECT_LEVELS
    counts = ", ".join(f"{sum(d['level'] == lv for d in defects)} {lv}" for lv in reversed(DEFECT_LEVELS))
    line = f"defects: {len(defects)} ({counts})"
    ds = summary.get("defect_scores")
    if ds:
        line += f"; against the truth: {ds['n_matched']} of {ds['n_true']} found, {ds['false_alarms']} false"
    q = [s_ for s_ in summary.get("track_quality") or [] if s_["complete"]]
    if q:
        worst = max(q, key=lambda s_: max(s_["left_sd_mm"], s_["right_sd_mm"]))
        line += (f"; quality: {len(q)} complete 200 m segments, worst {worst['start_m']:.0f}-{worst['end_m']:.0f} m "
                 f"(sigma {max(worst['left_sd_mm'], worst['right_sd_mm']):.2f} mm)")
    print(line)
    return 0


def _qv_range(text: str) -> tuple[float, float]:
    try:
        a, b = (float(x) for x in text.split(":"))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected MIN:MAX in N², got {text!r}") from exc
    if not 0 < a < b:
        raise argparse.ArgumentTypeError(f"need 0 < MIN < MAX, got {text}")
    return a, b


def _add_tune(sub) -> None:
    p = sub.add_parser("tune", help="L-curve of the DKF input noise Q^v over a bag; writes params.yaml and a PNG")
    _bag_and_model_args(p, "output folder (params.yaml, l_curve.png, l_curve.json)")
    p.add_argument("--params", help="starting parameters YAML (Qw, Qr, ... kept; Qv is swept)")
    p.add_argument("--seconds", type=_positive(), default=20.0, help="data used from the bag's start, s (default 20)")
    p.add_argument("--rule", choices=("plateau", "corner"), default="plateau",
                   help="plateau (default): the smallest Q^v at full input norm, but never below the starting "
                        "Q^v (a larger Q^v never scored worse); corner: the chapter's maximum curvature, "
                        "2-3 decades lower, which costs accuracy on this model (docs/evaluation.md)")
    p.add_argument("--qv-range", type=_qv_range, default=(1e4, 1e14), help="sweep MIN:MAX, N² (default 1e4:1e14)")
    p.add_argument("--per-decade", type=_positive(int), default=3, help="sweep points per decade (default 3)")
    p.add_argument("--calibrate", action="store_true",
                   help="also fit the wheelset mass scale to the lateral mode seen in the data (>= 8 s) and, "
                        "with --track, the track's stiffness and damping scales (>= 10 s at constant speed)")
    p.add_argument("--overwrite", action="store_true", help="write into a non-empty output folder")
    p.set_defaults(func=_cmd_tune)


def _cmd_tune(args: argparse.Namespace) -> int:
    from ..io.bags import BagError
    from ..pipeline.progress import Progress
    from ..pipeline.tune import run_tune
    try:
        res = run_tune(args.bag, args.out, _modes(args), args.vehicle, args.params,
                       args.seconds, args.rule, args.qv_range, args.per_decade, args.overwrite,
                       progress=Progress("L-curve"), calibrate=args.calibrate, track=args.track)
    except (ValueError, BagError) as exc:
        raise UsageError(str(exc)) from exc
    if res.get("calibration"):
        c = res["calibration"]
        print(f"calibration: wheelset lateral mode at {c['lateral_mode_measured_Hz']:.3f} Hz in the data, "
              f"{c['lateral_mode_model_Hz']:.3f} Hz in the model: wheelset mass fits x {c['fitted_scale']:.4f}, "
              f"applied x {c['wheelset_mass_scale']:.4f} (1 % dead band)")
        t = c.get("track")
        if t:
            print(f"calibration: track stiffness x {t['track_stiffness_scale']:.3f}, damping x "
                  f"{t['track_damping_scale']:.3f} of {args.track} (two-rail subspace residual "
                  f"{t['residual']:.3g}, nominal {t['residual_nominal']:.3g}, {t['seconds']:.0f} s at "
                  f"{t['speed_mps'] * 3.6:.0f} km/h)")
    kept = res["rule"] == "plateau" and res["Qv_written"] > res["Qv_best"]
    print(f"L-curve over {res['seconds']:.1f} s, {len(res['Qv'])} values of Q^v: {res['rule']} at "
          f"Q^v = {res['Qv_best']:.3g} N^2; params.yaml: Q^v = {res['Qv_written']:.3g} N^2"
          f"{' (the starting value, above the plateau)' if kept else ''} -> {args.out}/params.yaml "
          "(use: estimate --params)")
    if res["rule"] == "corner":
        print("note: the corner is the chapter's rule; on this model it lies 2-3 decades below the Q^v that "
              "scores best and smooths the profile (bags/sample_150kmh: D1 0.9996 -> 0.944, D2 0.998 -> 0.72); "
              "the default rule is plateau (docs/evaluation.md)")
    return 0


def _add_recover(sub) -> None:
    p = sub.add_parser("recover", help="rewrite an unfinished (killed) or cut recording as a complete bag")
    p.add_argument("source", help="the bag path the recorder was given (its hidden .partial folder is found), "
                                  "a partial folder, or a cut bag")
    p.add_argument("--out", required=True, help="the complete bag to write")
    p.add_argument("--overwrite", action="store_true", help="replace an existing bag at --out")
    p.set_defaults(func=_cmd_recover)


def _cut_reason(reason: str) -> str:
    """The reader's reason for a cut, readable when the exception carried no detail ('EndOfFile: ')."""
    kind, _, detail = reason.partition(":")
    if detail.strip():
        return reason
    if kind.strip() == "EndOfFile":
        return "the file ends in the middle of a record"
    return kind.strip() or "reason unknown"


def _cmd_recover(args: argparse.Namespace) -> int:
    from ..io.bags import BagError, recover_bag
    try:
        n, raw = recover_bag(args.source, args.out, args.overwrite)
    except BagError as exc:
        raise UsageError(str(exc)) from exc
    note = f" (the tail was cut: {_cut_reason(raw.truncation_reason)})" if raw.truncated else ""
    print(f"recovered {n} messages on {len(raw.topics)} topics from {raw.path} -> {args.out}{note}")
    for line in raw.notes + raw.damage_notes():
        print(f"note: {line} (left out)" if line.startswith("bag damaged") else f"note: {line}")
    return 0


def _add_report(sub) -> None:
    p = sub.add_parser("report", help="figures (PNG) and a defect list from an estimate output folder")
    p.add_argument("dir", help="the estimate output folder")
    p.add_argument("--tune", help="a tune output folder, for the L-curve (default: DIR/l_curve.json if present)")
    p.set_defaults(func=_cmd_report)


def _cmd_report(args: argparse.Namespace) -> int:
    from ..pipeline.report import ReportError, write_report
    try:
        files = write_report(args.dir, args.tune)
    except (ReportError, OSError) as exc:
        raise UsageError(str(exc)) from exc
    print(f"report: {len(files)} files in {files[0].parent} ({', '.join(f.name for f in files)})")
    return 0


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The whole command line; with ``command`` one of this file's sub-commands, only that
    one (``main`` builds only the sub-command asked for: the parsers of all cost a start
    ~10 ms, the fleet's import included; its help and errors are the same)."""
    parser = _Parser(prog="train-track-monitor", description=__doc__.splitlines()[0].replace("``", ""),
                     epilog="The contract (topics, frames, units, scenarios, metrics) and how to connect real "
                            "sensors: docs/ in the repository (interfaces.md, evaluation.md, vehicle.md, "
                            "architecture.md, connecting_sensors.md, demo.md).")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    if command in COMMANDS:
        COMMANDS[command](sub)
        return parser
    for add in COMMANDS.values():
        add(sub)
    from ..fleet.commands import add_fleet_commands    # fleet, map, simulate-fleet (fleet/)
    add_fleet_commands(sub, _positive)
    return parser


COMMANDS = {"model": _add_model, "simulate": _add_simulate, "estimate": _add_estimate, "tune": _add_tune,
            "recover": _add_recover, "report": _add_report}      # this file's sub-commands (fleet/ adds its own)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the exit code."""
    from ..model.track import TrackError
    from ..model.vehicle import VehicleError
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(argv[0] if argv else None)
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # bad usage (2) or --help/--version (0)
        return int(exc.code or 0)
    try:
        return int(args.func(args) or 0)
    except (UsageError, VehicleError, TrackError) as exc:
        print(f"train-track-monitor {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"train-track-monitor {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
