#!/usr/bin/env bash
# The workflow of docs/sim-to-bench.md: a policy trained in simulation with the robust setting is
# taken to benches it never saw and trained on there at real-time pace, beside a from-scratch run of
# the same length on the same bench.
#  1. The source (SOURCE=DIR to reuse one): `concerto train --condition 40hz-standard --steps 450000
#     --realism deploy/realism/train-wide-ideal.toml --config deploy/realism/history8-utd3-wide.toml`.
#  2. One learner. For each bench seed S in SEEDS: experiment `warm-S` (--from SOURCE --average AVERAGE)
#     and experiment `scratch-S` (random weights), both with the robust real-time config, the
#     COMPOSER rule set (default guarded: it publishes only its decisions and falls back to the best
#     measured policy, so a fine-tune cannot end below its start by more than a window's noise),
#     --realism deploy/realism/imperfect-bench.toml --seed S (worker id 0 flies draw (S, 0) of that
#     distribution) and --max-env-steps STEPS; one `worker --realtime --worker-id 0` each, one
#     experiment at a time (they share the machine's cores).
#  3. The learner stopped, `policy evaluate DIR V --realism imperfect-bench.toml --benches 1 --seed S`
#     scores on that very bench: warm-S version 1 (the source: before), warm-S's latest (after) and
#     scratch-S's latest, each beside the 1000 Hz PID on the same bench.
# Prints one JSON line per bench (OUT/benches.jsonl).
# Usage: [SOURCE=DIR] [SEEDS="1 2 3 4"] [STEPS=50000] [AVERAGE=50] [COMPOSER=guarded] scripts/sim-to-bench.sh [OUT=/tmp/sim-to-bench]
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-/tmp/sim-to-bench}
SEEDS=${SEEDS:-"1 2 3 4"}
STEPS=${STEPS:-50000}
AVERAGE=${AVERAGE:-50}
COMPOSER=${COMPOSER:-guarded}
BIN="${BIN:-${CARGO_TARGET_DIR:-target}/release/concerto}"
[ -x "$BIN" ] || cargo build --release -p concerto --locked
mkdir -p "$OUT"
OUT=$(cd "$OUT" && pwd)
BENCHES=deploy/realism/imperfect-bench.toml
RT_CFG=deploy/realism/history8-utd3-wide-realtime.toml
free_port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }

SOURCE=${SOURCE:-$OUT/source}
if [ ! -f "$SOURCE/summary.json" ]; then
    t=$(date +%s)
    "$BIN" train --condition 40hz-standard --steps 450000 --realism deploy/realism/train-wide-ideal.toml \
        --config deploy/realism/history8-utd3-wide.toml --out "$SOURCE" > "$OUT/source.log" 2>&1
    echo "source trained in $(($(date +%s) - t)) s" >&2
fi

port=$(free_port)
url="http://127.0.0.1:$port"
"$BIN" learner --listen "127.0.0.1:$port" --data "$OUT/data" > "$OUT/learner.log" 2>&1 &
learner=$!
trap 'kill -TERM $learner 2> /dev/null || true' EXIT

# fly ID [--from ...]: create experiment ID on bench seed $seed and fly it to its end.
fly() {
    local id=$1 created=""; shift
    for _ in $(seq 100); do
        if "$BIN" experiment create --learner "$url" --id "$id" --condition 40hz-standard \
            --config "$RT_CFG" --realism "$BENCHES" --seed "$seed" --max-env-steps "$STEPS" \
            --composer-mode "$COMPOSER" "$@" \
            > /dev/null 2> "$OUT/$id.create.err"; then created=1; break; fi
        # Only a learner that is not up yet is waited for; a refusal ends the run.
        grep -q "cannot connect\|retry shortly" "$OUT/$id.create.err" || break
        sleep 0.2
    done
    [ -n "$created" ] || { cat "$OUT/$id.create.err" >&2; exit 1; }
    local t; t=$(date +%s)
    "$BIN" worker --learner "$url" --experiment "$id" --worker-id 0 --realtime \
        --status-file "$OUT/$id.worker.json" --out "$OUT/$id.worker" > "$OUT/$id.worker.log" 2>&1
    "$BIN" experiment status --learner "$url" --id "$id" > "$OUT/$id.status.json"
    echo "$id: $(($(date +%s) - t)) s" >&2
}

for seed in $SEEDS; do
    fly "warm-$seed" --from "$SOURCE" --average "$AVERAGE"
    fly "scratch-$seed"
done
kill -TERM "$learner"; wait "$learner" || true
trap - EXIT

for seed in $SEEDS; do
    score() { "$BIN" policy evaluate "$OUT/data/experiments/$1" "$2" --realism "$BENCHES" --benches 1 --seed "$seed" --json; }
    score "warm-$seed" 1 > "$OUT/warm-$seed.before.json"
    score "warm-$seed" 0 > "$OUT/warm-$seed.after.json"
    score "scratch-$seed" 0 > "$OUT/scratch-$seed.after.json"
    "$BIN" policy log "$OUT/data/experiments/warm-$seed" --json > "$OUT/warm-$seed.log.json"
    python3 - "$OUT" "$seed" << 'EOF'
import json, sys
out, seed = sys.argv[1], sys.argv[2]
load = lambda name: json.load(open(f"{out}/{name}"))
def cost(name):
    s = load(name)["summary"]
    return {"version": s["version"], "cost": s["median_cost"][0], "pid_1000hz": s["median_cost"][1],
            "improvement_pct": s["median_improvement_pct"], "damage_events": s["damage_events"]}
log = load(f"warm-{seed}.log.json")
last = log[-1]
row = {"bench_seed": int(seed),
       "before": cost(f"warm-{seed}.before.json"), "after": cost(f"warm-{seed}.after.json"),
       "scratch": cost(f"scratch-{seed}.after.json"),
       # Who made the version the fine-tune ends on (a composer branch, SAC, or the warm start kept).
       "after_branch": last["branch"], "versions": len(log), "from": log[0].get("from")}
for run in (f"warm-{seed}", f"scratch-{seed}"):
    w, st = load(f"{run}.worker.json"), load(f"{run}.status.json")
    row[run.split("-")[0] + "_run"] = {
        "env_steps": st["env_steps"], "updates": st["updates"],
        "achieved_updates_per_transition": st["achieved_updates_per_transition"],
        "missed_deadlines": w["missed_deadlines"],
        "damage_events": json.load(open(f"{out}/{run}.worker/summary.json"))["damage_events"]}
print(json.dumps(row))
EOF
done | tee "$OUT/benches.jsonl"
