#!/usr/bin/env bash
# The README's main command: set up from nothing if needed, then run the main job.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
source "$ROOT/tools/env.sh"
cd "$ROOT"
train-track-monitor model --modes 16
out="${TTM_OUT:-$ROOT/out/demo}"
mkdir -p "$out"
# a 150 km/h run (S2: reduced model, 1 % noise), then the estimator over it, with scores
train-track-monitor simulate --scenario S2 --duration 20 --seed 2 --out "$out/run" --overwrite
train-track-monitor estimate "$out/run" --out "$out/estimate" --overwrite
echo "outputs: $out/estimate (profile.csv, defects.csv, summary.json, estimate_bag)"
