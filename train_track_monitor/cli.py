"""``train-track-monitor``: the offline commands (model, simulate, estimate, tune, report).

Every sub-command exits 0 on success and 2 on bad usage or bad input, with a
one-line reason on stderr (interfaces.md). The work itself lives in the
core modules; this file only parses, checks and prints.
"""
from __future__ import annotations

import argparse
import sys
from typing import Callable, Sequence

from . import __version__


class UsageError(Exception):
    """Bad input from the user: reported in one line, exit code 2."""


def _positive(kind: type = float) -> Callable[[str], float]:
    def conv(text: str):
        try:
            val = kind(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from exc
        if not val > 0:
            raise argparse.ArgumentTypeError(f"must be positive, got {text}")
        return val
    conv.__name__ = kind.__name__
    return conv


def _add_model(sub) -> None:
    p = sub.add_parser("model", help="build a vehicle, print its modal table and the reduced model's fidelity")
    p.add_argument("--vehicle", help="vehicle YAML (default: the reference ICE3-type car)")
    p.add_argument("--modes", type=_positive(int), default=16, help="modes kept by the reduction (default 16)")
    p.set_defaults(func=_cmd_model)


def _cmd_model(args: argparse.Namespace) -> int:
    from .report_text import model_report
    try:
        print(model_report(args.vehicle, args.modes))
    except ValueError as exc:  # e.g. more modes than the vehicle has
        raise UsageError(str(exc)) from exc
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="train-track-monitor", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    for add in (_add_model,):
        add(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the exit code."""
    from .vehicle import VehicleError
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (UsageError, VehicleError) as exc:
        print(f"train-track-monitor {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"train-track-monitor {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
