"""Soak: estimator_node on 30 min of replayed data at 4x, one fault every 30 s (issue 11).

    python bench/soak.py [--minutes 30] [--rate 4] [--fault-every 30] [--base 60]

Starts ``estimator_node`` as its own process (a domain of its own, discovery on
this host) and publishes to it, in stream time x ``rate``, a simulated S5 run
of ``--base`` seconds replayed end to end (stamps and chainage continue) for
``--minutes``. Every ``--fault-every`` seconds of stream time one fault from
FAULTS goes in, in turn. Prints, per fault: whether the node was alive after
it, whether /diagnostics kept coming, and how long (stream time) until a
profile point became final after it (the node must resume within 2 s of
valid data); then the node's RSS after the first minute and at the end (growth
<= 10 % is flat), samples accepted and the counters of every fault kind.
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "test"))

from faultdata import encode, items  # noqa: E402
from train_track_monitor.io import messages as m  # noqa: E402
from train_track_monitor.sim.scenarios import SCENARIOS, simulate_scenario  # noqa: E402

BLOCK_NS = 50_000_000
ODOM_NS = 10_000_000


def rss_kB(pid: int) -> int:
    with open(f"/proc/{pid}/status") as fh:
        return int(next(line for line in fh if line.startswith("VmRSS")).split()[1])


class Stream:
    """The base run replayed end to end: stamps and chainage continue; persistent faults
    (a relocalisation, a clock step) shift everything after them."""

    def __init__(self, base: list[list], period_ns: int, length_m: float):
        self.base, self.period_ns, self.length_m = base, period_ns, length_m
        self.t_shift, self.s_shift = 0, 0.0

    def at(self, k: int) -> list:
        loop, i = divmod(k, len(self.base))
        it = list(self.base[i])
        it[1] = it[1] + loop * self.period_ns + self.t_shift
        if it[0] == "odom":
            it[2] = it[2] + loop * self.length_m + self.s_shift
        return it


def _garbage(it):
    return [("raw", m.ACCEL_TOPIC, m.POINTCLOUD2, b"\x00\x01\x00\x00" + os.urandom(200))]


def _shifted(field, by):
    def fault(it):
        it = list(it)
        it[field] = it[field] + by
        return [it]
    return fault


FAULTS = {   # name: (message kind it replaces, what it becomes) or a persistent change of the stream
    "odometry chainage 1e9 m": ("odom", lambda it: [[it[0], it[1], 1e9, it[3]]]),
    "odometry chainage 1e5 m": ("odom", lambda it: [[it[0], it[1], 1e5, it[3]]]),
    "odometry +1000 m outlier": ("odom", _shifted(2, 1000.0)),
    "odometry an hour ahead": ("odom", _shifted(1, 3600 * 10**9)),
    "NaN odometry": ("odom", lambda it: [[it[0], it[1], float("nan"), it[3]]]),
    "Inf speed": ("odom", lambda it: [[it[0], it[1], it[2], float("inf")]]),
    "accel block an hour ahead": ("accel", _shifted(1, 3600 * 10**9)),
    "duplicated block": ("accel", lambda it: [it, it]),
    "NaN/Inf samples": ("accel", lambda it: [[it[0], it[1], it[2], np.where(np.arange(it[3].size).reshape(
        it[3].shape) % 97 == 0, np.nan, it[3])]]),
    "saturated channel": ("accel", lambda it: [[it[0], it[1], it[2], np.column_stack([np.full(len(it[2]), 600.0),
                                                                                      it[3][:, 1:]])]]),
    "undecodable block": ("accel", _garbage),
    "half a second lost": ("gap", 10),
    "10x burst for 1 s": ("burst", 20),
    "chainage re-localised 100 m back": ("relocalise", -100.0),
    "clock 2 s back": ("clock", -2 * 10**9),
}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--rate", type=float, default=4.0)
    ap.add_argument("--fault-every", type=float, default=30.0)
    ap.add_argument("--base", type=float, default=60.0, help="seconds of simulated run, replayed end to end")
    ap.add_argument("--domain", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "0")) % 100 + 101)
    args = ap.parse_args()
    run = simulate_scenario(SCENARIOS["S5"], seed=7, duration_s=args.base)
    base = items(run)
    period_ns = int(round(args.base * 1e9))
    stream = Stream(base, period_ns, float(run.chainage_m[-1] - run.chainage_m[0] + run.speed_mps[-1] / run.fs_Hz))

    logdir = tempfile.mkdtemp(prefix="ttm_soak_")
    env = dict(os.environ, ROS_DOMAIN_ID=str(args.domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               ROS_LOG_DIR=logdir)
    os.environ.update(env)
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import PointCloud2
    from rclpy.serialization import deserialize_message
    from train_track_monitor.nodes.common import qos_profile

    exe = shutil.which("estimator_node") or sys.executable
    cmd = [exe] if exe != sys.executable else [exe, "-m", "train_track_monitor.nodes.estimator"]
    node_proc = subprocess.Popen(cmd + ["--ros-args", "-p", "accel_qos_depth:=1000"], env=env,
                                 stdout=subprocess.DEVNULL, stderr=open(os.path.join(logdir, "est.log"), "w"))
    rclpy.init()
    node = rclpy.create_node("soak")
    pubs = {m.ACCEL_TOPIC: node.create_publisher(PointCloud2, m.ACCEL_TOPIC, qos_profile(1000)),
            m.ODOM_TOPIC: node.create_publisher(Odometry, m.ODOM_TOPIC, qos_profile(1000))}
    profile_stamps: list[int] = []
    diags: list[tuple[float, object]] = []
    node.create_subscription(PointCloud2, m.PROFILE_TOPIC,
                             lambda d: profile_stamps.append(m.stamp_ns(m.deserialize(d, m.POINTCLOUD2).header)),
                             qos_profile(1000), raw=True)
    node.create_subscription(DiagnosticArray, m.DIAGNOSTICS_TOPIC,
                             lambda d: diags.append((time.monotonic(), deserialize_message(d, DiagnosticArray))),
                             qos_profile(100), raw=True)
    t_end = time.monotonic() + 30.0
    while time.monotonic() < t_end and not (pubs[m.ACCEL_TOPIC].get_subscription_count() and
                                            pubs[m.ODOM_TOPIC].get_subscription_count()):
        rclpy.spin_once(node, timeout_sec=0.1)

    names = list(FAULTS)
    n_total = int(args.minutes * 60e9 / period_ns * len(base))
    fault_every_ns = int(args.fault_every * 1e9)
    first_ns = base[0][1]
    next_fault_ns, fault_i = first_ns + fault_every_ns, 0
    log: list[dict] = []
    burst_left = 0
    wall0, rss_1min = time.monotonic(), None
    k = 0
    while k < n_total:
        it = stream.at(k)
        st = it[1] - stream.t_shift if it[0] in ("odom", "accel") else it[1]
        out = [it]
        if it[1] >= next_fault_ns and node_proc.poll() is None:
            name = names[fault_i % len(names)]
            kind, what = FAULTS[name]
            applied = kind in ("gap", "burst", "relocalise", "clock") or kind == it[0]
            if applied:
                fault_i += 1
                next_fault_ns += fault_every_ns
                log.append({"fault": name, "stamp": it[1], "wall": time.monotonic(), "diags": len(diags)})
                if kind == it[0]:
                    out = what(it)
                elif kind == "gap":                       # what blocks (and their odometry) never arrive
                    skipped = 0
                    while skipped < what:
                        skipped += stream.at(k)[0] == "accel"
                        k += 1
                    it = stream.at(k)
                    st, out = it[1] - stream.t_shift, [it]
                    log[-1]["stamp"] = it[1]
                elif kind == "burst":
                    burst_left = what * 6
                elif kind == "relocalise":
                    stream.s_shift += what
                    out = [stream.at(k)]
                elif kind == "clock":
                    stream.t_shift += what
                    out = [stream.at(k)]
                    log[-1]["stamp"] = out[0][1]
        # pace: stream time x rate (a burst goes out at once)
        due = wall0 + (st - first_ns) * 1e-9 / args.rate
        if burst_left > 0:
            burst_left -= 1
        else:
            while time.monotonic() < due:
                rclpy.spin_once(node, timeout_sec=max(0.0, min(0.005, due - time.monotonic())))
        for o in out:
            if o[0] == "raw":
                pubs[o[1]].publish(o[3])
            else:
                topic, _, data = encode(o)
                pubs[topic].publish(data)
        k += 1
        if rss_1min is None and time.monotonic() - wall0 > 60.0 / args.rate and node_proc.poll() is None:
            rss_1min = rss_kB(node_proc.pid)
    end = time.monotonic() + 3.0
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
    alive = node_proc.poll() is None
    rss_end = rss_kB(node_proc.pid) if alive else None
    last_values = {}
    for _, arr in diags[-3:]:
        for s in arr.status:
            if s.name == "train_track_monitor/estimator":
                last_values = {kv.key: kv.value for kv in s.values}
    node_proc.send_signal(2)
    try:
        node_proc.wait(10)
    except subprocess.TimeoutExpired:
        node_proc.kill()
    node.destroy_node()
    rclpy.try_shutdown()

    ps = np.array(sorted(profile_stamps), np.int64) if profile_stamps else np.zeros(0, np.int64)
    print(f"soak: {args.minutes:g} min of S5 ({args.base:g} s replayed end to end) at {args.rate:g}x, a fault every "
          f"{args.fault_every:g} s; {len(log)} faults; estimator_node {'alive' if alive else 'DEAD'} at the end")
    print(f"{'fault':36s} {'diag after':>10s} {'profile after (s)':>18s}")
    survived = 0
    for j, f in enumerate(log):
        stop = log[j + 1]["wall"] if j + 1 < len(log) else time.monotonic()
        diag_after = sum(1 for t, _ in diags if f["wall"] < t <= stop)
        after = ps[(ps > f["stamp"]) & (ps <= f["stamp"] + 2 * 10**9)]   # (after a clock step: the new timeline)
        resume = (after[0] - f["stamp"]) * 1e-9 if after.size else float("inf")
        ok = diag_after > 0 and resume <= 2.0
        survived += ok
        print(f"{f['fault']:36s} {diag_after:10d} {resume:18.2f}{'' if ok else '   <- not within 2 s'}")
    if rss_1min and rss_end:
        print(f"RSS after the first minute {rss_1min / 1024:.1f} MB, at the end {rss_end / 1024:.1f} MB: "
              f"growth {100 * (rss_end - rss_1min) / rss_1min:+.1f} %")
    print(f"faults survived (node alive, /diagnostics on, profile within 2 s): {survived} of {len(log)}")
    keys = ("samples_accepted", "samples_rejected", "samples_future", "stamp_resyncs", "odom_outliers",
            "odom_nonfinite", "relocalisations", "messages_rejected", "filter_restarts", "internal_errors",
            "profile_points")
    print("last /diagnostics: " + ", ".join(f"{k_} {last_values.get(k_, '?')}" for k_ in keys))


if __name__ == "__main__":
    main()
