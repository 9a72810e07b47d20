"""YAML reading with YAML 1.2 floats.

PyYAML follows YAML 1.1, where ``1.2e9`` (no sign after the ``e``) is a
string; a vehicle or parameter file full of such numbers must read as
floats. This loader adds the YAML 1.2 float pattern to the safe loader.
"""
from __future__ import annotations

import re
from typing import Any

import yaml


# libyaml's C parser where PyYAML was built with it (the wheels are): 10x faster
_Base = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


class SafeLoader12(_Base):  # type: ignore[misc, valid-type]
    """The safe loader with YAML 1.2 float resolution."""


SafeLoader12.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
                  |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
                  |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
                  |[-+]?\.(?:inf|Inf|INF)
                  |\.(?:nan|NaN|NAN))$""", re.X),
    list("-+0123456789."),
)


def load_yaml(text: str) -> Any:
    """Parse YAML text with YAML 1.2 floats."""
    return yaml.load(text, Loader=SafeLoader12)  # noqa: S506 - a SafeLoader subclass
