#!/usr/bin/env bash
# Smoke test of the docker compose farm (deploy/compose.yaml): build the images, bring the farm up
# with `--scale worker=4` under a unique project name (Prometheus and the learner published on free
# 127.0.0.1 ports), and check:
#   1. four distinct workers (one per replica, each registered under its host name) have accepted
#      transitions in `concerto experiment status`, and Prometheus shows concerto_avg_reward for each;
#   2. after `docker kill` of one replica the other three go on and its lease is freed
#      (live = false); what its status file says was acknowledged is in the ledger;
#   3. after `docker start` of the same container it has the same worker id, resumed its sequence
#      right after the ledger's last one, its accepted count grows, no fifth worker appeared and
#      concerto_batches_duplicate_total did not move.
# Then `down -v`. Exits non-zero with a message on any failure.
set -euo pipefail
cd "$(dirname "$0")/.."

SCALE=4
EXPERIMENT=farm
UP_TIMEOUT=${UP_TIMEOUT:-300}
GO_ON_TIMEOUT=${GO_ON_TIMEOUT:-180}

fail() {
    echo "compose.sh: FAIL: $*" >&2
    exit 1
}

if docker compose version >/dev/null 2>&1; then
    DC=(docker compose)
elif docker-compose version >/dev/null 2>&1; then
    DC=(docker-compose)
else
    fail "neither \`docker compose\` nor \`docker-compose\` works (apt-get install docker-compose)"
fi
docker info >/dev/null 2>&1 || fail "the docker daemon is not reachable (docker info)"
command -v python3 >/dev/null || fail "python3 is needed to read Prometheus' answers"

free_port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }

deploy/build-images.sh
BIN="${CONCERTO_BIN:-${CARGO_TARGET_DIR:-target}/release/concerto}"
[ -x "$BIN" ] || fail "$BIN not found after deploy/build-images.sh"

PROJECT="concerto-smoke-$$-$(date +%s)"
export PROMETHEUS_PORT LEARNER_PORT
PROMETHEUS_PORT=$(free_port)
LEARNER_PORT=$(free_port)
dc() { "${DC[@]}" -p "$PROJECT" -f deploy/compose.yaml "$@"; }

ok=0
cleanup() {
    if [ "$ok" != 1 ]; then
        echo "== compose.sh: last log lines of each service" >&2
        dc logs --no-color --tail 30 >&2 || true
    fi
    dc down -v --remove-orphans >/dev/null 2>&1 || echo "compose.sh: warning: down -v failed" >&2
}
trap cleanup EXIT

# Instant query: prints "worker value" per series (worker "-" when the series has no worker label).
query() {
    python3 - "http://127.0.0.1:$PROMETHEUS_PORT" "$1" <<'EOF'
import json, sys, urllib.parse, urllib.request
base, q = sys.argv[1], sys.argv[2]
try:
    with urllib.request.urlopen(base + "/api/v1/query?" + urllib.parse.urlencode({"query": q}), timeout=5) as r:
        d = json.load(r)
except Exception as e:  # Prometheus not up yet: no series
    sys.exit(0)
for s in d.get("data", {}).get("result", []):
    print(s["metric"].get("worker", "-"), s["value"][1])
EOF
}
# The value of a one-series query, or empty.
value() { query "$1" | awk 'NR == 1 {print $2}'; }
gt() { python3 -c "import sys; sys.exit(0 if float('${1:-nan}') > float('${2:-nan}') else 1)" 2>/dev/null; }
dups() { value "concerto_batches_duplicate_total{experiment=\"$EXPERIMENT\"}"; }

# The learner's ledger from `concerto experiment status`, one line per worker:
# "id name accepted last_sequence live" (nothing while the learner does not answer).
ledger() {
    "$BIN" experiment status --learner "http://127.0.0.1:$LEARNER_PORT" --id "$EXPERIMENT" 2>/dev/null |
        python3 -c '
import json, sys
try:
    d = json.load(sys.stdin)
except Exception:
    sys.exit(0)
for w in d["workers"]:
    print(w["worker_id"], w.get("worker_name") or "-", w["accepted_transitions"], w["last_sequence"], int(w["live"]))
' || true
}
# Field $2 (3 accepted, 4 last_sequence, 5 live) of worker id $1.
field() { ledger | awk -v id="$1" -v f="$2" '$1 == id {print $f}'; }

echo "== ${DC[*]} -p $PROJECT up -d --scale worker=$SCALE (Prometheus on 127.0.0.1:$PROMETHEUS_PORT)"
t0=$(date +%s)
dc up -d --scale "worker=$SCALE"

echo "== waiting for $SCALE live workers with accepted transitions and concerto_avg_reward (at most ${UP_TIMEOUT}s)"
while :; do
    n_ledger=$(ledger | awk '$3 > 0 && $5 == 1' | wc -l)
    n_series=$(query "concerto_avg_reward{experiment=\"$EXPERIMENT\"}" | awk '$2 == $2+0 {print $1}' | sort -u | wc -l)
    [ "$n_ledger" -ge "$SCALE" ] && [ "$n_series" -ge "$SCALE" ] && break
    [ $(($(date +%s) - t0)) -gt "$UP_TIMEOUT" ] && fail "after ${UP_TIMEOUT}s: $n_ledger live workers with transitions in the ledger, $n_series in Prometheus; want $SCALE. Ledger:
$(ledger)"
    sleep 2
done
t_series=$(($(date +%s) - t0))
echo "$SCALE workers ${t_series}s after up (id name accepted last_sequence live):"
ledger | sed 's/^/  /'
[ "$(ledger | wc -l)" -eq "$SCALE" ] || fail "the ledger has $(ledger | wc -l) workers, want $SCALE"
[ "$(ledger | awk '{print $2}' | sort -u | wc -l)" -eq "$SCALE" ] || fail "worker names are not distinct"
[ "$(value 'up{job="concerto-learner"}')" = 1 ] || fail "up{job=\"concerto-learner\"} is not 1"

# (awk, not head: head would close the pipe early, and pipefail would make that a failure.)
victim=$(dc ps -q worker | awk 'NR == 1')
[ -n "$victim" ] || fail "no worker container"
host=$(docker inspect -f '{{.Config.Hostname}}' "$victim")
vid=$(ledger | awk -v h="$host" '$2 == h {print $1}')
[ -n "$vid" ] || fail "no worker named $host (the container's host name) in the ledger"
echo "== docker kill of the replica $host (worker id $vid)"
docker kill "$victim" >/dev/null
t_kill=$(date +%s)
[ "$(docker inspect -f '{{.State.Running}}' "$victim")" = false ] || fail "$host still running after docker kill"

# Everything its status file says was acknowledged must be in the ledger.
status_copy="${TMPDIR:-/tmp}/$PROJECT-status.json"
docker cp "$victim:/data/status.json" "$status_copy" >/dev/null || fail "no status file in the killed container"
read -r file_seq file_acked < <(python3 -c 'import json,sys; d=json.load(open(sys.argv[1])); print(d["last_acked_sequence"], d["acked_transitions"])' "$status_copy")
rm -f "$status_copy"

declare -A before
while read -r id _ acc _ _; do [ "$id" = "$vid" ] || before[$id]=$acc; done < <(ledger)
total0=$(ledger | awk '{s += $3} END {print s}')
echo "== waiting for the other workers to go on and the victim's lease to be freed (at most ${GO_ON_TIMEOUT}s)"
while :; do
    pending=()
    for id in "${!before[@]}"; do
        n=$(field "$id" 3)
        gt "$n" "${before[$id]}" || pending+=("worker $id: $n (was ${before[$id]})")
    done
    [ "$(field "$vid" 5)" = 0 ] || pending+=("worker $vid still live")
    [ "${#pending[@]}" -eq 0 ] && break
    [ $(($(date +%s) - t_kill)) -gt "$GO_ON_TIMEOUT" ] && fail "after ${GO_ON_TIMEOUT}s: ${pending[*]}"
    sleep 2
done
[ "$(docker inspect -f '{{.State.Running}}' "$victim")" = false ] || fail "$host came back by itself after docker kill"
led_seq=$(field "$vid" 4)
led_acc=$(field "$vid" 3)
[ "$led_seq" -ge "$file_seq" ] || fail "the status file acknowledged sequence $file_seq, the ledger has only $led_seq"
[ "$led_acc" -ge "$file_acked" ] || fail "the status file counts $file_acked acknowledged transitions, the ledger $led_acc"
echo "the farm goes on without $host ($(($(date +%s) - t_kill))s after the kill); its status file: sequence $file_seq, $file_acked transitions acknowledged; the ledger: $led_seq, $led_acc"
dup0=$(dups)

echo "== docker start of the same container: it must resume its sequence after $led_seq"
docker start "$victim" >/dev/null
t_start=$(date +%s)
while :; do
    n=$(field "$vid" 3)
    gt "$n" "$led_acc" && [ "$(field "$vid" 5)" = 1 ] && break
    [ $(($(date +%s) - t_start)) -gt "$GO_ON_TIMEOUT" ] && fail "after ${GO_ON_TIMEOUT}s the restarted $host (worker $vid) has $n accepted (was $led_acc)"
    sleep 2
done
resumed=$(docker logs "$victim" 2>&1 | grep ' registered' | tail -1)
echo "  its registration: $resumed"
echo "$resumed" | grep -q "worker_id=$vid " || fail "the restarted replica registered as another worker id: $resumed"
echo "$resumed" | grep -q "last_sequence=$led_seq" || fail "the restarted replica did not resume after sequence $led_seq: $resumed"
[ "$(ledger | wc -l)" -eq "$SCALE" ] || fail "after the restart the ledger has $(ledger | wc -l) workers, want $SCALE"
sleep "$(( $(sed -n 's/^ *scrape_interval: *\([0-9]*\)s.*/\1/p' deploy/prometheus/prometheus.yml | awk 'NR == 1') + 1 ))"
dup1=$(dups)
[ "${dup1:-0}" = "${dup0:-0}" ] || fail "concerto_batches_duplicate_total went from $dup0 to $dup1 across the restart"
total1=$(ledger | awk '{s += $3} END {print s}')
echo "worker $vid resumed $(($(date +%s) - t_start))s after docker start; accepted transitions $total0 -> $total1; duplicates ${dup1:-0}"
[ "$(value 'up{job="concerto-learner"}')" = 1 ] || fail "up{job=\"concerto-learner\"} is not 1 at the end"

ok=1
echo "compose.sh: OK ($SCALE distinct workers ${t_series}s after up; the farm went on after docker kill of one; it resumed its sequence after docker start)"
echo "compose: 1 passed, 0 failed"
