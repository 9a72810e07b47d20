"""YAML reading with YAML 1.2 floats.

PyYAML follows YAML 1.1, where ``1.2e9`` (no sign after the ``e``) is a
string; a vehicle or parameter file full of such numbers must read as
floats. This loader adds the YAML 1.2 float pattern to the safe loader.
"""
from __future__ import annotations

import re
from pathlib import Path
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


class YamlSyntaxError(ValueError):
    """Text that is not YAML; the message is the parser's first line, with the position."""


def load_yaml(text: str) -> Any:
    """Parse YAML text with YAML 1.2 floats; YamlSyntaxError if it is not YAML."""
    try:
        return yaml.load(text, Loader=SafeLoader12)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as exc:
        where = getattr(exc, "problem_mark", None)
        at = f" at line {where.line + 1}, column {where.column + 1}" if where is not None else ""
        raise YamlSyntaxError(f"{getattr(exc, 'problem', None) or str(exc).splitlines()[0]}{at}") from exc


def load_yaml_file(path: str | Path, what: str, error: type[Exception] = ValueError) -> Any:
    """Read and parse a YAML file. Raises ``error`` in one line naming the file:
    'PATH: cannot read WHAT (reason)' or 'PATH: not valid YAML (parser message)'."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise error(f"{p}: cannot read {what} ({exc.strerror or exc})") from exc
    try:
        return load_yaml(text)
    except YamlSyntaxError as exc:
        raise error(f"{p}: not valid YAML ({exc})") from exc
