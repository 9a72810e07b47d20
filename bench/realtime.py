"""Benchmark: simulator_node -> estimator_node across processes, in real time (issue 5).

    python bench/realtime.py [--duration 60] [--input block|imu] [--load] [--vs TREE] [--repeat N]

Starts both executables (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, a domain
of their own), lets the simulator publish S2 (150 km/h, 8 x 1 kHz) in real
time, and listens to the estimator's /diagnostics. Prints: samples
accepted / missing / rejected (no sample lost means accepted = 1000 x
duration and missing = 0), the estimator's CPU (user + system time of its
process, from /proc): % of one core over the run, and CPU seconds per second
of data (which the machine's other load disturbs less: a busy machine
stretches the wall time, not the work), the profile messages per second, and
the profile latency (p50 / p95 / max over every published point, from the
moment the point could be final, the stamp of the last wheelset's sample
there, to its publication), the time from the estimator's start to its
first profile message (its model from the disk cache: the bench builds it
once first; the simulator is started first and publishes once the estimator
subscribes), and the input lag (how far processing is behind the input,
/diagnostics ``input_lag_s``) in the first and the last 10 s: growth means a
backlog. ``--load`` keeps one of the cores busy with a competing process for
the run (the input lag shows whether the node keeps up).

``--replay`` runs no simulator: the estimator node in this process, its callbacks called
with the messages of an S2 run (``run_messages``, 20-sample blocks, odometry at 100 Hz) in
their order, a burst (the odometry and the block it precedes) every ``--gap-ms`` of wall time
(20: as live; 0: back to back), a subscriber to the profile in another process (publishing
costs what it costs live); prints the callbacks' CPU (this thread's) per second of data,
the profile messages per second of data, and with ``--profile FILE`` a cProfile of the
callbacks (``python -m pstats FILE``).

``--vs TREE`` runs the estimator alternately from this source tree and from
TREE (another checkout, e.g. main's: its package on PYTHONPATH; the
simulator always from this one), ``--repeat`` times each, and prints each
figure's median per tree with the machine's load average at each run.
"""
from __future__ import annotations

import argparse
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent.parent


def claim_domain(first: int = 102, last: int = 200) -> int:
    """A ROS domain no other bench holds (an flock per domain, held until this process ends), above
    the suite's 1-101 (tools/test.sh's and test/rosutil's): one found on a suite's domain heard its
    estimators' /diagnostics."""
    import fcntl
    locks = Path(tempfile.gettempdir()) / "ttm_ros_domains"
    locks.mkdir(exist_ok=True)
    for domain in range(first, last + 1):
        fh = open(locks / f"{domain}.lock", "a")
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.close()
            continue
        _CLAIMED.append(fh)
        return domain
    raise SystemExit(f"no free ROS domain in {first}-{last}: pass --domain")


_CLAIMED: list = []                                 # the open lock files (closing one releases its domain)


def cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as fh:
        f = fh.read().rsplit(")", 1)[1].split()
    return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")


def exe(name: str) -> list[str]:
    """A node run from source (``-m``): the tree on PYTHONPATH decides which (not an installed script)."""
    return [sys.executable, "-m", f"train_track_monitor.nodes.{name.split('_')[0]}"]


def tree_env(tree: Path) -> dict:
    return dict(os.environ, PYTHONPATH=os.pathsep.join([str(tree), os.environ.get("PYTHONPATH", "")]))


def run_once(node, args, tree: Path) -> dict:
    """One run: the simulator from this tree, the estimator from ``tree``."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import Imu, PointCloud2

    last: dict = {}
    first_profile, first_input, ready, profiles = [], [], [], [0]
    lags: list[tuple[float, float]] = []
    overloaded: list[bool] = []

    def on_diag(msg):
        for st in msg.status:
            if st.name == "train_track_monitor/estimator":
                if not ready:
                    ready.append(time.monotonic())
                last.update({kv.key: kv.value for kv in st.values})
                if "input_lag_s" in last:
                    lags.append((time.monotonic(), float(last["input_lag_s"])))
                    overloaded.append(last.get("overloaded") == "True")

    def on_profile(_):
        profiles[0] += 1
        if not first_profile:
            first_profile.append(time.monotonic())

    def on_input(_):
        if not first_input:
            first_input.append(time.monotonic())
    subs = [node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10),
            node.create_subscription(PointCloud2, "roughness/profile", on_profile, 100, raw=True)]
    probe = [node.create_subscription(PointCloud2, "axle_box/accel", on_input, 10, raw=True)
             if args.input == "block" else
             node.create_subscription(Imu, "axle_box/w1_left/imu", on_input, 10, raw=True)]
    env, env_est = tree_env(HERE), tree_env(tree)
    logdir = env["ROS_LOG_DIR"]
    # the simulator first, then the estimator once the simulator is up: the time to the first
    # profile is the estimator's own start-up (imports, cached model, discovery) and the wheelbase
    # of data the first point needs; the simulator waits for the estimator's subscriptions
    # (and, on axle_box/accel, the bench's probe), then publishes at once
    sim = subprocess.Popen(exe("simulator_node") + ["--ros-args", "-p", "scenario:=S2", "-p",
                                                    f"duration_s:={args.duration}", "-p", f"input:={args.input}",
                                                    "-p", f"wait_for_subscribers:={2 if args.input == 'block' else 1}",
                                                    "-p", "start_delay_s:=0.0", "-p", "shutdown_when_done:=true"],
                           env=env, cwd=HERE, stdout=subprocess.DEVNULL,
                           stderr=open(os.path.join(logdir, "sim.log"), "a"))
    in_topic = "axle_box/accel" if args.input == "block" else "axle_box/w1_left/imu"
    while node.count_publishers(in_topic) == 0 and sim.poll() is None:
        rclpy.spin_once(node, timeout_sec=0.05)
    load = os.getloadavg()[0]
    t_start = time.monotonic()
    # cwd: ``python -m`` puts the working directory first on sys.path, ahead of PYTHONPATH (run from a
    # checkout, both trees' estimators would be that checkout's)
    est = subprocess.Popen(exe("estimator_node") + ["--ros-args", "-p", f"input:={args.input}"], env=env_est,
                           cwd=tree, stdout=subprocess.DEVNULL, stderr=open(os.path.join(logdir, "est.log"), "a"))
    cpu0 = t0 = acc0 = None
    try:
        while sim.poll() is None:
            rclpy.spin_once(node, timeout_sec=0.1)
            if first_input and probe:
                node.destroy_subscription(probe.pop())
            if cpu0 is None and int(last.get("samples_received", "0")) > 0:
                cpu0, t0, acc0 = cpu_s(est.pid), time.monotonic(), int(last["samples_accepted"])
        cpu_run = cpu_s(est.pid) - cpu0 if cpu0 is not None else float("nan")
        wall_run = time.monotonic() - t0 if t0 is not None else float("nan")
        end = time.monotonic() + 2.5              # the last diagnostics, the estimator's last work
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.1)
        cpu_all = cpu_s(est.pid) - cpu0 if cpu0 is not None else float("nan")
    finally:
        est.send_signal(signal.SIGINT)
        est.wait(10)
        for s in subs + probe:
            node.destroy_subscription(s)
    acc = int(last.get("samples_accepted", "0"))
    data_s = (acc - acc0) / 1000.0 if acc0 is not None else float("nan")
    t_end = lags[-1][0] if lags else 0.0
    head = [v for t, v in lags if t <= lags[0][0] + 10] if lags else [float("nan")]
    tail = [v for t, v in lags if t >= t_end - 10] if lags else [float("nan")]
    return {
        "load": load, "accepted": acc, "missing": int(last.get("samples_missing", "0")),
        "rejected": int(last.get("samples_rejected", "0")),
        "cpu_pct": 100 * cpu_run / wall_run, "cpu_ms_per_data_s": 1000 * cpu_all / data_s if data_s else float("nan"),
        "profile_msgs_per_s": profiles[0] / args.duration,
        **{f"lat_{k}": float(last.get(f"latency_{k}_ms_all", "nan")) for k in ("p50", "p95", "max")},
        "first_profile_s": first_profile[0] - t_start if first_profile else float("nan"),
        "first_input_s": first_input[0] - t_start if first_input else float("nan"),
        "first_diag_s": ready[0] - t_start if ready else float("nan"),
        "lag_head_s": max(head), "lag_tail_s": max(tail), "lag_max_s": max([v for _, v in lags] or [float("nan")]),
        "overloaded": sum(overloaded), "periods": len(overloaded),
        "rtf": float(last.get("real_time_factor", "nan")), "nis": last.get("nis_mean"),
        "points": last.get("profile_points"), "blocks": last.get("profile_blocks"),
    }


def _listener(duration_s: float) -> None:
    """--replay's subscriber to the profile (another process: the estimator publishes to a reader)."""
    import rclpy
    from sensor_msgs.msg import PointCloud2

    from train_track_monitor.io import messages as m
    from train_track_monitor.nodes.common import qos_profile
    rclpy.init()
    node = rclpy.create_node("bench_replay_listener")
    node.create_subscription(PointCloud2, m.PROFILE_TOPIC, lambda _: None, qos_profile(100), raw=True)
    end = time.monotonic() + duration_s
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.1)


def replay(args) -> None:
    """The estimator's callbacks in this process over an S2 run's messages (see the module docstring)."""
    import cProfile

    import numpy as np
    import rclpy

    from train_track_monitor.io import messages as m
    from train_track_monitor.nodes.estimator import EstimatorNode
    from train_track_monitor.pipeline.recording import DEFAULT_START_NS, run_messages
    from train_track_monitor.sim.scenarios import SCENARIOS, simulate_scenario
    run = simulate_scenario(SCENARIOS["S2"], seed=1, duration_s=args.duration)
    bursts, burst, ends_ns = [], [], []
    for done, msgs in run_messages(run, args.input, 20, DEFAULT_START_NS):
        for topic, _, data in msgs:
            if topic == m.ODOM_TOPIC or topic == m.ACCEL_TOPIC:
                burst.append((topic == m.ACCEL_TOPIC, data))
            if topic == m.ACCEL_TOPIC:
                bursts.append(burst)
                ends_ns.append(DEFAULT_START_NS + int(round(run.t_s[done - 1] * 1e9)))   # its last sample
                burst = []
    if args.input != "block":
        raise SystemExit("--replay: block input only (the Imu form is polled from DDS)")
    rclpy.init()
    est = EstimatorNode()
    listener = subprocess.Popen([sys.executable, "-c", f"import sys; sys.path.insert(0, {str(HERE / 'bench')!r}); "
                                 f"import realtime; realtime._listener({args.duration * 3 + 30})"], env=os.environ)
    end = time.monotonic() + 10
    while est.pub_profile.get_subscription_count() == 0 and time.monotonic() < end:
        time.sleep(0.05)
    spent: dict[str, float] = {}
    # latency in stream time: a burst is processed at the stamp of its block's last sample (when the
    # simulator sends it); the node's own figure uses the wall clock, which the replay's stamps are not
    now_ns, lat_ms = [0], []
    publish = est._publish

    def publish_stamped(blocks):
        for b in blocks:
            if b.x_m.size:
                lat_ms.extend(((now_ns[0] - b.final_stamp_ns) * 1e-6).tolist())
        return publish(blocks)
    est._publish = publish_stamped

    def timed(name, fn):
        def wrapper(*a):
            c = time.thread_time()
            try:
                return fn(*a)
            finally:
                spent[name] = spent.get(name, 0.0) + time.thread_time() - c
        return wrapper
    # where the callbacks' CPU goes ("outputs" holds "encode profile" and "publish profile")
    for name, obj, attr in (("decode", est._block_layout, "read"), ("conditioner", est.cond, "add"),
                            ("core: samples", est.est, "add_samples"), ("core: odometry", est.est, "add_odometry"),
                            ("core: odometry", est.est, "add_odometry_many"), ("encode profile", m, "encode_rails"),
                            ("publish profile", est.pub_profile, "publish"), ("outputs", est, "_publish")):
        if obj is not None:
            setattr(obj, attr, timed(name, getattr(obj, attr)))
    polled = None
    if not hasattr(est, "_on_odom"):                   # a tree whose node takes odometry with the input

        class Waiting:                                  # its polled subscription, fed from here
            waiting: list = []

            def take(self):
                out, self.waiting[:] = list(self.waiting), []
                return out
        est._odom_sub.destroy()
        polled = est._odom_sub = Waiting()
    prof = cProfile.Profile() if args.profile else None
    cpu, gap = 0.0, args.gap_ms * 1e-3
    next_t = time.monotonic()
    try:
        for k, burst in enumerate(bursts):
            next_t += gap
            while time.monotonic() < next_t:
                time.sleep(max(0.0, next_t - time.monotonic()))
            now_ns[0] = ends_ns[k]
            c0 = time.thread_time()
            if prof is not None:
                prof.enable()
            for is_block, data in burst:
                if is_block:
                    est._on_block(data)
                elif polled:
                    polled.waiting.append(data)         # taken with the next block
                else:
                    est._on_odom(data)
            if k % 50 == 49:
                est.diagnostics.publish()               # the 1 s diagnostics timer's work
            if prof is not None:
                prof.disable()
            cpu += time.thread_time() - c0
    finally:
        listener.kill()
        est.destroy_node()
        rclpy.try_shutdown()
    data_s = est.intake.count.accepted / 1000.0
    print(f"replay of {args.duration:.0f} s S2 ({len(bursts)} blocks, gap {args.gap_ms:g} ms): callbacks "
          f"{1000 * cpu / data_s:.1f} ms CPU per data s, "
          f"{est.blocks_published / data_s:.1f} profile messages "
          f"per data s, {est.points_published} points")
    print("  of which (ms CPU per data s): " + ", ".join(f"{k} {1000 * v / data_s:.1f}" for k, v in spent.items())
          + " (outputs: encoding, publishing, latency and defects)")
    lat = np.array(lat_ms)
    print(f"  profile latency in stream time (publication at its burst's last sample stamp, no transport): "
          f"p50 {np.percentile(lat, 50):.1f} ms, p95 {np.percentile(lat, 95):.1f} ms, max {lat.max():.1f} ms")
    if prof is not None:
        prof.dump_stats(args.profile)


def report(args, r: dict) -> None:
    n = int(args.duration * 1000)
    print(f"{args.input} input, {args.duration:.0f} s of 8 x 1 kHz, {os.cpu_count()} cores, load average "
          f"{r['load']:.1f} at the start:")
    print(f"  samples accepted {r['accepted']} of {n}, missing {r['missing']}, rejected {r['rejected']}: "
          f"{'no sample lost' if r['accepted'] == n and r['missing'] == 0 else 'SAMPLES LOST'}")
    print(f"  estimator CPU {r['cpu_pct']:.1f} % of one core, {r['cpu_ms_per_data_s']:.0f} ms per second of "
          f"data (user + system, /proc); {r['profile_msgs_per_s']:.1f} profile messages/s")
    print(f"  profile latency over the run: p50 {r['lat_p50']:.1f} ms, p95 {r['lat_p95']:.1f} ms, "
          f"max {r['lat_max']:.1f} ms")
    print(f"  start-up: first profile {r['first_profile_s']:.2f} s after the estimator's start (the simulator up "
          f"before it; first input {r['first_input_s']:.2f} s, first /diagnostics {r['first_diag_s']:.2f} s after it)")
    print(f"  input lag: first 10 s max {r['lag_head_s']:.3f} s, last 10 s max {r['lag_tail_s']:.3f} s, max "
          f"{r['lag_max_s']:.3f} s; reported overloaded in {r['overloaded']} of {r['periods']} diagnostics periods"
          + (" (one core kept busy by a competing process)" if args.load else ""))
    print(f"  estimator real-time factor {r['rtf']:.1f} (data s / callback s; > 1 keeps up), "
          f"mean NIS {r['nis']}, profile points {r['points']} in {r['blocks']} messages")


COLUMNS = [("cpu_pct", "CPU %", "{:.1f}"), ("cpu_ms_per_data_s", "CPU ms/data s", "{:.0f}"),
           ("lat_p50", "p50 ms", "{:.1f}"), ("lat_p95", "p95 ms", "{:.1f}"), ("lat_max", "max ms", "{:.0f}"),
           ("first_profile_s", "first profile s", "{:.2f}"), ("profile_msgs_per_s", "profile msg/s", "{:.1f}"),
           ("lag_tail_s", "lag last 10 s", "{:.3f}"), ("lost", "lost", "{:.0f}"), ("load", "load avg", "{:.1f}")]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--input", choices=("block", "imu"), default="block")
    ap.add_argument("--domain", type=int, help="ROS domain (default: one of 102-200 no other bench holds)")
    ap.add_argument("--load", action="store_true", help="a competing process keeps one core busy")
    ap.add_argument("--vs", type=Path, help="another source tree: its estimator alternately with this one's")
    ap.add_argument("--repeat", type=int, default=3, help="runs per tree with --vs")
    ap.add_argument("--replay", action="store_true", help="the node's callbacks in this process, no simulator")
    ap.add_argument("--gap-ms", type=float, default=20.0, help="--replay: wall time between bursts")
    ap.add_argument("--profile", help="--replay: a cProfile of the callbacks to this file")
    args = ap.parse_args()
    from train_track_monitor.estimation.setup import build_estimator
    build_estimator(None, 16, 1000.0)            # the node's model into the cache (as after a first start)
    if args.vs is not None:                      # and the other tree's, whose cache key may differ
        subprocess.run([sys.executable, "-c", "from train_track_monitor.estimation.setup import build_estimator; "
                        "build_estimator(None, 16, 1000.0)"], check=True, env=tree_env(args.vs.resolve()))
    if args.domain is None:                      # two benches (or a suite) on one domain hear each other
        args.domain = claim_domain()
    os.environ.update(ROS_DOMAIN_ID=str(args.domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                      ROS_LOG_DIR=tempfile.mkdtemp(prefix="ttm_rt_"))
    if args.replay:
        return replay(args)
    import rclpy
    rclpy.init()
    node = rclpy.create_node("bench_realtime")
    hog = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if args.load else None
    trees = [("this", HERE)] + ([("vs", args.vs.resolve())] if args.vs is not None else [])
    runs: dict[str, list[dict]] = {name: [] for name, _ in trees}
    try:
        for i in range(1 if args.vs is None else args.repeat):
            for name, tree in (trees if i % 2 == 0 else trees[::-1]):
                r = run_once(node, args, tree)
                r["lost"] = int(args.duration * 1000) - r["accepted"] + r["missing"]
                runs[name].append(r)
                if args.vs is not None:
                    print(f"run {i + 1} {name} ({tree}):", flush=True)
                report(args, r)
    finally:
        if hog is not None:
            hog.kill()
        node.destroy_node()
        rclpy.try_shutdown()
    if args.vs is not None:
        print(f"\nmedians of {args.repeat} runs each ({args.input} input, {args.duration:.0f} s"
              f"{', one core kept busy' if args.load else ''}):")
        print("| tree | " + " | ".join(h for _, h, _ in COLUMNS) + " |")
        print("|---" * (len(COLUMNS) + 1) + "|")
        for name, tree in trees:
            med = {k: statistics.median(r[k] for r in runs[name]) for k, _, _ in COLUMNS}
            print(f"| {name} ({tree}) | " + " | ".join(f.format(med[k]) for k, _, f in COLUMNS)
                  + " |")


if __name__ == "__main__":
    main()
