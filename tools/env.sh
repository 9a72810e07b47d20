#!/usr/bin/env bash
# Set-up shared by the README's commands: a virtual environment in .venv with
# the package and everything it needs (rclpy and the message packages from
# PyPI, numpy, scipy, rosbags, mcap, matplotlib, pytest). Idempotent: it
# re-installs only when setup.py, package.xml or this file changed.
#
# Source it (`source tools/env.sh`): it puts .venv/bin on PATH. The set-up runs
# in a subshell under `set -euo pipefail`, so the caller's shell options stay
# as they were, and a failed set-up returns 1 instead of closing the shell.
_ttm_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
_ttm_venv="${TTM_VENV:-$_ttm_root/.venv}"
_ttm_setup() (
  set -euo pipefail
  ROOT="$1"
  VENV="$2"
  pick_python() {
    for py in "${PYTHON:-}" python3.12 python3.11 python3.13 python3.10 python3; do
      [ -n "$py" ] || continue
      if command -v "$py" >/dev/null 2>&1 && "$py" -c 'import sys; sys.exit(not ((3, 10) <= sys.version_info[:2] <= (3, 13)))' 2>/dev/null; then
        echo "$py"; return 0
      fi
    done
    echo "no Python 3.10-3.13 found (set PYTHON=...)" >&2; return 1
  }
  if [ ! -x "$VENV/bin/python" ]; then
    py="$(pick_python)"
    echo "[env] creating $VENV with $py" >&2
    "$py" -m venv "$VENV"
  fi
  stamp="$VENV/.ttm-installed"
  want="$(cat "$ROOT/setup.py" "$ROOT/package.xml" "$ROOT/tools/env.sh" | sha256sum | cut -d' ' -f1)"
  if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
    echo "[env] installing train_track_monitor and its dependencies into $VENV" >&2
    "$VENV/bin/python" -m pip install -q --upgrade pip >&2
    "$VENV/bin/python" -m pip install -q -e "$ROOT[ros,test]" >&2
    echo "$want" > "$stamp"
  fi
)
if _ttm_setup "$_ttm_root" "$_ttm_venv"; then
  export PATH="$_ttm_venv/bin:$PATH"
  export PYTHONDONTWRITEBYTECODE=1
  _ttm_rc=0
else
  echo "[env] set-up failed (the reason is above); PATH and the shell's options are unchanged" >&2
  _ttm_rc=1
fi
unset -f _ttm_setup
unset _ttm_root _ttm_venv
# the status of the set-up: `return` when sourced, `exit` when run
eval "unset _ttm_rc; return $_ttm_rc 2>/dev/null || exit $_ttm_rc"
