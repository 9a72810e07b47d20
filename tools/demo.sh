#!/usr/bin/env bash
# The README's main command: set up from nothing if needed, then run the main job.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
source "$ROOT/tools/env.sh"
cd "$ROOT"
train-track-monitor model --modes 16
out="${TTM_OUT:-$ROOT/out/demo}"
mkdir -p "$(dirname "$out")"
train-track-monitor simulate --scenario S5 --duration 12 --seed 2 --out "$out/run" --overwrite
