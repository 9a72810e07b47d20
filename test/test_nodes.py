"""The ROS 2 nodes, launch-free: nodes and a probe on one rclpy Context with an executor (issue 5)."""
from __future__ import annotations

import numpy as np
import pytest

from rosutil import add_nodes, params, ros_context, spin_until, spin_until_quiet  # noqa: I100 - skips without rclpy

import rclpy  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.serialization import deserialize_message  # noqa: E402
from sensor_msgs.msg import Imu, PointCloud2  # noqa: E402

from train_track_monitor.detection.defects import DetectorConfig  # noqa: E402
from train_track_monitor.io import messages as m  # noqa: E402
from train_track_monitor.io.bags import BagWriter, qos  # noqa: E402
from train_track_monitor.pipeline.estimate import run_estimate  # noqa: E402
from train_track_monitor.nodes.estimator import EstimatorNode  # noqa: E402
from train_track_monitor.nodes.simulator import SimulatorNode  # noqa: E402
from pathlib import Path  # noqa: E402
from train_track_monitor.pipeline.recording import DEFAULT_START_NS, run_messages  # noqa: E402
from train_track_monitor.sim.scenarios import SCENARIOS  # noqa: E402
from train_track_monitor.sim.scenarios import simulate_scenario  # noqa: E402

TYPES = {m.POINTCLOUD2: PointCloud2, m.IMU: Imu, m.ODOMETRY: Odometry, m.DIAGNOSTIC_ARRAY: DiagnosticArray}


class Probe:
    """A test node: records raw messages of chosen topics, publishes crafted ones."""

    def __init__(self, ctx, topics: dict[str, str], depth: int = 2000):
        self.node = rclpy.create_node("probe", context=ctx)
        self.got: dict[str, list[bytes]] = {t: [] for t in topics}
        for t, ty in topics.items():
            latched = t == m.TRUTH_DEFECTS_TOPIC
            from train_track_monitor.nodes.common import qos_profile
            self.node.create_subscription(TYPES[ty], t, lambda d, t=t: self.got[t].append(d),
                                          qos_profile(1 if latched else depth, transient_local=latched), raw=True)
        self.pubs = {}

    def publish(self, topic: str, msgtype: str, data: bytes) -> None:
        if topic not in self.pubs:
            from train_track_monitor.nodes.common import qos_profile
            self.pubs[topic] = self.node.create_publisher(TYPES[msgtype], topic, qos_profile(2000))
        self.pubs[topic].publish(data)


def profile_of(datas: list[bytes]) -> dict[str, np.ndarray]:
    from train_track_monitor.io.bags import BagContents, RawMessage
    from train_track_monitor.pipeline.recording import read_profile_topic
    raw = BagContents(None, [RawMessage(m.PROFILE_TOPIC, m.POINTCLOUD2, 0, d) for d in datas])
    return read_profile_topic(raw)


def offline_profile(tmp_path, messages: list[tuple[str, str, bytes]]) -> np.ndarray:
    """The offline `estimate` of the same messages (written to a bag first)."""
    bag = tmp_path / "captured"
    with BagWriter(bag) as bw:
        for topic in dict.fromkeys(t for t, _, _ in messages):
            bw.add_topic(topic, next(ty for t, ty, _ in messages if t == topic), qos(depth=1000))
        for k, (topic, _, data) in enumerate(messages):
            bw.write(topic, DEFAULT_START_NS + k, data)
    run_estimate(str(bag), str(tmp_path / "offline"))
    return np.loadtxt(tmp_path / "offline" / "profile.csv", delimiter=",", skiprows=1)


def assert_same_profile(node_prof, offline, min_points=1000):
    x = node_prof["x"]
    i = np.searchsorted(offline[:, 0], x - 1e-9)
    ok = (i < offline.shape[0])
    i, x = i[ok], x[ok]
    assert np.abs(offline[i, 0] - x).max() < 1e-6          # the same grid points
    assert x.size >= min_points
    for col, rail in ((1, "left"), (2, "right")):
        assert np.abs(offline[i, col] - node_prof[rail][ok]).max() <= 1e-9


@pytest.mark.parametrize("form, rate", [("block", 4.0), ("imu", 1.0)])
def test_live_profile_equals_offline_estimate(tmp_path, form, rate):
    inputs = [m.ACCEL_TOPIC] if form == "block" else [m.imu_topic(c) for c in m.CHANNELS]
    in_type = m.POINTCLOUD2 if form == "block" else m.IMU
    with ros_context() as (ctx, ex, nodes):
        # one Python thread runs all three nodes here (16 000 Imu callbacks per second of data):
        # deep queues let it catch up after the run instead of dropping samples
        est = EstimatorNode(context=ctx, parameter_overrides=params(input=form, imu_qos_depth=20000,
                                                                    accel_qos_depth=10000))
        probe = Probe(ctx, {m.PROFILE_TOPIC: m.POINTCLOUD2, m.ODOM_TOPIC: m.ODOMETRY,
                            **{t: in_type for t in inputs}}, depth=20000)
        sim = SimulatorNode(context=ctx, parameter_overrides=params(
            scenario="S1", duration_s=5.0, input=form, rate=rate, start_delay_s=0.0, wait_for_subscribers=2))
        add_nodes(ex, nodes, est, sim, probe.node)
        assert spin_until(ex, lambda: sim.finished, 30.0)
        spin_until(ex, lambda: est.intake.count.accepted == 5000, 30.0)
        spin_until(ex, lambda: False, 0.5)
        # the probe (one message per topic per executor cycle) trails what it records
        assert spin_until_quiet(ex, lambda: sum(len(g) for g in probe.got.values()))
        v = est.status_values()
        assert v["samples_accepted"] == 5000 and v["samples_rejected"] == 0 and v["messages_rejected"] == 0
        node_prof = profile_of(probe.got[m.PROFILE_TOPIC])
        captured = [(m.ODOM_TOPIC, m.ODOMETRY, d) for d in probe.got[m.ODOM_TOPIC]]
        for t in inputs:
            captured += [(t, in_type, d) for d in probe.got[t]]
    assert_same_profile(node_prof, offline_profile(tmp_path, captured), min_points=2500)


def test_replay_of_the_sample_bag_equals_estimate(tmp_path):
    bag = Path(__file__).resolve().parent.parent / "bags" / "sample_150kmh"
    with ros_context() as (ctx, ex, nodes):
        est = EstimatorNode(context=ctx, parameter_overrides=params(  # deep: no loss on a loaded machine
            accel_qos_depth=20000, odom_qos_depth=20000))
        probe = Probe(ctx, {m.PROFILE_TOPIC: m.POINTCLOUD2, m.DEFECTS_TOPIC: m.DIAGNOSTIC_ARRAY})
        sim = SimulatorNode(context=ctx, parameter_overrides=params(
            mode="replay", bag=str(bag), rate=6.0, start_delay_s=0.0, wait_for_subscribers=1))
        add_nodes(ex, nodes, est, sim, probe.node)
        assert spin_until(ex, lambda: sim.finished, 30.0)
        assert spin_until_quiet(ex, lambda: len(probe.got[m.PROFILE_TOPIC]))   # the estimator caught up
        node_prof = profile_of(probe.got[m.PROFILE_TOPIC])
        live_defects = [d for data in probe.got[m.DEFECTS_TOPIC]
                        for d in m.decode_defects(deserialize_message(data, DiagnosticArray))]
    run_estimate(str(bag), str(tmp_path / "offline"))
    offline = np.loadtxt(tmp_path / "offline" / "profile.csv", delimiter=",", skiprows=1)
    assert_same_profile(node_prof, offline, min_points=5000)
    # the same defects, as soon as final (the run's last window is judged only by estimate's finish)
    off = np.genfromtxt(tmp_path / "offline" / "defects.csv", delimiter=",", names=True, dtype=None,
                        encoding="utf-8")
    dc = DetectorConfig()                      # a defect is final margin + one hop after the profile passes it
    horizon = node_prof["x"].max() - (dc.margin_m + dc.hop_m)
    expect = sorted((str(d["rail"]), float(d["chainage_m"])) for d in np.atleast_1d(off) if d["chainage_m"] < horizon)
    got = sorted((d["rail"], d["chainage_m"]) for d in live_defects if d["chainage_m"] < horizon)
    # equal to what the two encodings carry: defects.csv 3 decimals, the message 6 significant digits
    assert len(expect) >= 8 and [r for r, _ in got] == [r for r, _ in expect], (got, expect)
    assert np.allclose([x for _, x in got], [x for _, x in expect], rtol=1e-5, atol=6e-4), (got, expect)
    assert all(d["level"] in ("monitor", "alert", "intervention", "immediate") for d in live_defects)


# ------------------------------------------------------------------ bad input
@pytest.fixture(scope="module")
def clean_run():
    return simulate_scenario(SCENARIOS["S1"], seed=4, duration_s=3.0)


def _clean_messages(run, input_form="block"):
    """(topic, type, bytes) of a run, without the ground truth."""
    out = []
    for _, msgs in run_messages(run, input_form, 50, DEFAULT_START_NS):
        for topic, _, data in msgs:
            if topic == m.ODOM_TOPIC:
                out.append((topic, m.ODOMETRY, data))
            elif topic == m.ACCEL_TOPIC:
                out.append((topic, m.POINTCLOUD2, data))
            elif topic.endswith("/imu"):
                out.append((topic, m.IMU, data))
    return out


def _drive(messages, est_params=None, per_spin=20, extra=None, settle_s=0.6):
    """Publish messages to an estimator node, then spin settle_s; returns (status values, profile
    points, /diagnostics)."""
    with ros_context() as (ctx, ex, nodes):
        est = EstimatorNode(context=ctx, parameter_overrides=params(**{"diagnostics_period_s": 0.25,
                                                                       **(est_params or {})}))
        probe = Probe(ctx, {m.PROFILE_TOPIC: m.POINTCLOUD2, m.DIAGNOSTICS_TOPIC: m.DIAGNOSTIC_ARRAY})
        add_nodes(ex, nodes, est, probe.node)
        n_imu = 0
        for k, (topic, ty, data) in enumerate(messages):
            if extra is not None:
                extra(k, est, ex)
            probe.publish(topic, ty, data)
            n_imu += ty == m.IMU
            if k == 0:
                spin_until(ex, lambda: probe.pubs[topic].get_subscription_count() > 0, 5.0)
            if k % per_spin == 0:
                if n_imu:       # the Imu form takes its messages every IMU_POLL_S: until it has them all
                    spin_until(ex, lambda: est.imu_messages >= n_imu, 5.0)
                for _ in range(5 if n_imu else per_spin + 5):   # one callback per message, and the timers
                    ex.spin_once(timeout_sec=0.0)
        spin_until(ex, lambda: False, settle_s)
        return est.status_values(), probe.got[m.PROFILE_TOPIC], probe.got[m.DIAGNOSTICS_TOPIC]


def _block(stamp, t, accel, frame="base_link"):
    return (m.ACCEL_TOPIC, m.POINTCLOUD2, m.encode_cloud(stamp, frame, {"t": t, **{c: accel[:, i]
                                                                                   for i, c in enumerate(m.CHANNELS)}}))


def _edit_blocks(run, fn):
    """Messages with each accel block replaced by fn(index, stamp, t, accel) -> list of messages."""
    out, k = [], 0
    for topic, ty, data in _clean_messages(run):
        if topic != m.ACCEL_TOPIC:
            out.append((topic, ty, data))
            continue
        blk = m.decode_accel_block(m.deserialize(data, m.POINTCLOUD2))
        out += fn(k, blk.stamp_ns, blk.t_s, blk.accel)
        k += 1
    return out


def test_nan_and_inf_samples(clean_run):
    def fn(k, st, t, a):
        if k == 20:
            a = a.copy()
            a[3, 2], a[7, 5] = np.nan, np.inf
        return [_block(st, t, a)]
    v, prof, _ = _drive(_edit_blocks(clean_run, fn))
    assert v["samples_nonfinite"] == 2 and v["samples_accepted"] == 3000 and v["profile_points"] > 1000


def test_saturated_channel(clean_run):
    def fn(k, st, t, a):
        if 10 <= k < 12:
            a = a.copy()
            a[:, 1] = 600.0                    # clipped at the ADC's limit
        return [_block(st, t, a)]
    v, _, _ = _drive(_edit_blocks(clean_run, fn), {"saturation_mps2": 500.0})
    assert v["values_saturated"] == 100 and v["samples_nonfinite"] == 0 and v["profile_points"] > 1000


def test_stamps_out_of_order_and_duplicated(clean_run):
    blocks = []

    def fn(k, st, t, a):
        blocks.append(_block(st, t, a))
        if k == 15:
            return [blocks[-1], blocks[-1]]                  # the same block twice
        if k == 25:
            return []                                        # held back ...
        if k == 26:
            return [blocks[-1], blocks[-2]]                  # ... and sent after the next one
        return [blocks[-1]]
    v, _, _ = _drive(_edit_blocks(clean_run, fn))
    assert v["samples_duplicated"] == 50 and v["samples_out_of_order"] == 50
    # the late block's samples are lost: a 50 ms hole, after which the filter restarts
    assert v["samples_accepted"] == 2950 and v["long_gaps"] == 1 and v["filter_restarts"] == 1
    assert v["profile_points"] > 1000


def test_gap_of_half_a_second(clean_run):
    v, prof, _ = _drive(_edit_blocks(clean_run, lambda k, st, t, a: [] if 20 <= k < 30 else [_block(st, t, a)]))
    assert v["long_gaps"] == 1 and v["filter_restarts"] == 1 and v["samples_accepted"] == 2500
    # 3 s of data: the hole (21 m) and the restart's wheelbase (20 m) are not in the profile
    x = profile_of(prof)["x"]
    assert v["profile_points"] > 500 and x.max() > 100.0 and np.diff(x).max() > 30.0


def test_one_channel_silent(clean_run):
    def fn(k, st, t, a):
        if k >= 20:
            a = a.copy()
            a[:, 3] = 0.0                                    # a dead sensor reads zero
        return [_block(st, t, a)]
    v, _, diags = _drive(_edit_blocks(clean_run, fn))
    assert v["silent_channels"] == "w2_right" and v["values_silenced"] > 500
    last = deserialize_message(diags[-1], DiagnosticArray).status[0]
    assert last.level in (bytes([1]), bytes([2])) or last.level in (1, 2)


@pytest.mark.parametrize("case, words", [("missing", "lacks field 'w4_right'"), ("type", "expected float64"),
                                         ("frame", "wrong frame")])
def test_bad_blocks_are_rejected(clean_run, case, words):
    def fn(k, st, t, a):
        if k != 12:
            return [_block(st, t, a)]
        cols = {"t": t, **{c: a[:, i] for i, c in enumerate(m.CHANNELS)}}
        if case == "missing":
            del cols["w4_right"]
            return [(m.ACCEL_TOPIC, m.POINTCLOUD2, m.encode_cloud(st, "base_link", cols))]
        if case == "frame":
            return [_block(st, t, a, frame="map")]
        msg = m.deserialize(m.encode_cloud(st, "base_link", cols), m.POINTCLOUD2)
        msg.fields[1].datatype = 7                            # FLOAT32
        return [(m.ACCEL_TOPIC, m.POINTCLOUD2, m.serialize(msg))]
    v, _, _ = _drive(_edit_blocks(clean_run, fn))
    assert v["messages_rejected"] == 1 and words in v["last_reject_reason"]
    assert v["samples_accepted"] == 2950 and v["long_gaps"] == 1 and v["profile_points"] > 1000


def test_wrong_imu_frame_and_late_samples(clean_run):
    msgs = _clean_messages(clean_run, "imu")
    k = [i for i, x in enumerate(msgs) if x[1] == m.IMU][5000]
    bad = m.deserialize(msgs[k][2], m.IMU)
    bad.header.frame_id = "imu_link"
    msgs[k] = (msgs[k][0], m.IMU, m.serialize(bad))
    v, _, _ = _drive(msgs, {"input": "imu"}, per_spin=200)
    assert v["messages_rejected"] == 1 and "wrong frame" in v["last_reject_reason"]
    assert v["instants_incomplete"] == 1 and v["profile_points"] > 1000


def test_odometry_absent_then_back(clean_run):
    msgs = _clean_messages(clean_run)
    n_odom = [t for t, _, _ in msgs].count(m.ODOM_TOPIC)
    seen = {}
    odom_seen = [0]

    def keep(msg):
        if msg[0] != m.ODOM_TOPIC:
            return True
        odom_seen[0] += 1
        return not (n_odom // 4 < odom_seen[0] <= 3 * n_odom // 4)
    msgs = [x for x in msgs if keep(x)]
    blocks = [i for i, x in enumerate(msgs) if x[0] == m.ACCEL_TOPIC]      # 60 blocks of 50 ms
    mid, late = blocks[30], blocks[42]        # 1.5 s and 2.1 s: inside the outage (0.75-2.25 s)

    def cut(k, est, ex):
        # in the outage (odometry from 1/4 to 3/4 of the run): what was published, the status
        if k == mid:
            seen["points_before"] = est.points_published
        if k == late:
            spin_until(ex, lambda: False, 1.7)               # odom_timeout_s (0.5 s) + a diagnostics period
            seen["points_during"] = est.points_published
            seen["absent"] = est.odom_absent()
    v, _, diags = _drive(msgs, extra=cut, per_spin=5)
    statuses = [deserialize_message(d, DiagnosticArray).status[0] for d in diags]
    assert seen["absent"] and any(s.level == bytes([2]) and "odometry absent" in s.message for s in statuses)
    # in the outage only what late (queued) odometry from before it still covers: under 4 m
    assert seen["points_during"] - seen["points_before"] < 100
    assert v["profile_points"] > seen["points_during"] + 1000       # resumed, the outage mapped afterwards
    assert not v["odom_absent"]


def test_block_form_publishes_one_profile_message_per_block(clean_run):
    # a block's odometry (sent before it) waits for it: mapped and published with its samples
    # (the callbacks called in the source's order, as the executor runs them when nothing is late)
    msgs = _clean_messages(clean_run)
    with ros_context() as (ctx, ex, nodes):
        est = EstimatorNode(context=ctx)
        add_nodes(ex, nodes, est)
        for topic, _, data in msgs:
            (est._on_block if topic == m.ACCEL_TOPIC else est._on_odom)(data)
        v = est.status_values()
    assert v["samples_accepted"] == clean_run.t_s.size and v["profile_points"] > 1000
    assert 0 < v["profile_blocks"] <= [t for t, _, _ in msgs].count(m.ACCEL_TOPIC)


def test_odometry_after_its_samples_is_mapped_without_another_block(clean_run):
    # the last second's odometry comes only after its blocks: held for a block that never comes,
    # the node maps it alone (ODOM_HOLD_S)
    msgs = _clean_messages(clean_run)
    stamps = [m.decode_odometry(m.deserialize(d, m.ODOMETRY))[0] if t == m.ODOM_TOPIC else None
              for t, _, d in msgs]
    cut = DEFAULT_START_NS + 2_000_000_000
    late = [x for x, st in zip(msgs, stamps) if st is not None and st >= cut]
    msgs = [x for x, st in zip(msgs, stamps) if st is None or st < cut] + late
    seen = {}

    def before_late(k, est, ex):
        if k == len(msgs) - len(late):
            spin_until(ex, lambda: False, 0.5)
            seen["points"] = est.points_published
    v, _, _ = _drive(msgs, extra=before_late)
    assert v["samples_accepted"] == clean_run.t_s.size and seen["points"] > 500
    assert v["profile_points"] > seen["points"] + 500      # the last second mapped by its late odometry


def test_parameters_refused_with_reason_and_old_value_kept():
    from rclpy.parameter import Parameter
    with ros_context() as (ctx, ex, nodes):
        est = EstimatorNode(context=ctx)
        nodes.append(est)
        res = est.set_parameters([Parameter("saturation_mps2", value=-5.0)])[0]
        assert not res.successful and "saturation_mps2" in res.reason
        assert est.get_parameter("saturation_mps2").value == 490.0
        assert est.set_parameters([Parameter("saturation_mps2", value=300.0)])[0].successful
        assert est.intake.saturation == 300.0
        assert not est.set_parameters([Parameter("modes", value=8)])[0].successful     # read-only
        assert not est.set_parameters([Parameter("defect_limits", value="x.yaml")])[0].successful   # read-only
        assert est.est.detector.limits.defects_mm["weld"][0] == 0.3     # config/limits.yaml
        d = est.describe_parameter("Qv")
        assert "N^2" in d.description and d.floating_point_range[0].to_value == 1e30
    with ros_context() as (ctx, ex, nodes), pytest.raises(ValueError, match="input must be one of"):
        EstimatorNode(context=ctx, parameter_overrides=params(input="serial"))


def test_simulator_and_recorder_report_on_diagnostics(tmp_path):
    from train_track_monitor.nodes.recorder import RecorderNode
    with ros_context() as (ctx, ex, nodes):
        sim = SimulatorNode(context=ctx, parameter_overrides=params(duration_s=2.0, start_delay_s=0.0))
        rec = RecorderNode(context=ctx, parameter_overrides=params(bag=str(tmp_path / "b"),
                                                                   topics=["odom", "not/there"]))
        probe = Probe(ctx, {m.DIAGNOSTICS_TOPIC: m.DIAGNOSTIC_ARRAY})
        add_nodes(ex, nodes, sim, rec, probe.node)

        def names():
            out = {}
            for d in probe.got[m.DIAGNOSTICS_TOPIC]:
                for st in deserialize_message(d, DiagnosticArray).status:
                    out[st.name] = st
            return out
        assert spin_until(ex, lambda: {"train_track_monitor/simulator", "train_track_monitor/recorder"} <= set(names()),
                          5.0)
        st = names()["train_track_monitor/recorder"]
        assert st.level == bytes([1]) and "not/there" in st.message          # WARN: a topic never seen
        assert rec.count.get("odom", 0) > 0
    assert (tmp_path / "b" / "metadata.yaml").is_file()
