"""``estimator_lifecycle_node``: the estimator as a managed (lifecycle) node, driven by lifecycle_msgs services.

The same ``EstimatorNode`` (same name ``estimator_node``, parameters, topics
and services), started in *unconfigured* and moved by
``ros2 lifecycle set /estimator_node <transition>`` or the
``~/change_state`` service:

- configure: build (or load, ``vehicle``) the model and the filter; open the
  publishers (lifecycle publishers), ``~/reset``, ``~/save_calibration`` and
  ``/diagnostics``. A model that cannot be built fails the transition with
  the reason in the log; the node stays unconfigured.
- activate: subscribe to the axle-box input and the odometry; profiles,
  defects and markers are published.
- deactivate: end the subscriptions. The filter, its state, the chainage
  mapping, the detector and the counters stay, so a stream that goes on
  where it stopped continues the same profile (a hole longer than
  ``max_fill_s`` restarts the filter, as anywhere else).
- cleanup: drop the filter and close everything (back to unconfigured).
- shutdown: the same, from any state.
"""
from __future__ import annotations

from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn

from ..io import messages as m
from .common import run
from .estimator import STATUS_NAME, EstimatorNode
from .params import ESTIMATOR
from .usage import usage


class EstimatorLifecycleNode(EstimatorNode, LifecycleNode):
    """``EstimatorNode`` whose model, publishers and subscriptions follow the lifecycle transitions."""

    managed = True

    def __init__(self, **kwargs):
        self.active = False
        self.configured = False
        super().__init__(**kwargs)

    def make_publisher(self, msg_type, topic: str, qos):
        """Lifecycle publishers: they publish only while the node is active."""
        return self.create_lifecycle_publisher(msg_type, topic, qos)

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Build the model and the filter; publishers, services, /diagnostics."""
        try:
            self.configure_estimator()
        except (ValueError, OSError) as exc:   # a vehicle file that is missing or wrong, channels that differ
            self.get_logger().error(f"configure failed: {exc}")
            self._close_outputs()
            return TransitionCallbackReturn.FAILURE
        self.configured = True
        self.get_logger().info(f"configured: {self.info['model']} ({self.info['states']} states), "
                               f"vehicle {self.info['vehicle']}")
        return super().on_configure(state)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Open the inputs; the lifecycle publishers start publishing."""
        self.open_inputs()
        self.active = True
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Close the inputs; keep the filter and its state."""
        self.close_inputs()
        self.active = False
        self.get_logger().info("deactivated: inputs closed, filter state kept")
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Drop the filter; close publishers, services and /diagnostics."""
        self._close_outputs()
        return super().on_cleanup(state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """From any state: close the inputs and everything else."""
        self.close_inputs()
        self.active = False
        self._close_outputs()
        return super().on_shutdown(state)

    def _close_outputs(self) -> None:
        for pub in [getattr(self, n, None) for n in ("pub_profile", "pub_defects", "pub_markers")]:
            if pub is not None:
                self.destroy_lifecycle_publisher(pub)
        for srv in getattr(self, "triggers", []):
            self.destroy_service(srv)
        if getattr(self, "diagnostics", None) is not None:
            self.diagnostics.close()
        for name in ("pub_profile", "pub_defects", "pub_markers", "diagnostics", "est"):
            setattr(self, name, None)
        self.triggers = []
        self.configured = False

    def _on_change(self, name: str, value) -> None:
        if self.configured:            # unconfigured: the new value is used by the next configure
            super()._on_change(name, value)

    def _statuses(self) -> list:
        """The estimator's statuses; while inactive, one OK status that says so."""
        if self.active:
            return super()._statuses()
        v = self.status_values()
        return [m.status("OK", STATUS_NAME, "inactive (lifecycle): inputs closed, filter state kept", "axle_box",
                         v)]


def main(args: list[str] | None = None) -> int:
    """``estimator_lifecycle_node``; ``--help`` lists the parameters."""
    return run(EstimatorLifecycleNode, args, lambda: usage("estimator_lifecycle_node", ESTIMATOR, __doc__,
                                                           "estimator.yaml", "estimator_node"))


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
