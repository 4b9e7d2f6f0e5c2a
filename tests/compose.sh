#!/usr/bin/env bash
# Smoke test of the docker compose farm (deploy/compose.yaml): build the images, bring the farm up
# under a unique project name with Prometheus published on a free 127.0.0.1 port, wait until
# Prometheus shows concerto_avg_reward for every worker, kill one worker container (docker kill) and
# check that the other workers keep going and the learner's concerto_transitions_accepted_total keeps
# increasing; then `down -v`. Exits non-zero with a message on any failure.
set -euo pipefail
cd "$(dirname "$0")/.."

WORKERS=(worker-0 worker-1 worker-2)
KILLED=worker-2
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
# Worker w's accepted transitions.
worker_accepted() { value "concerto_worker_transitions_accepted_total{experiment=\"$EXPERIMENT\",worker=\"$1\"}"; }
gt() { python3 -c "import sys; sys.exit(0 if float('${1:-nan}') > float('${2:-nan}') else 1)" 2>/dev/null; }

echo "== ${DC[*]} -p $PROJECT up -d (Prometheus on 127.0.0.1:$PROMETHEUS_PORT)"
t0=$(date +%s)
dc up -d

echo "== waiting for concerto_avg_reward of every worker (at most ${UP_TIMEOUT}s)"
want=$(printf '%s\n' "${WORKERS[@]}" | sed 's/worker-//' | sort | tr '\n' ' ')
while :; do
    got=$(query "concerto_avg_reward{experiment=\"$EXPERIMENT\"}" | awk '$2 == $2+0 {print $1}' | sort | tr '\n' ' ')
    [ "$got" = "$want" ] && break
    [ $(($(date +%s) - t0)) -gt "$UP_TIMEOUT" ] && fail "after ${UP_TIMEOUT}s Prometheus has concerto_avg_reward for workers [$got], want [$want]"
    sleep 2
done
t_series=$(($(date +%s) - t0))
echo "every worker's concerto_avg_reward is in Prometheus ${t_series}s after up:"
query "concerto_avg_reward{experiment=\"$EXPERIMENT\"}" | sed 's/^/  worker /'
[ "$(value 'up{job="concerto-learner"}')" = 1 ] || fail "up{job=\"concerto-learner\"} is not 1"

victim=$(dc ps -q "$KILLED")
[ -n "$victim" ] || fail "no container for $KILLED"
echo "== docker kill $KILLED ($victim)"
docker kill "$victim" >/dev/null
t_kill=$(date +%s)
[ "$(docker inspect -f '{{.State.Running}}' "$victim")" = false ] || fail "$KILLED still running after docker kill"

# The scrape at or after the kill is the baseline: everything above it was accepted afterwards.
sleep_scrape=$(( $(sed -n 's/^ *scrape_interval: *\([0-9]*\)s.*/\1/p' deploy/prometheus/prometheus.yml | head -1) + 1 ))
sleep "$sleep_scrape"
total0=$(value "concerto_transitions_accepted_total{experiment=\"$EXPERIMENT\"}")
declare -A before
for w in "${WORKERS[@]}"; do
    [ "$w" = "$KILLED" ] && continue
    before[$w]=$(worker_accepted "${w#worker-}")
done
killed0=$(worker_accepted "${KILLED#worker-}")
echo "after the kill: transitions_accepted_total $total0; ${KILLED}'s count $killed0"

echo "== waiting for the other workers and the learner to go on (at most ${GO_ON_TIMEOUT}s)"
while :; do
    pending=()
    total=$(value "concerto_transitions_accepted_total{experiment=\"$EXPERIMENT\"}")
    gt "$total" "$total0" || pending+=("transitions_accepted_total $total (was $total0)")
    for w in "${!before[@]}"; do
        n=$(worker_accepted "${w#worker-}")
        gt "$n" "${before[$w]}" || pending+=("$w $n (was ${before[$w]})")
    done
    [ "${#pending[@]}" -eq 0 ] && break
    [ $(($(date +%s) - t_kill)) -gt "$GO_ON_TIMEOUT" ] && fail "after ${GO_ON_TIMEOUT}s these did not increase: ${pending[*]}"
    sleep 2
done
[ "$(docker inspect -f '{{.State.Running}}' "$victim")" = false ] || fail "$KILLED came back after docker kill"
killed1=$(worker_accepted "${KILLED#worker-}")
[ "$killed1" = "$killed0" ] || fail "$KILLED is dead but its count went from $killed0 to $killed1"
t_go_on=$(($(date +%s) - t_kill))
echo "the farm goes on without $KILLED (${t_go_on}s after the kill): transitions_accepted_total $total0 -> $total"
for w in "${!before[@]}"; do echo "  $w: ${before[$w]} -> $(worker_accepted "${w#worker-}")"; done
[ "$(value 'up{job="concerto-learner"}')" = 1 ] || fail "up{job=\"concerto-learner\"} is not 1 after the kill"

ok=1
echo "compose.sh: OK (series for all ${#WORKERS[@]} workers ${t_series}s after up; farm went on after docker kill $KILLED)"
echo "compose: 1 passed, 0 failed"
