#!/usr/bin/env bash
# The README's main command: set up from nothing if needed, then run the main job.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
source "$ROOT/tools/env.sh"
cd "$ROOT"
train-track-monitor model --modes 16
out="${TTM_OUT:-$ROOT/out/demo}"
mkdir -p "$out"
# a 150 km/h run (S5: reduced model, 1 % noise, 10 welds), the estimator over it with scores, the report
train-track-monitor simulate --scenario S5 --duration 30 --seed 2 --out "$out/run" --overwrite
train-track-monitor estimate "$out/run" --out "$out/estimate" --overwrite
train-track-monitor report "$out/estimate"
echo "outputs: $out/estimate (profile.csv, defects.csv, quality.csv, summary.json, estimate_bag, report/)"
