"""A setting as data: name, default, unit, range, description, whether it may change live.

The one schema behind the params files, the nodes' parameters (descriptors and
on-set validation, nodes/common.py) and the command line's defaults. Plain
Python, so it is tested without a ROS graph. ``check_mapping`` validates a
whole mapping and reports every bad key at once.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Iterable


class SettingsError(ValueError):
    """Bad settings; the message names every bad key (one line)."""


@dataclass(frozen=True)
class ParamSpec:
    name: str
    default: Any
    description: str
    unit: str = ""
    low: float | None = None          # inclusive range for numbers
    high: float | None = None
    choices: tuple[str, ...] = ()
    read_only: bool = True             # most change the model: set them at start-up

    def check(self, value: Any) -> str | None:
        """None if ``value`` is acceptable, else the reason in one line."""
        kind = type(self.default)
        if kind is float:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                return f"{self.name} must be a number, got {value!r}"
            if not math.isfinite(value):
                return f"{self.name} must be finite, got {value}"
        elif kind is int:
            if isinstance(value, bool) or not isinstance(value, int):
                return f"{self.name} must be an integer, got {value!r}"
        elif kind is bool:
            if not isinstance(value, bool):
                return f"{self.name} must be true or false, got {value!r}"
        elif kind is str:
            if not isinstance(value, str):
                return f"{self.name} must be a string, got {value!r}"
        elif kind is list and self.default and isinstance(self.default[0], float):
            if (not isinstance(value, (list, tuple)) or len(value) != len(self.default)
                    or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                               and (self.low is None or v >= self.low) and (self.high is None or v <= self.high)
                               for v in value)):
                return (f"{self.name} must be {len(self.default)} numbers in [{self.low:g}, {self.high:g}], "
                        f"got {value!r}")
        elif kind is list:
            if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
                return f"{self.name} must be a list of strings, got {value!r}"
        if kind in (int, float):
            if self.low is not None and value < self.low:
                return f"{self.name} = {value} is below its minimum {self.low:g} {self.unit}".rstrip()
            if self.high is not None and value > self.high:
                return f"{self.name} = {value} is above its maximum {self.high:g} {self.unit}".rstrip()
        if self.choices and value not in self.choices:
            return f"{self.name} must be one of {', '.join(self.choices)}, got {value!r}"
        return None

    @property
    def text(self) -> str:
        """The descriptor text: description, unit and range."""
        parts = [self.description]
        if self.unit:
            parts.append(f"unit: {self.unit}")
        if self.low is not None or self.high is not None:
            parts.append(f"range: [{self.low if self.low is not None else '-inf'}, "
                         f"{self.high if self.high is not None else 'inf'}]")
        if self.choices:
            parts.append("one of: " + ", ".join(self.choices))
        return "; ".join(parts)


def check_mapping(data: Any, specs: Iterable[ParamSpec], where: str) -> dict[str, Any]:
    """``data`` checked against ``specs``: unknown keys, types and ranges, every error at once.

    Returns the values with ints widened to float where the spec is a float.
    Raises SettingsError('WHERE: key: reason; key: reason').
    """
    by_name = {s.name: s for s in specs}
    if not isinstance(data, dict):
        raise SettingsError(f"{where}: expected a mapping of settings, got {type(data).__name__}")
    errors, out = [], {}
    for k, v in data.items():
        spec = by_name.get(k)
        if spec is None:
            errors.append(f"unknown setting '{k}' (known: {', '.join(by_name)})")
            continue
        reason = spec.check(v)
        if reason:
            errors.append(reason)
            continue
        out[k] = float(v) if isinstance(spec.default, float) else v
    if errors:
        raise SettingsError(f"{where}: " + "; ".join(errors))
    return out
