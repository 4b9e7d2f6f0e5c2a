#!/usr/bin/env bash
# One SAC update on 1 and on N learner threads (`concerto bench sac --threads`), for the default preset
# and the robust setting (deploy/realism/history8-utd3-wide.toml), ROUNDS interleaved rounds in one
# sitting; OLD=path/to/another/concerto adds that binary to every round (before/after). Prints one
# JSON line per measurement (with the load average before it), then the medians and the N/1 ratios.
# Usage: scripts/sac-threads.sh [ROUNDS=3] [SECONDS=4] [N=2]
set -euo pipefail
cd "$(dirname "$0")/.."
ROUNDS=${1:-3}
SECS=${2:-4}
N=${3:-2}
BIN="${CARGO_TARGET_DIR:-target}/release/concerto"
[ -x "$BIN" ] || cargo build --release -p concerto --locked
OUT=$(mktemp -d)
bins="new=$BIN"
[ -n "${OLD:-}" ] && bins="$bins old=$OLD"
for r in $(seq "$ROUNDS"); do
    for setting in default robust; do
        cfg=()
        [ "$setting" = robust ] && cfg=(--config deploy/realism/history8-utd3-wide.toml)
        for pair in $bins; do
            name=${pair%%=*}
            bin=${pair#*=}
            for t in 1 "$N"; do
                load=$(cut -d' ' -f1 /proc/loadavg)
                v=$("$bin" bench sac --seconds "$SECS" --threads "$t" "${cfg[@]}" --json)
                echo "{\"round\":$r,\"load\":$load,\"bin\":\"$name\",\"setting\":\"$setting\",\"threads\":$t,\"result\":$v}" | tee -a "$OUT/all.jsonl"
            done
        done
    done
done
python3 - "$OUT/all.jsonl" <<'EOF'
import json, statistics, sys
rows = [json.loads(l) for l in open(sys.argv[1])]
by = {}
for r in rows:
    by.setdefault((r["bin"], r["setting"], r["threads"]), []).append(r["result"]["updates_per_second"])
print("== medians over %d rounds (updates/s)" % max(r["round"] for r in rows))
for (b, s, t), v in sorted(by.items()):
    print(f"{b:4s} {s:8s} threads {t}: {statistics.median(v):7.0f}   ({', '.join(f'{x:.0f}' for x in v)})")
for b in sorted({k[0] for k in by}):
    for s in ["default", "robust"]:
        ts = sorted(t for (bb, ss, t) in by if bb == b and ss == s)
        if len(ts) == 2:
            one, n = (statistics.median(by[(b, s, t)]) for t in ts)
            per = [y / x for x, y in zip(by[(b, s, ts[0])], by[(b, s, ts[1])])]
            print(f"{b:4s} {s:8s} {ts[1]} threads / 1: {n / one:.2f} (round by round {', '.join(f'{p:.2f}' for p in per)})")
EOF
