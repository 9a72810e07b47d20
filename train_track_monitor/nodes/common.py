"""rclpy helpers shared by the nodes: parameters from specs, QoS, diagnostics, a clean main."""
from __future__ import annotations

import sys
import time
from typing import Any, Callable

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from .params import ParamSpec
from .usage import wants_help


def qos_profile(depth: int, reliable: bool = True, transient_local: bool = False) -> QoSProfile:
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if transient_local else DurabilityPolicy.VOLATILE)


def declare(node: Node, specs: tuple[ParamSpec, ...], on_change: Callable[[str, Any], None] | None = None
            ) -> dict[str, Any]:
    """Declare every parameter with a descriptor (description, unit, range, read-only),
    check the start-up values (a bad one raises ValueError with the reason), and
    refuse bad live changes with that reason (the old value stays)."""
    by_name = {s.name: s for s in specs}
    for s in specs:
        d = ParameterDescriptor(description=s.text, read_only=s.read_only)
        if s.low is not None and s.high is not None:
            if isinstance(s.default, float):
                d.floating_point_range = [FloatingPointRange(from_value=float(s.low), to_value=float(s.high),
                                                             step=0.0)]
            elif isinstance(s.default, int) and not isinstance(s.default, bool):
                d.integer_range = [IntegerRange(from_value=int(s.low), to_value=int(s.high), step=1)]
        default = list(s.default) if isinstance(s.default, list) else s.default
        try:
            node.declare_parameter(s.name, default, d)
        except Exception as exc:  # noqa: BLE001 - rclpy's range/type errors at start-up
            raise ValueError(f"parameter {s.name}: {str(exc).splitlines()[0]}") from exc
    values = {}
    for s in specs:
        v = node.get_parameter(s.name).value
        if isinstance(s.default, float) and isinstance(v, int) and not isinstance(v, bool):
            v = float(v)
        reason = s.check(list(v) if isinstance(s.default, list) else v)
        if reason:
            raise ValueError(reason)
        values[s.name] = list(v) if isinstance(s.default, list) else v

    def _on_set(params) -> SetParametersResult:
        for p in params:
            s = by_name.get(p.name)
            if s is None:
                continue
            v = p.value
            if isinstance(s.default, float) and isinstance(v, int) and not isinstance(v, bool):
                v = float(v)
            reason = s.check(v)
            if reason:
                node.get_logger().warning(f"refused: {reason}")
                return SetParametersResult(successful=False, reason=reason)
        for p in params:
            if p.name in by_name:
                values[p.name] = p.value
                if on_change is not None:
                    on_change(p.name, p.value)
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(_on_set)
    return values


class Diagnostics:
    """/diagnostics at a fixed period (REP 107). ``statuses()`` of the owner gives the
    DiagnosticStatus records (``messages.status``) to publish each time."""

    def __init__(self, node: Node, statuses, period_s: float = 1.0):
        from diagnostic_msgs.msg import DiagnosticArray

        from ..io import messages as m
        self._m = m
        self._statuses = statuses
        self._pub = node.create_publisher(DiagnosticArray, m.DIAGNOSTICS_TOPIC, qos_profile(10))
        self._node = node
        self._timer = node.create_timer(period_s, self.publish)

    def publish(self) -> None:
        self._pub.publish(self._m.encode_diagnostics(time.time_ns(), self._statuses()))

    def close(self) -> None:
        """Stop publishing (the lifecycle node's cleanup)."""
        self._node.destroy_timer(self._timer)
        self._node.destroy_publisher(self._pub)


def run(node_factory: Callable[..., Node], args: list[str] | None = None,
        usage_text: Callable[[], str] | None = None,
        executor_factory: Callable[[], Executor] = SingleThreadedExecutor) -> int:
    """``main`` of a node executable: init, spin, clean Ctrl-C (no traceback), try_shutdown.

    ``-h``/``--help`` before any ``--ros-args`` prints ``usage_text()`` and returns 0 without starting ROS.
    ``executor_factory``: the executor that spins the node (the estimator's is ``EventsExecutor``).
    """
    argv = args if args is not None else sys.argv
    if usage_text is not None and wants_help(argv):
        print(usage_text(), end="")
        return 0
    rclpy.init(args=argv)
    node = None
    code = 0
    try:
        node = node_factory()
        executor = executor_factory()
        executor.add_node(node)
        while rclpy.ok() and not getattr(node, "done", False):
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:
        # Ctrl-C between rclpy.ok() and the executor's wait: rclpy's signal handler shut the context
        # down and spin_once fails to make its timeout timer on it (an RCLError, "context is not
        # valid") instead of raising ExternalShutdownException. Only that is a clean stop.
        if rclpy.ok():
            raise
    except ValueError as exc:                    # bad parameters at start-up
        print(f"{getattr(node_factory, '__name__', 'node')}: error: {exc}", file=sys.stderr)
        code = 2
    finally:
        if node is not None:
            close = getattr(node, "close", None)
            if close is not None:
                close()
            code = getattr(node, "exit_code", code)     # a node that could not finish its work says so
            node.destroy_node()
        rclpy.try_shutdown()
    return code
