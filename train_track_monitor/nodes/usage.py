"""``NODE --help``: usage and the parameter list of a node executable, from its parameter specs.

Plain Python (no rclpy): the text comes from the same ``ParamSpec`` records
that declare the parameters, so it cannot drift from what ``ros2 param
describe`` shows.
"""
from __future__ import annotations

from .params import ParamSpec

DOCS = "docs/interfaces.md (topics, frames, QoS, /diagnostics), docs/connecting_sensors.md (real sensors)"


def wants_help(argv: list[str]) -> bool:
    """True if -h/--help comes among the node's own arguments (before ``--ros-args``)."""
    own = argv[1:argv.index("--ros-args")] if "--ros-args" in argv else argv[1:]
    return "-h" in own or "--help" in own


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f"'{v}'"
    if isinstance(v, list):
        return "[" + ", ".join(str(x) for x in v) + "]"
    return f"{v:g}" if isinstance(v, float) else str(v)


def usage(executable: str, specs: tuple[ParamSpec, ...], summary: str, config: str, node_name: str) -> str:
    """The help text: what the node does (the first paragraph of ``summary``), how to start it, every parameter."""
    lines = [f"usage: {executable} [-h] [--ros-args [--params-file FILE] [-p NAME:=VALUE ...] "
             "[-r FROM:=TO ...]]", "", summary.split("\n\n")[0].strip().replace("``", ""), "",
             f"Defaults: config/{config} (installed under share/train_track_monitor/config/; its key is the "
             f"node name '{node_name}').",
             "See " + DOCS + ".", "",
             "parameters (name, default, unit, range; 'live' ones can be set while running):"]
    width = max(len(s.name) for s in specs)
    for s in specs:
        bounds = ""
        if s.low is not None or s.high is not None:
            lo = "-inf" if s.low is None else f"{s.low:g}"
            hi = "inf" if s.high is None else f"{s.high:g}"
            bounds = f" [{lo}, {hi}]"
        if s.choices:
            bounds = " {" + ", ".join(s.choices) + "}"
        head = f"  {s.name:<{width}}  {_value(s.default)}{(' ' + s.unit) if s.unit else ''}{bounds}"
        lines.append(head + ("  (live)" if not s.read_only else ""))
        lines.append(f"  {'':<{width}}    {s.description}")
    return "\n".join(lines) + "\n"
