#!/usr/bin/env bash
# The same 12 runs as deploy/farms/table3.toml, one `concerto train` after the other in one process
# each (4 conditions x seeds 0-2, 450,000 env steps, default preset): the embedded baseline of the
# farm's wall time and of the one-process matrix (scripts/matrix-table3.sh). Prints each run's wall
# time, the total, and `concerto report` of the runs. BIN=path/to/concerto chooses the binary.
# Usage: scripts/sequential-table3.sh [OUT=/tmp/seq-table3] [STEPS=450000]
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-/tmp/seq-table3}
STEPS=${2:-450000}
BIN=${BIN:-"${CARGO_TARGET_DIR:-target}/release/concerto"}
[ -x "$BIN" ] || cargo build --release -p concerto --locked
mkdir -p "$OUT"
t0=$(date +%s)
for c in 20hz-standard 40hz-standard 40hz-maneuvering 60hz-standard; do
    for s in 0 1 2; do
        t=$(date +%s)
        "$BIN" train --condition "$c" --seed "$s" --steps "$STEPS" --out "$OUT/table3-$c-s$s"
        echo "  $c seed $s: $(( $(date +%s) - t )) s"
    done
done
echo "== 12 sequential runs: $(( $(date +%s) - t0 )) s wall (load $(cut -d' ' -f1-3 /proc/loadavg))"
"$BIN" report --runs "$OUT"
