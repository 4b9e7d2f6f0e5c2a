#!/usr/bin/env bash
# The README's test command. On a fresh machine of this kind (Debian, Rust and Docker as they come)
# it first installs what the tests need, then runs every test: `cargo test --workspace --release
# --locked --features concerto/fault-injection` (the tests' fault injection compiled into the tested
# binary; extra arguments go to cargo test), the Python bench host's tests in their own venv
# (tests/python.sh), the compose farm smoke test (tests/compose.sh) and
# the swarm stack test (tests/swarm.sh; it joins a one-node swarm and leaves it). CONCERTO_SKIP_COMPOSE=1
# skips both Docker tests, e.g. on a machine without Docker; it says so, nothing is skipped silently.
set -euo pipefail
cd "$(dirname "$0")/.."

# What the tests run besides cargo: tests/tests/prometheus.rs starts Debian's Prometheus server;
# tests/compose.sh builds FROM scratch images (objcopy), runs the compose farm and reads
# Prometheus' answers with python3.
need_apt=()
command -v python3 >/dev/null || need_apt+=(python3)
# tests/python.sh makes a venv (Debian's python3 needs python3-venv for that).
python3 -c 'import ensurepip, venv' >/dev/null 2>&1 || need_apt+=(python3-venv)
[ -x /usr/bin/prometheus ] || need_apt+=(prometheus)
command -v objcopy >/dev/null || need_apt+=(binutils)
if [ "${CONCERTO_SKIP_COMPOSE:-0}" != 1 ]; then
    docker compose version >/dev/null 2>&1 || docker-compose version >/dev/null 2>&1 ||
        need_apt+=(docker-compose)
fi
if [ "${#need_apt[@]}" -gt 0 ]; then
    echo "== installing ${need_apt[*]} (apt-get)"
    sudo=()
    [ "$(id -u)" -eq 0 ] || sudo=(sudo)
    export DEBIAN_FRONTEND=noninteractive
    "${sudo[@]}" apt-get update -qq
    "${sudo[@]}" apt-get install -y -qq --no-install-recommends "${need_apt[@]}"
    # The package may start Prometheus as a system service on :9090; the tests start their own.
    "${sudo[@]}" service prometheus stop >/dev/null 2>&1 || true
fi

echo "== cargo test --workspace --release --locked --features concerto/fault-injection"
cargo test --workspace --release --locked --features concerto/fault-injection "$@"
# That build made the release concerto binary for services/concerto's CLI tests (the dependencies
# built with the tests' features); the scripts below use it instead of building it again with
# `-p concerto`'s features, which would rebuild burn and gemm. With extra cargo arguments it may not
# have been rebuilt, so then each script builds its own.
if [ "$#" -eq 0 ]; then
    export CONCERTO_BIN="${CARGO_TARGET_DIR:-$PWD/target}/release/concerto"
fi
echo "== the Python bench host (tests/python.sh)"
tests/python.sh
if [ "${CONCERTO_SKIP_COMPOSE:-0}" != 1 ]; then
    echo "== compose farm smoke test (tests/compose.sh)"
    tests/compose.sh
    echo "== swarm stack test (tests/swarm.sh)"
    tests/swarm.sh
else
    echo "== CONCERTO_SKIP_COMPOSE=1: tests/compose.sh and tests/swarm.sh NOT run"
fi
