#!/usr/bin/env bash
# The swarm stack (deploy/stack.yaml) on this machine: joins a one-node swarm (`docker swarm init
# --advertise-addr 127.0.0.1`) unless the node is in one already, deploys the stack with one
# worker, scales the workers 1 -> 3 and checks that three distinct workers make progress, then
# `docker stack rm` (the learner writes its final checkpoint on SIGTERM) and a new deploy on the same
# volume must resume the experiment at or beyond where it stood (learner step, accepted
# transitions, policy version, the same worker ids: a replica slot's host name is its identity). Removes the stack and its volumes, and leaves
# the swarm if it joined it. Exits non-zero with a message on any failure.
set -euo pipefail
cd "$(dirname "$0")/.."

UP_TIMEOUT=${UP_TIMEOUT:-240}
EXPERIMENT=farm

fail() {
    echo "swarm.sh: FAIL: $*" >&2
    exit 1
}
docker info >/dev/null 2>&1 || fail "the docker daemon is not reachable (docker info)"
command -v python3 >/dev/null || fail "python3 is needed to read the learner's answers"
free_port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }

deploy/build-images.sh >/dev/null
BIN="${CONCERTO_BIN:-${CARGO_TARGET_DIR:-target}/release/concerto}"
[ -x "$BIN" ] || fail "$BIN not found after deploy/build-images.sh"

STACK="concerto-swarm-$$"
export LEARNER_PORT PROMETHEUS_PORT WORKERS=1 FARM=endless
LEARNER_PORT=$(free_port)
PROMETHEUS_PORT=$(free_port)

joined=0
if [ "$(docker info --format '{{.Swarm.LocalNodeState}}')" != active ]; then
    echo "== docker swarm init --advertise-addr 127.0.0.1"
    docker swarm init --advertise-addr 127.0.0.1 >/dev/null
    joined=1
fi
ok=0
stack_gone() {
    # Every task container and the stack's network are gone (volumes stay).
    [ -z "$(docker ps -aq --filter "label=com.docker.stack.namespace=$STACK")" ] &&
        [ -z "$(docker network ls -q --filter "label=com.docker.stack.namespace=$STACK")" ]
}
wait_gone() {
    local t0
    t0=$(date +%s)
    until stack_gone; do
        [ $(($(date +%s) - t0)) -gt 180 ] && return 1
        sleep 2
    done
}
cleanup() {
    if [ "$ok" != 1 ]; then
        echo "== swarm.sh: service logs (tail)" >&2
        for s in learner experiment worker; do
            docker service logs --tail 20 "${STACK}_$s" >&2 2>/dev/null || true
        done
    fi
    docker stack rm "$STACK" >/dev/null 2>&1 || true
    wait_gone || echo "swarm.sh: warning: the stack's containers did not go away" >&2
    docker volume rm "${STACK}_learner-data" "${STACK}_prometheus-data" >/dev/null 2>&1 || true
    if [ "$joined" = 1 ]; then
        docker swarm leave --force >/dev/null 2>&1 || echo "swarm.sh: warning: swarm leave failed" >&2
    fi
}
trap cleanup EXIT

# `id accepted live` per worker of the experiment, and the experiment's counters, from the learner.
status() {
    "$BIN" experiment status --learner "http://127.0.0.1:$LEARNER_PORT" --id "$EXPERIMENT" 2>/dev/null || true
}
workers() {
    status | python3 -c '
import json, sys
try:
    d = json.load(sys.stdin)
except Exception:
    sys.exit(0)
for w in d["workers"]:
    print(w["worker_id"], w["accepted_transitions"], int(w["live"]))
'
}
counter() { status | python3 -c "import json,sys; print(json.load(sys.stdin)['$1'])" 2>/dev/null || echo 0; }
live_with_data() { workers | awk '$2 > 0 && $3 == 1' | wc -l; }
# Predicates for wait_for (evaluated on every try).
at_least_live() { [ "$(live_with_data)" -ge "$1" ]; }
answers() { [ -n "$(status)" ]; }
accepted_above() { [ "$(counter transitions_accepted)" -gt "$1" ]; }
wait_for() { # wait_for SECONDS DESCRIPTION COMMAND...
    local t0 limit=$1 what=$2
    shift 2
    t0=$(date +%s)
    until "$@"; do
        [ $(($(date +%s) - t0)) -gt "$limit" ] && fail "after ${limit}s: $what
$(status | awk 'NR <= 40')"
        sleep 2
    done
}

deploy() {
    docker stack deploy -c deploy/stack.yaml --resolve-image never "$STACK" >/dev/null
}

echo "== docker stack deploy $STACK (one worker; learner on 127.0.0.1:$LEARNER_PORT)"
t0=$(date +%s)
deploy
wait_for "$UP_TIMEOUT" "one live worker with accepted transitions" at_least_live 1
echo "one worker trains $(($(date +%s) - t0))s after the deploy: $(workers | tr '\n' ';')"

echo "== docker service scale ${STACK}_worker=3"
docker service scale "${STACK}_worker=3" >/dev/null 2>&1 || docker service scale -d "${STACK}_worker=3" >/dev/null
wait_for "$UP_TIMEOUT" "three live workers with accepted transitions" at_least_live 3
declare -A before
while read -r id acc _; do before[$id]=$acc; done < <(workers)
progress() {
    local id n
    for id in "${!before[@]}"; do
        n=$(workers | awk -v i="$id" '$1 == i {print $2}')
        [ "${n:-0}" -gt "${before[$id]}" ] || return 1
    done
}
wait_for 120 "each of the three workers' accepted count grows" progress
echo "three workers make progress: $(workers | tr '\n' ';')"
[ "$(workers | wc -l)" -eq 3 ] || fail "the ledger has $(workers | wc -l) workers, want 3"

step0=$(counter learner_step)
acc0=$(counter transitions_accepted)
ver0=$(counter policy_version)
ids0=$(workers | awk '{print $1}' | sort | tr '\n' ' ')
echo "== docker stack rm $STACK (learner step $step0, accepted $acc0, policy version $ver0)"
docker stack rm "$STACK" >/dev/null
wait_gone || fail "the stack's containers did not go away within 180 s"
docker volume inspect "${STACK}_learner-data" >/dev/null 2>&1 || fail "the learner's volume went with the stack"

echo "== docker stack deploy $STACK again, on the same volume"
export WORKERS=3
deploy
wait_for "$UP_TIMEOUT" "the learner answers for $EXPERIMENT" answers
step1=$(counter learner_step)
acc1=$(counter transitions_accepted)
ver1=$(counter policy_version)
echo "restored: learner step $step1, accepted $acc1, policy version $ver1"
[ "$step1" -ge "$step0" ] || fail "learner step went back from $step0 to $step1"
[ "$acc1" -ge "$acc0" ] || fail "accepted transitions went back from $acc0 to $acc1"
[ "$ver1" -ge "$ver0" ] || fail "policy version went back from $ver0 to $ver1"
ids1=$(workers | awk '{print $1}' | sort | tr '\n' ' ')
[ "$ids1" = "$ids0" ] || fail "the ledger's workers changed across the redeploy: [$ids0] -> [$ids1]"
wait_for "$UP_TIMEOUT" "accepted transitions grow after the redeploy" accepted_above "$acc1"
echo "the experiment goes on after the redeploy: accepted $acc1 -> $(counter transitions_accepted)"

ok=1
echo "swarm.sh: OK (1 -> 3 workers made progress; stack rm and a new deploy resumed at step $step1 >= $step0)"
echo "swarm: 1 passed, 0 failed"
