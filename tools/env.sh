#!/usr/bin/env bash
# Set-up shared by the README's commands: a virtual environment in .venv with
# the package and everything it needs (rclpy and the message packages from
# PyPI, numpy, scipy, rosbags, mcap, matplotlib, pytest). Idempotent: it
# re-installs only when setup.py or package.xml changed. Source it.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${TTM_VENV:-$ROOT/.venv}"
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
export PATH="$VENV/bin:$PATH"
export PYTHONDONTWRITEBYTECODE=1
