"""Benchmark: the whole `estimate` command, real-time factor and peak memory, on long recordings.

    python bench/estimate_speed.py [--duration 600] [--input block|imu|both] [--repeat 1] [--keep DIR]
                                   [--no-truth] [--dkf-check] [--startup] [--scenario F3]
                                   [--processes 1,2] [--bag BAG [--track YAML]] [--fixed]

1. Synthesises S5 (150 km/h, 8 x 1 kHz, 1 % noise, welds every ~250 m) for
   --duration s *as a stream* (``simulate_chunks`` → ``run_messages`` → the
   bag, one ~1 s chunk at a time: an hour never exists as arrays) into a
   temporary bag (``--keep DIR`` keeps it there, and reuses one found there).
2. Runs ``train-track-monitor estimate`` on it as a separate process and
   prints its wall time, CPU time (user + system: on a shared machine the
   honest figure), the real-time factors by both, and its peak RSS
   (``os.wait4``'s ``ru_maxrss`` of that process, what ``/usr/bin/time -v``
   prints as "Maximum resident set size"); with ``--processes 2`` the sum of both
   processes' peaks (``run_estimate_process``). ``--processes 1,2``: both, in turn, in one
   sitting; ``--bag``: a kept bag instead of a synthesised one.
   ``--scenario F1..F6``: instead, that field scenario made by ``simulate --scenario``
   (the field simulator, not the estimator's model) and estimated with the track the
   scenario gives the estimator (issue 12: ``estimate`` >= 100x real time on 60 s of F3).
3. ``--startup``: the whole process on a 1 s bag (median of 5, the model cached), and the
   floor under it: the interpreter alone, with numpy, and with the command's imports.
   ``--fixed``: what does not grow with the data, part by part, in CPU ms (medians of
   ``--repeat``, at least 5, fresh processes; each part's functions timed in the process
   itself, their lazy imports and first calls included): the interpreter, the command's
   imports, the settings, the vehicle, the cached model's load and check, the estimator's
   construction, the outputs' set-up, their close (files, scores), summary.json; on the
   1 s bag, or on ``--bag``/``--scenario`` where given.
4. ``--dkf-check``: the time-varying DKF (the reference) against the
   steady-state DKF over 4 s: largest difference after 2 s and the speed-up.

Targets (issue 15): block form 1 h ≥ 1000x, peak RSS ≤ 400 MB, 10 min and
60 min within 20 % of each other; Imu form 10 min ≥ 100x; issue 12: 60 s of F3 ≥ 100x.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from train_track_monitor.io.bags import BagWriter
from train_track_monitor.pipeline.recording import run_messages, run_topics
from train_track_monitor.sim.scenarios import SCENARIOS, scenario_setup
from train_track_monitor.sim.simulation import simulate_chunks

CHUNK_SAMPLES = 1000


def synthesise_bag(path: Path, duration_s: float, input_form: str, seed: int = 1, truth: bool = True) -> Path:
    """S5 over ``duration_s`` written chunk by chunk (bounded memory at any length)."""
    scn = SCENARIOS["S5"]
    welds = max(10, int(duration_s * 150 / 3.6 / 250))              # one weld per ~250 m
    veh, track, speed, s0 = scenario_setup(scn, seed=seed, duration_s=duration_s, welds=welds)
    topics = [t for t in run_topics(input_form) if truth or not t[0].startswith("ground_truth")]
    keep = {t for t, _, _ in topics}
    with BagWriter(path, overwrite=True) as bag:
        for topic, msgtype, q in topics:
            bag.add_topic(topic, msgtype, q)
        bag.set_custom_data("train_track_monitor/input", input_form)
        prev = None
        for chunk in simulate_chunks(veh, track, speed, noise_rel=scn.noise_rel, seed=seed, start_chainage_m=s0,
                                     chunk_samples=CHUNK_SAMPLES):
            for _, msgs in run_messages(chunk, input_form, 50, with_truth_defects=prev is None,
                                        truth_after_m=prev):
                for topic, st, data in msgs:
                    if topic in keep:
                        bag.write(topic, st, data)
            prev = float(chunk.chainage_m[-1])         # as simulator_node: the truth sent so far
    return path


def field_bag(path: Path, scenario: str, duration_s: float) -> tuple[Path, list[str]]:
    """A field scenario's bag (``simulate --scenario``) and the estimate options it implies (its track)."""
    if not (path / "metadata.yaml").is_file():
        subprocess.run([sys.executable, "-m", "train_track_monitor.cli.main", "simulate", "--scenario", scenario,
                        "--duration", str(duration_s), "--out", str(path), "--overwrite"], check=True,
                       stdout=subprocess.DEVNULL)
    track = SCENARIOS[scenario].estimator_given().get("track")
    return path, (["--track", track] if track else [])


def run_estimate_process(bag: Path, out: Path, extra: list[str] | None = None) -> dict:
    """``estimate`` as its own process: wall, CPU and peak RSS (``os.wait4``: the rusage of that
    one child and of the second process it forked and reaped, ``--processes 2``: their CPU
    added, but ru_maxrss the larger of the two peaks). The peak RSS is therefore the sum of
    both processes' peaks: the command's own ru_maxrss and its second process's from its
    wait4, as summary.json's ``timing.peak_rss_MB`` adds them; it must be at least the
    outside view's."""
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "train_track_monitor.cli.main", "estimate", str(bag), "--out",
                             str(out), "--overwrite", *(extra or [])], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    err = proc.stderr.read()
    _, status, ru = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"estimate failed ({proc.returncode}): {err.strip()}")
    summary = json.loads((out / "summary.json").read_text())
    t = summary["timing"]
    rss = t.get("peak_rss_MB", ru.ru_maxrss / 1024)
    if rss < ru.ru_maxrss / 1024 - 1.0:
        raise SystemExit(f"summary's peak RSS {rss:.0f} MB is below the process's own {ru.ru_maxrss / 1024:.0f} MB")
    return {"wall_s": wall, "cpu_s": ru.ru_utime + ru.ru_stime, "rss_MB": rss, "processes": t.get("processes", 1),
            "summary": summary}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=600.0)
    ap.add_argument("--input", choices=("block", "imu", "both"), default="block")
    ap.add_argument("--repeat", type=int, default=1, help="runs of estimate per bag (medians printed)")
    ap.add_argument("--keep", help="folder for the synthesised bags (kept, and reused when present)")
    ap.add_argument("--no-truth", action="store_true", help="a field recording: no ground-truth topics")
    ap.add_argument("--dkf-check", action="store_true")
    ap.add_argument("--startup", action="store_true", help="also: the whole process on a 1 s bag")
    ap.add_argument("--scenario", choices=[n for n in SCENARIOS if n.startswith("F")],
                    help="a field scenario (simulate --scenario) instead of the synthesised S5")
    ap.add_argument("--processes", default="1",
                    help="estimate --processes: 1, 2, auto, or several to compare in one sitting (1,2: runs "
                         "in turn, 1 2 1 2 ...)")
    ap.add_argument("--bag", help="an existing bag to estimate (e.g. /tmp/speed5/bags/s5_block_3600s) in place of "
                                  "synthesising one; its duration from its metadata")
    ap.add_argument("--track", help="with --bag: the estimator's track (estimate --track)")
    ap.add_argument("--fixed", action="store_true",
                    help="the fixed costs part by part (CPU ms; on the 1 s bag, or on --bag / --scenario)")
    args = ap.parse_args()
    args.processes = args.processes.split(",")
    # as an installed package starts: its bytecode compiled (tools/env.sh sets PYTHONDONTWRITEBYTECODE,
    # so an editable checkout would otherwise compile every module at every start, ~0.09 s)
    subprocess.run([sys.executable, "-m", "compileall", "-q", str(Path(__file__).resolve().parents[1]
                                                                  / "train_track_monitor")], check=False)
    forms = ("block", "imu") if args.input == "both" else (args.input,)
    tmp = tempfile.TemporaryDirectory(prefix="ttm_speed_")
    folder = Path(args.keep) if args.keep else Path(tmp.name)
    folder.mkdir(parents=True, exist_ok=True)
    if args.fixed:
        bag, extra = startup_bag(folder), []
        if args.bag:
            bag, extra = Path(args.bag), (["--track", args.track] if args.track else [])
        elif args.scenario:
            bag, extra = field_bag(folder / f"{args.scenario}_{args.duration:.0f}s", args.scenario, args.duration)
        fixed_parts(bag, extra, Path(tmp.name), max(5, args.repeat))
        return
    if args.bag:
        forms = ()
        from train_track_monitor.pipeline.estimate import _metadata_duration_s
        args.duration = _metadata_duration_s(Path(args.bag)) or args.duration
        compare(args, f"{Path(args.bag).name}", Path(args.bag), Path(tmp.name),
                ["--track", args.track] if args.track else [])
    if args.scenario:
        forms = ()
        bag, extra = field_bag(folder / f"{args.scenario}_{args.duration:.0f}s", args.scenario, args.duration)
        compare(args, f"{args.scenario}, block form", bag, Path(tmp.name), extra)
    for form in forms:
        bag = folder / f"s5_{form}_{args.duration:.0f}s{'_notruth' if args.no_truth else ''}"
        if not (bag / "metadata.yaml").is_file():
            t0 = time.perf_counter()
            synthesise_bag(bag, args.duration, form, truth=not args.no_truth)
            size = sum(f.stat().st_size for f in bag.iterdir()) / 1e6
            print(f"synthesised {bag.name}: {args.duration:.0f} s, {size:.0f} MB in {time.perf_counter() - t0:.0f} s")
        compare(args, f"{form} form", bag, Path(tmp.name))
    if args.startup:
        startup(folder)
    if args.dkf_check:
        dkf_check()


def compare(args, what: str, bag: Path, tmp: Path, extra: list[str] | None = None) -> None:
    """``estimate`` on the bag with each of ``args.processes``, in turn (1 2 1 2 ...), one line each."""
    runs: dict[str, list[dict]] = {p: [] for p in args.processes}
    for _ in range(args.repeat):
        for p in args.processes:
            runs[p].append(run_estimate_process(bag, tmp / f"out_{p}", [*(extra or []), "--processes", p]))
    for p, rs in runs.items():
        report(args, what, rs, p)


def report(args, what: str, runs: list[dict], processes: str = "auto") -> None:
    wall = float(np.median([r["wall_s"] for r in runs]))
    cpu = float(np.median([r["cpu_s"] for r in runs]))
    rss = max(r["rss_MB"] for r in runs)
    s = runs[-1]["summary"]
    print(f"estimate, {what}, {args.duration:.0f} s of 8 x 1 kHz, {os.cpu_count()} cores, --processes {processes} "
          f"({runs[-1]['processes']}), median of {len(runs)}: wall {wall:.2f} s = {args.duration / wall:.0f}x real "
          f"time; CPU {cpu:.2f} s = {args.duration / cpu:.0f}x; peak RSS {rss:.0f} MB (processes' peaks added); "
          f"in-process estimate {s['timing']['real_time_factor']:.0f}x; "
          f"profile points {s['profile_points']}, defects {len(s['defects'])}, read {s['timing'].get('read')}"
          + (f", D1 corr left {s['scores']['left']['D1']['corr']:.4f}" if "scores" in s and "left" in s["scores"]
             else ""))


def startup_bag(folder: Path) -> Path:
    """A 1 s bag (S0), made once in ``folder``."""
    from train_track_monitor.pipeline.recording import write_run_bag
    from train_track_monitor.sim.scenarios import simulate_scenario
    bag = folder / "s0_block_1s"
    if not (bag / "metadata.yaml").is_file():
        write_run_bag(simulate_scenario(SCENARIOS["S0"], seed=1, duration_s=1.0), bag)
    return bag


def startup(folder: Path, runs: int = 5) -> None:
    """The whole process on a 1 s bag (S0): start-up (imports, the cached model, the first block)."""
    bag = startup_bag(folder)
    runs_ = [run_estimate_process(bag, folder / "out_1s") for _ in range(runs + 1)][1:]   # the first fills the cache
    wall = float(np.median([r["wall_s"] for r in runs_]))
    cpu = float(np.median([r["cpu_s"] for r in runs_]))
    print(f"estimate on a 1 s bag, whole process, median of {runs}: wall {wall:.2f} s, CPU {cpu:.2f} s, "
          f"peak RSS {max(r['rss_MB'] for r in runs_):.0f} MB")
    # the floor of any whole process: the interpreter, numpy, and the command's own imports
    for what, code in (("python alone", "pass"), ("python + numpy", "import numpy"),
                       ("the estimate command's imports", "import train_track_monitor.cli.main, "
                                                          "train_track_monitor.pipeline.estimate")):
        walls = []
        for _ in range(runs):
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-c", code], check=True)
            walls.append(time.perf_counter() - t0)
        print(f"  floor, {what}: wall {float(np.median(walls)):.2f} s (median of {runs})")


# the parts of --fixed: (name, the functions timed, by module and qualified name); a part's time is
# the sum of its functions' (inclusive) CPU time, each counted once where they nest
FIXED_PARTS = (
    ("settings (params file, schema)", [("pipeline.estimate", "load_params")]),
    ("vehicle and track (YAML, build)", [("estimation.setup", "load_vehicle"), ("estimation.setup", "estimator_track"),
                                         ("estimation.setup", "coupled_vehicle")]),
    ("cached model: key, load, check", [("estimation.setup", "cache.estimator_model")]),
    ("estimator construction", [("estimation.setup", "StreamingEstimator")]),
    ("outputs' set-up (folder, CSVs, bag writer)",
     [("pipeline.estimate", "output_folder"), ("pipeline.estimate", "EstimateOutputs.__init__")]),
    ("outputs' close (files, bag, scores)", [("pipeline.estimate", "EstimateOutputs.finish")]),
    ("summary.json", [("pipeline.estimate", "_summary")]),
)
_HARNESS = r"""
import importlib, json, sys, time
t0 = time.process_time()
import train_track_monitor.cli.main, train_track_monitor.pipeline.estimate
t_imp = time.process_time() - t0
parts, depth = {}, [0]
def timed(name, f):
    def w(*a, **k):
        depth[0] += 1
        t = time.process_time()
        try:
            return f(*a, **k)
        finally:
            depth[0] -= 1
            if depth[0] == 0:
                parts[name] = parts.get(name, 0.0) + time.process_time() - t
    return w
for name, funcs in json.loads(sys.argv[1]):
    for mod, qual in funcs:
        obj = importlib.import_module("train_track_monitor." + mod)
        *path, attr = qual.split(".")
        for p in path:
            obj = getattr(obj, p)
        setattr(obj, attr, timed(name, getattr(obj, attr)))
t1 = time.process_time()
rc = sys.modules["train_track_monitor.cli.main"].main(sys.argv[2:])
print(json.dumps({"rc": rc, "imports": t_imp, "main": time.process_time() - t1, **parts}), file=sys.stderr)
"""


def fixed_parts(bag: Path, extra: list[str], tmp: Path, runs: int) -> None:
    """``--fixed``: the fixed costs of ``estimate`` on ``bag``, part by part (CPU ms, medians)."""
    spec = json.dumps([[n, f] for n, f in FIXED_PARTS])
    cmd = [sys.executable, "-c", _HARNESS, spec, "estimate", str(bag), "--out", str(tmp / "out_fixed"), "--overwrite",
           *extra]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)   # fills the cache
    got: dict[str, list[float]] = {}
    for _ in range(runs):
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        err = proc.stderr.read()
        _, status, ru = os.wait4(proc.pid, 0)
        row = json.loads(err.strip().splitlines()[-1])
        if os.waitstatus_to_exitcode(status) != 0 or row["rc"] != 0:
            raise SystemExit(f"estimate failed: {err.strip()}")
        row["process"] = ru.ru_utime + ru.ru_stime
        for k, v in row.items():
            got.setdefault(k, []).append(v)
    floor = []
    for _ in range(runs):
        proc = subprocess.Popen([sys.executable, "-c", "pass"])
        _, _, ru = os.wait4(proc.pid, 0)
        floor.append(ru.ru_utime + ru.ru_stime)
    med = {k: 1e3 * float(np.median(v)) for k, v in got.items() if k != "rc"}
    parted = sum(med[n] for n, _ in FIXED_PARTS if n in med)
    print(f"estimate on {bag.name}, fixed costs, CPU ms, median of {runs} fresh processes:")
    print(f"  {'the interpreter alone (python -c pass)':46s} {1e3 * float(np.median(floor)):7.1f}")
    print(f"  {'the command imports (cli.main, pipeline.estimate)':46s} {med['imports']:7.1f}")
    for name, _ in FIXED_PARTS:
        print(f"  {name:46s} {med.get(name, 0.0):7.1f}")
    print(f"  {'the rest of main (reading, estimating, writing)':46s} {med['main'] - parted:7.1f}")
    print(f"  {'whole process (rusage)':46s} {med['process']:7.1f}")


def dkf_check() -> None:
    from train_track_monitor.estimation.dkf import DKFParams, DualKalmanFilter, SteadyStateDKF
    from train_track_monitor.estimation.setup import build_estimator
    from train_track_monitor.sim.scenarios import simulate_scenario
    run = simulate_scenario(SCENARIOS["S2"], seed=1, duration_s=4.0)
    _, est, _ = build_estimator(None, 16, run.fs_Hz)
    model, n = est.model, 4000
    Y = run.accel[:n]
    t0 = time.perf_counter()
    p_tv, _ = DualKalmanFilter(model, DKFParams()).run(Y)
    t_tv = time.perf_counter() - t0
    t0 = time.perf_counter()
    p_ss = SteadyStateDKF(model, DKFParams()).run(Y)
    t_ss = time.perf_counter() - t0
    diff = np.abs(p_tv[2000:] - p_ss[2000:]).max() / np.abs(p_tv).max()
    print(f"steady-state vs time-varying DKF over 4 s: max |difference| after 2 s = {diff:.2e} of max |p|; "
          f"time-varying {t_tv:.3f} s, steady {t_ss:.4f} s ({t_tv / t_ss:.0f}x faster)")


if __name__ == "__main__":
    main()
