"""The README's shell set-up and workspace recipe, as a new user runs them."""
from __future__ import annotations

import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def bash(script: str, **env) -> subprocess.CompletedProcess:
    import os
    return subprocess.run(["bash", "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=900,
                          env={**os.environ, **env})


def test_sourcing_env_sh_leaves_the_shell_options_alone():
    r = bash('set +euo pipefail; source tools/env.sh; echo "rc=$? flags=$-"; set -o | grep -E "^(errexit|nounset|'
             'pipefail)"; false; echo "alive $(command -v train-track-monitor)"; echo "${_ttm_rc-unset}"')
    out = r.stdout
    assert "rc=0" in out and r.returncode == 0, r.stderr
    flags = out.split("flags=")[1].split()[0]
    assert "e" not in flags and "u" not in flags
    for opt in ("errexit", "nounset", "pipefail"):
        assert any(line.split() == [opt, "off"] for line in out.splitlines()), opt
    assert "alive " in out and "/bin/train-track-monitor" in out      # a failing command no longer closes it
    assert out.rstrip().endswith("unset")                               # no helper variables left behind


def test_sourcing_env_sh_keeps_a_strict_callers_options():
    r = bash("set -euo pipefail; source tools/env.sh; echo flags=$-; set -o | grep -E '^pipefail'")
    assert r.returncode == 0 and "e" in r.stdout.split("flags=")[1].split()[0] and "on" in r.stdout


def test_a_failed_set_up_returns_1_and_the_shell_survives(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    r = bash('source tools/env.sh; echo "rc=$?"; echo alive', TTM_VENV=str(blocker / "venv"))
    assert "rc=1" in r.stdout and "alive" in r.stdout and "set-up failed" in r.stderr


def test_ws_is_ignored_by_git():
    assert "ws/" in (ROOT / ".gitignore").read_text().split()          # the README's colcon workspace
