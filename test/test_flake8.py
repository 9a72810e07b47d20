"""ament_flake8 over the package, its tests and benchmarks, with the settings in setup.cfg [flake8]."""
from pathlib import Path

import pytest

pytest.importorskip("flake8")
from ament_flake8.main import main_with_errors  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
PATHS = ["train_track_monitor", "test", "bench", "setup.py"]


@pytest.mark.flake8
@pytest.mark.linter
def test_flake8():
    rc, errors = main_with_errors(argv=["--config", str(ROOT / "setup.cfg")] + [str(ROOT / p) for p in PATHS])
    assert rc == 0, f"Found {len(errors)} code style errors / warnings:\n" + "\n".join(errors)


def test_flake8_checks_something(tmp_path):
    """The configuration still finds real faults: an unused import and a line over 120 characters."""
    bad = tmp_path / "bad.py"
    bad.write_text("import os\n\nX = '" + "x" * 130 + "'\n")
    rc, errors = main_with_errors(argv=["--config", str(ROOT / "setup.cfg"), str(bad)])
    assert rc != 0 and any("F401" in e for e in errors) and any("E501" in e for e in errors)
