#!/usr/bin/env bash
# Wall time of one training run embedded (`concerto train`) against the same run distributed (a
# `concerto learner` process and one `concerto worker` process over loopback gRPC), ROUNDS times
# alternating, on the same spec (40hz-standard, default preset, seed 0). Prints one line per run and
# the ratio of the medians. Usage: scripts/distributed-vs-embedded.sh [STEPS=100000] [ROUNDS=2]
set -euo pipefail
cd "$(dirname "$0")/.."
STEPS=${1:-100000}
ROUNDS=${2:-2}
BIN="${CARGO_TARGET_DIR:-target}/release/concerto"
[ -x "$BIN" ] || cargo build --release -p concerto --locked
WORK=$(mktemp -d)
trap 'kill $(jobs -p) 2>/dev/null || true; rm -rf "$WORK"' EXIT
free_port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }
now() { date +%s.%N; }

embedded=()
distributed=()
for r in $(seq 1 "$ROUNDS"); do
    t0=$(now)
    "$BIN" train --condition 40hz-standard --seed 0 --steps "$STEPS" --out "$WORK/e$r" --json > "$WORK/e$r.json" 2>/dev/null
    t1=$(now)
    e=$(python3 -c "print(round($t1 - $t0, 1))")
    best=$(python3 -c "import json; print(json.load(open('$WORK/e$r.json'))['best_avg_reward'])")
    embedded+=("$e")
    echo "round $r embedded:    ${e} s wall, best $best"

    port=$(free_port)
    "$BIN" learner --listen "127.0.0.1:$port" --data "$WORK/d$r" --checkpoint-secs 3600 2> "$WORK/l$r.log" &
    lpid=$!
    until "$BIN" experiment create --learner "http://127.0.0.1:$port" --id x --condition 40hz-standard --seed 0 >/dev/null 2>&1; do sleep 0.1; done
    t0=$(now)
    "$BIN" worker --learner "http://127.0.0.1:$port" --experiment x --worker-id 0 --condition 40hz-standard \
        --steps "$STEPS" --out "$WORK/w$r" > /dev/null 2> "$WORK/w$r.log"
    t1=$(now)
    kill -TERM "$lpid"; wait "$lpid" || true
    d=$(python3 -c "print(round($t1 - $t0, 1))")
    best=$(python3 -c "import json; print(json.load(open('$WORK/w$r/summary.json'))['best_avg_reward'])")
    distributed+=("$d")
    echo "round $r distributed: ${d} s wall, best $best"
done
python3 - "${embedded[*]}" "${distributed[*]}" <<'EOF'
import statistics, sys
e = [float(x) for x in sys.argv[1].split()]
d = [float(x) for x in sys.argv[2].split()]
me, md = statistics.median(e), statistics.median(d)
print(f"median embedded {me:.1f} s, distributed {md:.1f} s: distributed / embedded = {md / me:.3f}")
EOF
