#!/usr/bin/env bash
# The paper's Table 3 on the compose farm: `FARM=table3 up -d --scale worker=N` (12 experiments of
# 450,000 env steps), waits until every experiment is finished, prints the wall time, `experiment
# list` and `concerto report` of the learner's data volume, then `down -v`.
# Usage: scripts/farm-table3.sh [WORKERS=4] [FARM=table3]
set -euo pipefail
cd "$(dirname "$0")/.."
WORKERS=${1:-4}
FARM=${2:-table3}
export FARM
BIN="${CARGO_TARGET_DIR:-target}/release/concerto"
deploy/build-images.sh >/dev/null
if docker compose version >/dev/null 2>&1; then DC=(docker compose); else DC=(docker-compose); fi
PROJECT="concerto-$FARM-$$"
export LEARNER_PORT PROMETHEUS_PORT
LEARNER_PORT=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')
PROMETHEUS_PORT=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')
dc() { "${DC[@]}" -p "$PROJECT" -f deploy/compose.yaml "$@"; }
trap 'dc down -v --remove-orphans >/dev/null 2>&1 || true' EXIT
URL="http://127.0.0.1:$LEARNER_PORT"

t0=$(date +%s)
dc up -d --scale "worker=$WORKERS" >/dev/null 2>&1
echo "== $PROJECT up with $WORKERS workers at $(date -u +%H:%M:%S)"
while :; do
    rows=$("$BIN" experiment list --learner "$URL" --json 2>/dev/null || echo '[]')
    read -r total finished < <(python3 -c 'import json,sys; r=json.loads(sys.argv[1]); print(len(r), sum(x["state"]=="finished" for x in r))' "$rows")
    if [ "$total" -gt 0 ] && [ "$finished" = "$total" ]; then break; fi
    if [ $(( ($(date +%s) - t0) % 300 )) -lt 30 ]; then
        echo "$(( $(date +%s) - t0 )) s: $finished of $total finished"
    fi
    sleep 30
done
wall=$(( $(date +%s) - t0 ))
echo "== every experiment finished after $wall s wall ($WORKERS workers, load $(cut -d' ' -f1-3 /proc/loadavg))"
"$BIN" experiment list --learner "$URL"
echo "== concerto report of the learner's data volume"
docker run --rm -v "${PROJECT}_learner-data:/data:ro" "${CONCERTO_IMAGE:-concerto:latest}" report --runs /data
