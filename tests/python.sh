#!/usr/bin/env bash
# The Python bench host against the real thing (docs/bench-host.md): makes its own venv, installs
# clients/python (its gRPC stubs are generated from proto/ at install time) with onnxruntime and
# onnx, and runs clients/python/tests with the release concerto binary: ONNX export vs `policy act`
# for both actor kinds, the Python ObservationBuilder vs `simulate --trace`, and the example bench
# host against a live learner with a token, across a kill -9 of the learner, beside a Rust worker;
# and scripts/tests (the robustness table's arithmetic and its bars verdict).
set -euo pipefail
cd "$(dirname "$0")/.."

target="${CARGO_TARGET_DIR:-$PWD/target}"
# tests/run.sh passes the binary its `cargo test --workspace --release` just built; alone, build it.
if [ -z "${CONCERTO_BIN:-}" ]; then
    cargo build --release --locked -p concerto
    export CONCERTO_BIN="$target/release/concerto"
fi
[ -x "$CONCERTO_BIN" ] || { echo "python.sh: CONCERTO_BIN=$CONCERTO_BIN is not an executable" >&2; exit 1; }

venv="${CONCERTO_PYENV:-$target/python-venv}"
if [ ! -x "$venv/bin/python" ]; then
    python3 -m venv "$venv"
fi
"$venv/bin/python" -m pip install -q --upgrade pip
# Reinstalled every run (not editable): the stubs must come from this checkout's proto/.
"$venv/bin/python" -m pip install -q --force-reinstall --no-deps ./clients/python
"$venv/bin/python" -m pip install -q "./clients/python[test]"
"$venv/bin/python" -m pytest -q clients/python/tests scripts/tests "$@"
