#!/usr/bin/env bash
# The measurements of docs/realtime.md: for the default preset and for history8-utd3-wide, one bench
# at 40 Hz standard for STEPS env steps (450,000 = 225 s of bench time), flown two ways:
#   rt      a learner service with `[learner] pace = "realtime"` and one `concerto worker --realtime`
#           (wall-clock slots; the learner answers at once and trains in between), its experiment
#           status sampled every 5 s;
#   train   the unpaced embedded run of the same spec (`concerto train`: the bench waits for every
#           owed update).
# Then each run's latest policy is scored on the ideal bench (`policy evaluate --benches 1`).
# One run at a time (they share the machine's cores). Prints one JSON line per run. THREADS=N gives
# the realtime learner `[learner] threads = N` (an update on N cores); RUNS="rt" skips the unpaced runs.
# Usage: [STEPS=450000] [SETTINGS="default robust"] [THREADS=1] [RUNS="rt train"] scripts/realtime-runs.sh [OUT=/tmp/realtime-runs]
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-/tmp/realtime-runs}
STEPS=${STEPS:-450000}
SETTINGS=${SETTINGS:-"default robust"}
THREADS=${THREADS:-1}
RUNS=${RUNS:-"rt train"}
BIN="${BIN:-${CARGO_TARGET_DIR:-target}/release/concerto}"
[ -x "$BIN" ] || cargo build --release -p concerto --locked
mkdir -p "$OUT"
free_port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }

# One JSON line of a finished run: row KIND SETTING WALL SUMMARY NOMINAL THREADS [STATUS WORKER]
# (the realtime runs add the learner's status and the worker's status file).
row() {
    python3 - "$@" << 'EOF'
import json, sys
kind, setting, wall, summary, nominal, threads = sys.argv[1:7]
load = lambda p: json.load(open(p))
s, n = load(summary), load(nominal)["summary"]
out = {"setting": setting, "run": kind, "threads": int(threads), "wall_seconds": float(wall),
       "best_avg_reward": s["best_avg_reward"], "damage_events": s["damage_events"],
       # The latest policy on the ideal bench: its cost, the 1000 Hz PID's, the gain, damage.
       "nominal": {"version": n["version"], "cost": n["median_cost"][0], "pid_1000hz": n["median_cost"][1],
                   "improvement_pct": n["median_improvement_pct"], "damage_events": n["damage_events"],
                   "peak_abs_error_deg": n["peak_abs_error_deg"]}}
if kind == "realtime":
    st, w = load(sys.argv[7]), load(sys.argv[8])
    out.update({k: w[k] for k in ("bench_wall_seconds", "missed_deadlines", "realtime_priority",
                                  "handed_over_transitions", "dropped_transitions")})
    out.update({k: st[k] for k in ("updates", "achieved_updates_per_transition", "forgone_updates")})
else:
    out["updates"] = s["updates"]
print(json.dumps(out))
EOF
}

for setting in $SETTINGS; do
    case $setting in
        default) cfg=""; rt_cfg=deploy/realism/realtime.toml ;;
        robust) cfg=deploy/realism/history8-utd3-wide.toml; rt_cfg=deploy/realism/history8-utd3-wide-realtime.toml ;;
        *) echo "unknown setting $setting" >&2; exit 2 ;;
    esac

    # Real time: a learner, one experiment, one --realtime worker.
    d="$OUT/$setting-rt$([ "$THREADS" = 1 ] || echo "-t$THREADS")"
    if [[ " $RUNS " == *" rt "* ]]; then
    rm -rf "$d"; mkdir -p "$d"
    # Both realtime configs end in their [learner] table.
    cp "$rt_cfg" "$d/config.toml"; echo "threads = $THREADS" >> "$d/config.toml"; rt_cfg="$d/config.toml"
    port=$(free_port)
    "$BIN" learner --listen "127.0.0.1:$port" --data "$d/data" --checkpoint-secs 3600 > "$d/learner.log" 2>&1 &
    learner=$!
    url="http://127.0.0.1:$port"
    for _ in $(seq 100); do
        "$BIN" experiment create --learner "$url" --id rt --condition 40hz-standard --config "$rt_cfg" > /dev/null 2>&1 && break
        sleep 0.2
    done
    t=$(date +%s.%N)
    "$BIN" worker --learner "$url" --experiment rt --worker-id 0 --realtime --steps "$STEPS" \
        --status-file "$d/worker.json" --out "$d/worker" > "$d/worker.log" 2>&1 &
    worker=$!
    while kill -0 "$worker" 2> /dev/null; do
        "$BIN" experiment status --learner "$url" --id rt >> "$d/status.jsonl" 2> /dev/null || true
        sleep 5
    done
    wait "$worker"
    wall=$(python3 -c "import time; print(round(time.time() - $t, 1))")
    "$BIN" experiment status --learner "$url" --id rt > "$d/status.json"
    kill -TERM "$learner"; wait "$learner" || true
    "$BIN" policy evaluate "$d/data/experiments/rt" --benches 1 --json > "$d/nominal.json"
    row realtime "$setting" "$wall" "$d/worker/summary.json" "$d/nominal.json" "$THREADS" "$d/status.json" "$d/worker.json"
    fi

    # Unpaced: the embedded run of the same spec.
    [[ " $RUNS " == *" train "* ]] || continue
    d="$OUT/$setting-train"
    rm -rf "$d"
    t=$(date +%s.%N)
    "$BIN" train --condition 40hz-standard --steps "$STEPS" ${cfg:+--config "$cfg"} --out "$d" --json > "$OUT/$setting-train.summary.json"
    wall=$(python3 -c "import time; print(round(time.time() - $t, 1))")
    "$BIN" policy evaluate "$d" --benches 1 --json > "$OUT/$setting-train.nominal.json"
    row unpaced "$setting" "$wall" "$OUT/$setting-train.summary.json" "$OUT/$setting-train.nominal.json" 1
done | tee "$OUT/runs.jsonl"
