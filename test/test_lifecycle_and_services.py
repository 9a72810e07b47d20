"""The managed estimator through lifecycle_msgs services, ~/reset and ~/save_calibration, the defect markers.

Launch-free: nodes and clients on their own rclpy Context and executor (rosutil).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rosutil import add_nodes, params, ros_context, spin_until, spin_until_quiet  # noqa: I100 - skips without rclpy

import rclpy  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from lifecycle_msgs.msg import State, Transition  # noqa: E402
from lifecycle_msgs.srv import ChangeState, GetState  # noqa: E402
from rcl_interfaces.msg import Log  # noqa: E402
from rclpy.serialization import deserialize_message  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402
from test_nodes import Probe, _clean_messages, assert_same_profile, offline_profile, profile_of  # noqa: E402
from visualization_msgs.msg import Marker, MarkerArray  # noqa: E402

from train_track_monitor.estimation.settings import SETTINGS, config_values, load_params  # noqa: E402
from train_track_monitor.io import messages as m  # noqa: E402
from train_track_monitor.nodes.common import qos_profile  # noqa: E402
from train_track_monitor.nodes.estimator import EstimatorNode  # noqa: E402
from train_track_monitor.nodes.estimator_lifecycle import EstimatorLifecycleNode  # noqa: E402
from train_track_monitor.nodes.markers import MARKERS_TOPIC, DefectMarkers  # noqa: E402
from train_track_monitor.nodes.simulator import SimulatorNode  # noqa: E402
from train_track_monitor.sim.scenarios import SCENARIOS, simulate_scenario  # noqa: E402

SAMPLE_BAG = Path(__file__).resolve().parent.parent / "bags" / "sample_150kmh"


@pytest.fixture(scope="module")
def run_messages_s1():
    return _clean_messages(simulate_scenario(SCENARIOS["S1"], seed=4, duration_s=3.0))


def call(ex, client, request, timeout_s: float = 10.0):
    """A service call answered through the executor."""
    assert spin_until(ex, client.service_is_ready, timeout_s), client.srv_name
    future = client.call_async(request)
    assert spin_until(ex, future.done, timeout_s), client.srv_name
    return future.result()


def feed(ex, probe, messages, per_spin: int = 20) -> None:
    """Publish messages one by one, letting the executor deliver them."""
    for k, (topic, ty, data) in enumerate(messages):
        probe.publish(topic, ty, data)
        if k % per_spin == 0:
            for _ in range(per_spin + 5):
                ex.spin_once(timeout_sec=0.0)
    spin_until(ex, lambda: False, 0.5)


class Lifecycle:
    """Clients of the estimator's lifecycle services."""

    def __init__(self, node, ex, target: str = "/estimator_node"):
        self.ex = ex
        self.get = node.create_client(GetState, f"{target}/get_state")
        self.change = node.create_client(ChangeState, f"{target}/change_state")

    def state(self) -> int:
        return call(self.ex, self.get, GetState.Request()).current_state.id

    def go(self, transition: int) -> bool:
        return call(self.ex, self.change, ChangeState.Request(transition=Transition(id=transition))).success


def test_lifecycle_transitions_keep_the_filter_state(tmp_path, run_messages_s1):
    msgs = run_messages_s1
    half = len(msgs) // 2
    with ros_context() as (ctx, ex, nodes):
        est = EstimatorLifecycleNode(context=ctx, parameter_overrides=params(diagnostics_period_s=0.25))
        probe = Probe(ctx, {m.PROFILE_TOPIC: m.POINTCLOUD2, m.DIAGNOSTICS_TOPIC: m.DIAGNOSTIC_ARRAY})
        add_nodes(ex, nodes, est, probe.node)
        lc = Lifecycle(probe.node, ex)
        assert lc.state() == State.PRIMARY_STATE_UNCONFIGURED
        assert not hasattr(est, "est") and probe.node.count_publishers(m.PROFILE_TOPIC) == 0

        assert lc.go(Transition.TRANSITION_CONFIGURE)                 # builds the model
        assert lc.state() == State.PRIMARY_STATE_INACTIVE
        assert est.est is not None and est.info["model"] == "reduced, 16 modes"
        assert spin_until(ex, lambda: probe.node.count_publishers(m.PROFILE_TOPIC) == 1, 5.0)
        assert probe.node.count_subscribers(m.ACCEL_TOPIC) == 0        # nothing subscribed yet
        assert spin_until(ex, lambda: len(probe.got[m.DIAGNOSTICS_TOPIC]) > 0, 3.0)   # /diagnostics runs
        assert "inactive" in est._statuses()[0].message        # (read here: other runs may share the domain)

        assert lc.go(Transition.TRANSITION_ACTIVATE)
        assert lc.state() == State.PRIMARY_STATE_ACTIVE
        assert spin_until(ex, lambda: probe.node.count_subscribers(m.ACCEL_TOPIC) == 1, 5.0)
        feed(ex, probe, msgs[:half])
        filt, accepted, points = est.est, est.intake.count.accepted, est.points_published
        assert accepted > 1000 and points > 0

        assert lc.go(Transition.TRANSITION_DEACTIVATE)
        assert lc.state() == State.PRIMARY_STATE_INACTIVE
        assert spin_until(ex, lambda: probe.node.count_subscribers(m.ACCEL_TOPIC) == 0, 5.0)
        assert probe.node.count_subscribers(m.ODOM_TOPIC) == 0
        assert est.est is filt and est.intake.count.accepted == accepted   # the filter and its data kept

        assert lc.go(Transition.TRANSITION_ACTIVATE)
        assert spin_until(ex, lambda: probe.node.count_subscribers(m.ACCEL_TOPIC) == 1, 5.0)
        feed(ex, probe, msgs[half:])
        assert est.est is filt and est.est.restarts == 0
        node_prof = profile_of(probe.got[m.PROFILE_TOPIC])

        assert lc.go(Transition.TRANSITION_DEACTIVATE) and lc.go(Transition.TRANSITION_CLEANUP)
        assert lc.state() == State.PRIMARY_STATE_UNCONFIGURED and est.est is None
        assert spin_until(ex, lambda: probe.node.count_publishers(m.PROFILE_TOPIC) == 0, 5.0)
        assert lc.go(Transition.TRANSITION_UNCONFIGURED_SHUTDOWN)
        assert lc.state() == State.PRIMARY_STATE_FINALIZED
    # paused in the middle, the profile is the one of an uninterrupted offline estimate
    assert_same_profile(node_prof, offline_profile(tmp_path, msgs), min_points=1500)


def test_lifecycle_configure_fails_with_a_bad_vehicle_and_stays_unconfigured(tmp_path):
    with ros_context() as (ctx, ex, nodes):
        est = EstimatorLifecycleNode(context=ctx, parameter_overrides=params(vehicle=str(tmp_path / "none.yaml")))
        client = rclpy.create_node("client", context=ctx)
        add_nodes(ex, nodes, est, client)
        lc = Lifecycle(client, ex)
        assert not lc.go(Transition.TRANSITION_CONFIGURE)
        assert lc.state() == State.PRIMARY_STATE_UNCONFIGURED
        est.set_parameters([rclpy.parameter.Parameter("calibration_file", value="x.yaml")])   # no crash
        assert est.p["calibration_file"] == "x.yaml"


def test_reset_restarts_the_filter_and_the_profile_resumes(run_messages_s1):
    msgs = run_messages_s1
    with ros_context() as (ctx, ex, nodes):
        est = EstimatorNode(context=ctx)
        probe = Probe(ctx, {m.PROFILE_TOPIC: m.POINTCLOUD2})
        add_nodes(ex, nodes, est, probe.node)
        reset = probe.node.create_client(Trigger, "/estimator_node/reset")
        spin_until(ex, lambda: probe.node.count_subscribers(m.ACCEL_TOPIC) == 1, 5.0)
        feed(ex, probe, msgs[: len(msgs) // 2])
        before = est.points_published
        r = call(ex, reset, Trigger.Request())
        assert r.success and "restarted" in r.message and est.est.restarts == 1
        flushed = est.points_published                 # the stretch before the reset is finished and published
        assert flushed > before
        feed(ex, probe, msgs[len(msgs) // 2:])
        assert est.points_published > flushed + 500    # publication resumes after the restart
        v = est.status_values()                        # data s per callback s, the convention of summary.json
        assert v["real_time_factor"] == pytest.approx(v["samples_accepted"] / 1000.0 / est.proc_s)
        assert "processing_rtf" not in v
        x = profile_of(probe.got[m.PROFILE_TOPIC])["x"]
        assert np.all(np.diff(x) > 0)                  # one increasing chainage, no point twice


def test_save_calibration_writes_a_params_file_that_estimate_reads(tmp_path):
    target = tmp_path / "cal" / "params.yaml"
    with ros_context() as (ctx, ex, nodes):
        est = EstimatorNode(context=ctx, parameter_overrides=params(Qv=3e8, defect_threshold=7.5,
                                                                    calibration_file=str(target)))
        client = rclpy.create_node("client", context=ctx)
        add_nodes(ex, nodes, est, client)
        save = client.create_client(Trigger, "/estimator_node/save_calibration")
        r = call(ex, save, Trigger.Request())
        assert r.success and str(target) in r.message
        est.set_parameters([rclpy.parameter.Parameter("saturation_mps2", value=300.0)])
        assert call(ex, save, Trigger.Request()).success                  # the live value is the one saved
        saved = config_values(load_params(target))                       # every setting, read back
        assert saved == {s.name: est.p[s.name] for s in SETTINGS}
        assert saved["Qv"] == 3e8 and saved["defect_threshold"] == 7.5 and saved["saturation_mps2"] == 300.0
        assert target.read_text().startswith("# written by estimator_node /estimator_node")
        # a path that cannot be written: refused with the reason, the node goes on
        est.set_parameters([rclpy.parameter.Parameter("calibration_file", value=str(tmp_path))])
        r = call(ex, save, Trigger.Request())
        assert not r.success and "cannot write" in r.message
        assert not list(tmp_path.glob(".*.tmp"))


def test_defect_markers_unit():
    mk = DefectMarkers(0.75)
    arr = mk.array(1_500_000_000_250, [
        {"chainage_m": 12.5, "rail": "left", "kind": "weld", "amplitude_mm": -0.62, "length_m": 0.8,
         "level": "ERROR"},
        {"chainage_m": 30.0, "rail": "right", "kind": "squat", "amplitude_mm": -0.2, "length_m": 0.05, "level": 1}])
    body, label, body2, label2 = arr.markers
    assert body.header.frame_id == "track" and body.header.stamp.sec == 1500 and body.header.stamp.nanosec == 250
    assert (body.type, body.ns, body.id) == (Marker.CYLINDER, "defects/left", 0) and body2.id == 1
    assert (body.pose.position.x, body.pose.position.y) == (12.5, 0.75) and body2.pose.position.y == -0.75
    assert body.scale.z == 0.8 and body2.scale.z == 0.3                     # short defects drawn 0.3 m
    assert body.color.r > 0.8 and body.color.g < 0.1                         # ERROR red
    assert body2.color.g > 0.4                                               # WARN orange
    assert label.type == Marker.TEXT_VIEW_FACING and label.text == "weld -0.62 mm ERROR"
    assert label2.text.endswith("WARN") and mk.next_id == 2


def test_defect_markers_and_log_levels_follow_the_defects():
    got = {"markers": [], "log": []}
    with ros_context() as (ctx, ex, nodes):
        est = EstimatorNode(context=ctx, parameter_overrides=params())
        probe = Probe(ctx, {m.DEFECTS_TOPIC: m.DIAGNOSTIC_ARRAY})
        probe.node.create_subscription(MarkerArray, MARKERS_TOPIC, got["markers"].append, qos_profile(100))
        # /rosout is published transient-local (depth 1000, 10 s lifespan): so taken, a log written
        # before discovery matched the probe (seconds on a loaded machine) still arrives
        probe.node.create_subscription(Log, "/rosout", got["log"].append, qos_profile(1000, transient_local=True))
        sim = SimulatorNode(context=ctx, parameter_overrides=params(
            mode="replay", bag=str(SAMPLE_BAG), rate=3.0, start_delay_s=0.0, wait_for_subscribers=1))
        add_nodes(ex, nodes, est, sim, probe.node)
        assert spin_until(ex, lambda: sim.finished, 30.0)
        # the estimator (one thread with the replay at 3x: at 6x a loaded machine lost data) and the probe caught up
        assert spin_until_quiet(ex, lambda: est.points_published + len(probe.got[m.DEFECTS_TOPIC])
                                + len(got["markers"]))
        defects = [d for data in probe.got[m.DEFECTS_TOPIC]
                   for d in m.decode_defects(deserialize_message(data, DiagnosticArray))]
    bodies = [mk for a in got["markers"] for mk in a.markers if mk.type == Marker.CYLINDER]
    assert len(defects) >= 8 and len(bodies) == len(defects)
    diag = {d["level"]: m.DEFECT_DIAGNOSTIC_LEVEL[d["level"]] for d in defects}      # severity -> WARN/ERROR
    assert {"WARN", "ERROR"} <= set(diag.values()), diag                    # both in the run
    for d, mk in zip(defects, bodies):
        assert mk.header.frame_id == "track" and abs(mk.pose.position.x - d["chainage_m"]) < 1e-3  # status: 6 digits
        assert (mk.pose.position.y > 0) == (d["rail"] == "left") and (mk.color.g < 0.1) == (diag[d["level"]] == "ERROR")
    # each defect logged once, at ERROR or WARN as its status says (what the report calls inspect / monitor)
    logged = sorted((int(lg.level), lg.msg.split(" m,")[0].rsplit(" ", 1)[-1]) for lg in got["log"]
                    if lg.name == "estimator_node" and lg.msg.startswith("defect ("))
    assert logged == sorted((int(Log.ERROR if diag[d["level"]] == "ERROR" else Log.WARN), f"{d['chainage_m']:.2f}")
                            for d in defects)
