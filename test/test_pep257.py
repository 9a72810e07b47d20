"""ament_pep257 over the package, its tests and benchmarks, with the ignore list of setup.cfg [pydocstyle]."""
import configparser
from pathlib import Path

import pytest

pytest.importorskip("pydocstyle")
from ament_pep257.main import main  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
PATHS = ["train_track_monitor", "test", "bench", "setup.py"]


def ignored_codes() -> str:
    cfg = configparser.ConfigParser()
    cfg.read(ROOT / "setup.cfg")
    return "".join(cfg["pydocstyle"]["ignore"].split())


@pytest.mark.linter
@pytest.mark.pep257
def test_pep257():
    # the paths first: ament_pep257's --ignore takes every argument after it
    rc = main(argv=[str(ROOT / p) for p in PATHS] + ["--ignore", ignored_codes()])
    assert rc == 0, "Found code style errors / warnings"


def test_pep257_checks_something(tmp_path):
    """The configured ignore list still finds a real docstring fault (a blank line after the docstring)."""
    bad = tmp_path / "bad.py"
    bad.write_text('def f():\n    """Do it."""\n\n    return 1\n')
    assert main(argv=[str(bad), "--ignore", ignored_codes()]) != 0
