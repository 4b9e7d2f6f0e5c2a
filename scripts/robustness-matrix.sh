#!/usr/bin/env bash
# The robustness matrix of docs/robustness.md as two `concerto train` matrices side by side (one per
# core): 4 conditions x seeds 0-2, 450k env steps, randomised (8 workers, REALISM, CONFIG) and nominal
# (one worker, the ideal bench); then every run's latest policy on 32 unseen benches of
# deploy/realism/imperfect-bench.toml (seed 1000) and on the nominal bench, as JSON named as
# scripts/robustness.sh names them, so scripts/robustness-table.py reads either. With AVERAGE=N (50
# by default; 1 skips it) every run is scored a second time as the mean of its last N actors (the
# recommended policy of a randomised run), into NAME.avgN.{eval,nominal}.json.
# Usage: [REALISM=..] [CONFIG=..] [NAME=dr] [NOMINAL=1] [NOMINAL_FROM=DIR] [AVERAGE=50] scripts/robustness-matrix.sh [OUT=/tmp/robustness-matrix]
# NAME labels the randomised runs (dr, or drf with the angle filter); NOMINAL=0 skips the nominal
# matrix (its runs do not depend on REALISM or CONFIG) and gives the randomised one both cores;
# NOMINAL_FROM=DIR then judges it against the nominal runs in an earlier OUT of the same instruction set.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-/tmp/robustness-matrix}
REALISM=${REALISM:-deploy/realism/train-redraw.toml}
CONFIG=${CONFIG:-deploy/realism/history8.toml}
NAME=${NAME:-dr}
NOMINAL=${NOMINAL:-1}
AVERAGE=${AVERAGE:-50}
BIN="${BIN:-${CARGO_TARGET_DIR:-target}/release/concerto}"
[ -x "$BIN" ] || cargo build --release -p concerto --locked
mkdir -p "$OUT"
matrix() {
    local kind=$1 threads=$2; shift 2
    local t; t=$(date +%s)
    "$BIN" train --seeds 0,1,2 --conditions all --steps 450000 --threads "$threads" "$@" --out "$OUT/$kind" --json > "$OUT/$kind.train.json"
    echo "== $kind matrix: $(( $(date +%s) - t )) s (load $(cut -d' ' -f1-3 /proc/loadavg))"
}
kinds="$NAME"
if [ "$NOMINAL" = 1 ]; then
    matrix "$NAME" 1 --workers 8 --realism "$REALISM" --config "$CONFIG" &
    matrix nom 1 &
    kinds="$NAME nom"
else
    matrix "$NAME" 2 --workers 8 --realism "$REALISM" --config "$CONFIG" &
fi
wait
for kind in $kinds; do
    for run in "$OUT/$kind"/*-s[0-9]*; do
        name="$kind-$(basename "$run")"
        ln -sfn "$run" "$OUT/$name"
        cp "$run/summary.json" "$OUT/$name.train.json"
        "$BIN" policy evaluate "$run" --realism deploy/realism/imperfect-bench.toml --benches 32 --seed 1000 --json > "$OUT/$name.eval.json"
        "$BIN" policy evaluate "$run" --benches 1 --json > "$OUT/$name.nominal.json"
        if [ "$AVERAGE" -gt 1 ]; then
            "$BIN" policy evaluate "$run" --average "$AVERAGE" --realism deploy/realism/imperfect-bench.toml --benches 32 --seed 1000 --json > "$OUT/$name.avg$AVERAGE.eval.json"
            "$BIN" policy evaluate "$run" --average "$AVERAGE" --benches 1 --json > "$OUT/$name.avg$AVERAGE.nominal.json"
        fi
    done
done
python3 scripts/robustness-table.py "$OUT" ${NOMINAL_FROM:+--nominal "$NOMINAL_FROM"}
