#!/usr/bin/env bash
# concerto's SAC update beside a JAX SAC of the same shape (ANCHOR=path/to/jax_sac_bench.py, not shipped
# here; without it only concerto is measured), one core pinned,
# ROUNDS interleaved rounds: per round `concerto bench sac` (default actor, --actor mlp, and groups of
# E experiments) then the JAX SAC (one jit per update, and --scan 100). Prints one JSON line per
# measurement and the medians. OLD=path/to/another/concerto adds that binary to every round
# (before/after comparisons). The JAX venv is made on first use (pip: jax flax optax numpy).
# Usage: scripts/sac-anchor.sh [ROUNDS=3] [SECONDS=4] [GROUPS="1 2 3 4 6 12"]
set -euo pipefail
cd "$(dirname "$0")/.."
ROUNDS=${1:-3}
SECS=${2:-4}
GROUPS_LIST=${3:-"1 2 3 4 6 12"}
BIN="${CARGO_TARGET_DIR:-target}/release/concerto"
[ -x "$BIN" ] || cargo build --release -p concerto --locked
ANCHOR=${ANCHOR:-}
VENV=${JAX_VENV:-${CARGO_TARGET_DIR:-target}/jax-venv}
if [ -f "$ANCHOR" ] && [ ! -x "$VENV/bin/python" ]; then
    python3 -m venv "$VENV" && "$VENV/bin/pip" install -q jax flax optax numpy
fi
OUT=$(mktemp -d)
pin() { taskset -c 0 "$@"; }
for r in $(seq "$ROUNDS"); do
    load=$(cut -d' ' -f1 /proc/loadavg)
    for actor in concerto mlp; do
        for e in $GROUPS_LIST; do
            v=$(pin "$BIN" bench sac --seconds "$SECS" --actor "$actor" --experiments "$e" --json)
            echo "{\"round\":$r,\"load\":$load,\"what\":\"concerto-$actor-E$e\",\"result\":$v}" | tee -a "$OUT/all.jsonl"
        done
        if [ -n "${OLD:-}" ]; then
            v=$(pin "$OLD" bench sac --seconds "$SECS" --actor "$actor" --json)
            echo "{\"round\":$r,\"load\":$load,\"what\":\"old-$actor-E1\",\"result\":$v}" | tee -a "$OUT/all.jsonl"
        fi
    done
    if [ -f "$ANCHOR" ]; then
        pin "$VENV/bin/python" "$ANCHOR" --obs-dim 36 --updates 3000 --scan 100 --json "$OUT/jax$r.json" > /dev/null 2>&1
        v=$(python3 -c "import json; d=json.load(open('$OUT/jax$r.json'))['results']; print(json.dumps({'updates_per_second': d['updates_per_s']['median'], 'scan_updates_per_second': d['scan_updates_per_s']}))")
        echo "{\"round\":$r,\"load\":$load,\"what\":\"jax\",\"result\":$v}" | tee -a "$OUT/all.jsonl"
    fi
done
python3 - "$OUT/all.jsonl" <<'EOF'
import json, statistics, sys
rows = [json.loads(l) for l in open(sys.argv[1])]
by = {}
for r in rows:
    res = r["result"]
    if r["what"] == "jax":
        by.setdefault("jax one-jit", []).append(res["updates_per_second"])
        by.setdefault("jax scan 100", []).append(res["scan_updates_per_second"])
    else:
        by.setdefault(r["what"] + " per experiment", []).append(res["updates_per_second"])
        by.setdefault(r["what"] + " total", []).append(res.get("total_updates_per_second", res["updates_per_second"]))
print("== medians over %d rounds (updates/s, one core pinned)" % max(r["round"] for r in rows))
med = {k: statistics.median(v) for k, v in by.items()}
for k, v in med.items():
    print(f"{k:40s} {v:8.0f}   ({', '.join(f'{x:.0f}' for x in by[k])})")
for a in ["concerto", "mlp"]:
    one = med.get(f"concerto-{a}-E1 total")
    if one and "jax scan 100" in med:
        print(f"{a}: E=1 / JAX scan = {one / med['jax scan 100']:.2f}, E=1 / JAX one-jit = {one / med['jax one-jit']:.2f}")
    for k, v in med.items():
        if k.startswith(f"concerto-{a}-E") and k.endswith(" total") and one:
            print(f"{a}: {k.split()[0]} total / E=1 = {v / one:.2f}")
EOF
