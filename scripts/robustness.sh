#!/usr/bin/env bash
# The robustness matrix of docs/robustness.md: for 4 conditions x seeds 0-2, a 450k-step run with 8
# randomised workers (deploy/realism/train-mix.toml) and, for the seeds in NOMINAL_SEEDS, the
# nominal run beside it; then every run's latest policy on 32 unseen benches of
# deploy/realism/imperfect-bench.toml (seed 1000) and on the nominal bench, as JSON next to the run.
# Two runs at a time (2 cores); resumable (a run with summary.json is kept).
# Usage: scripts/robustness.sh [OUT=/tmp/robustness] [NOMINAL_SEEDS="0"]
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-/tmp/robustness}
NOMINAL_SEEDS=${2:-0}
BIN="${BIN:-${CARGO_TARGET_DIR:-target}/release/concerto}"
[ -x "$BIN" ] || cargo build --release -p concerto --locked
mkdir -p "$OUT"
jobs_file="$OUT/jobs.txt"
: > "$jobs_file"
for c in 20hz-standard 40hz-standard 40hz-maneuvering 60hz-standard; do
    for s in 0 1 2; do
        echo "dr $c $s" >> "$jobs_file"
        for n in $NOMINAL_SEEDS; do [ "$n" = "$s" ] && echo "nom $c $s" >> "$jobs_file"; done
    done
done
one() {
    local kind=$1 c=$2 s=$3 dir="$OUT/$1-$2-s$3"
    if [ ! -f "$dir/summary.json" ]; then
        local extra=()
        [ "$kind" = dr ] && extra=(--workers 8 --realism deploy/realism/train-mix.toml)
        local t; t=$(date +%s)
        "$BIN" train --condition "$c" --seed "$s" --steps 450000 "${extra[@]}" --out "$dir" --json > "$dir.train.json"
        echo "  $kind $c seed $s: $(( $(date +%s) - t )) s (load $(cut -d' ' -f1-3 /proc/loadavg))"
    fi
    "$BIN" policy evaluate "$dir" --realism deploy/realism/imperfect-bench.toml --benches 32 --seed 1000 --json > "$dir.eval.json"
    "$BIN" policy evaluate "$dir" --benches 1 --json > "$dir.nominal.json"
}
export -f one
export OUT BIN
t0=$(date +%s)
xargs -P 2 -L 1 bash -c 'one "$@"' _ < "$jobs_file"
echo "== $(wc -l < "$jobs_file") runs: $(( $(date +%s) - t0 )) s wall"
