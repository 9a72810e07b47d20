"""Where the package's shipped files (config/*.yaml, bags/) are found.

One copy of each file lives in the repository's ``config/`` folder; it is
installed by ``setup.py`` to ``share/train_track_monitor/config`` (colcon and
pip alike). Looked up in order: the source tree (editable installs and
checkouts), the ament index (colcon/ROS installs), then ``sys.prefix/share``
(pip installs).
"""
from __future__ import annotations

import sys
from pathlib import Path
from typing import Iterator

PACKAGE = "train_track_monitor"
_SOURCE_ROOT = Path(__file__).resolve().parents[2]


def share_dirs() -> list[Path]:
    """Candidate roots holding ``config/`` and ``bags/``, most specific first."""
    return list(_share_dirs())


def _share_dirs() -> Iterator[Path]:
    """``share_dirs`` one by one: the ament index (its import ~5 ms of a start) only when asked."""
    yield _SOURCE_ROOT
    try:  # only present with a ROS/colcon install
        from ament_index_python.packages import get_package_share_directory
        found = Path(get_package_share_directory(PACKAGE))
    except Exception:  # noqa: BLE001 - not found or not installed: fall through
        pass
    else:
        yield found
    yield Path(sys.prefix) / "share" / PACKAGE


def config_path(name: str) -> Path:
    """Path of a shipped config file, e.g. ``config_path('vehicle_ice3.yaml')``."""
    for root in _share_dirs():
        p = root / "config" / name
        if p.is_file():
            return p
    raise FileNotFoundError(f"config file {name!r} not found under {[str(d) for d in share_dirs()]}")
