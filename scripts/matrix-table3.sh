#!/usr/bin/env bash
# Table 3 (4 conditions x seeds 0-2, 450,000 env steps, default preset) as ONE `concerto train`
# command: the 12 experiments in one process, stepped in lockstep, their updates in groups
# (docs/performance.md), split over THREADS threads. Prints the wall time and `concerto report`.
# Compare with scripts/sequential-table3.sh (the same 12 runs one after the other).
# Usage: scripts/matrix-table3.sh [OUT=/tmp/matrix-table3] [STEPS=450000] [THREADS=2]
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-/tmp/matrix-table3}
STEPS=${2:-450000}
THREADS=${3:-2}
BIN=${BIN:-"${CARGO_TARGET_DIR:-target}/release/concerto"}
[ -x "$BIN" ] || cargo build --release -p concerto --locked
t0=$(date +%s)
"$BIN" train --seeds 0,1,2 --conditions all --steps "$STEPS" --threads "$THREADS" --out "$OUT"
echo "== the 12-run matrix in one process: $(( $(date +%s) - t0 )) s wall (load $(cut -d' ' -f1-3 /proc/loadavg))"
"$BIN" report --runs "$OUT"
