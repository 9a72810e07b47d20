"""Launch-free ROS 2 test harness: nodes on their own rclpy Context and executor."""
from __future__ import annotations

import fcntl
import os
import tempfile
import time
from collections import deque
from contextlib import contextmanager
from pathlib import Path

import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

_domain = [int(os.environ.get("ROS_DOMAIN_ID", "0"))]
_LOCKS = Path(tempfile.gettempdir()) / "ttm_ros_domains"   # one lock file a domain, shared by every run here
_HELD: deque = deque()                                     # this process's newest claims: (domain, open lock file)
_HOLD = 4                                                  # claims kept at once (a test's contexts and children)


def next_domain() -> int:
    """A domain per test (1-101), from the run's ROS_DOMAIN_ID on, that no other run on this machine
    holds: each claim is an exclusive flock on its lock file, kept for this process's newest few
    claims, so two suites run side by side never share a domain (their nodes would hear each
    other's topics). If every domain is held, the next one is used as before."""
    _LOCKS.mkdir(exist_ok=True)
    for _ in range(101):
        _domain[0] = (_domain[0] % 101) + 1
        f = open(_LOCKS / f"{_domain[0]}.lock", "a")
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:                                    # held by another run (or by us, still in use)
            f.close()
            continue
        _HELD.append((_domain[0], f))
        if len(_HELD) > _HOLD:
            _HELD.popleft()[1].close()                     # closing the file releases its lock
        return _domain[0]
    return _domain[0]


@contextmanager
def ros_context():
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=next_domain())
    ex = SingleThreadedExecutor(context=ctx)
    nodes = []
    try:
        yield ctx, ex, nodes
    finally:
        for n in nodes:
            close = getattr(n, "close", None)
            if close is not None:
                close()
            ex.remove_node(n)
            n.destroy_node()
        ex.shutdown()
        rclpy.try_shutdown(context=ctx)


def add_nodes(ex, nodes: list, *new) -> None:
    """Put nodes on the test's executor, and on ros_context's list so that they are closed at its end."""
    for n in new:
        nodes.append(n)
        ex.add_node(n)


def params(**kw) -> list[Parameter]:
    return [Parameter(k, value=v) for k, v in kw.items()]


def spin_until(ex, cond, timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        ex.spin_once(timeout_sec=0.01)
        if cond():
            return True
    return cond()


def spin_until_quiet(ex, count, quiet_s: float = 1.0, timeout_s: float = 60.0) -> bool:
    """Spin until count() has not changed for quiet_s of wall time: the nodes have worked off what
    was sent (on a loaded machine the estimator can trail a source that runs faster than real time)."""
    end = time.monotonic() + timeout_s
    last, since = count(), time.monotonic()
    while time.monotonic() < end:
        ex.spin_once(timeout_sec=0.01)
        now = count()
        if now != last:
            last, since = now, time.monotonic()
        elif time.monotonic() - since >= quiet_s:
            return True
    return False
