#!/usr/bin/env bash
# Build the farm's two images from what is on this machine (there is no image registry to pull from):
#
#   concerto:latest             the release binary, FROM scratch
#   concerto-prometheus:latest  Debian's /usr/bin/prometheus (apt-get install prometheus), FROM scratch
#
# Each image is a staged root tree: the binary plus exactly the shared libraries `ldd` lists, copied to
# the paths ldd gives (glibc >= 2.34 has the files and dns NSS modules inside libc.so.6, so hostname
# resolution of compose service names works without libnss_*.so). See docs/deploy.md for why this and
# not a musl static build.
#
# Usage: deploy/build-images.sh            (CONCERTO_IMAGE / PROMETHEUS_IMAGE override the tags;
#                                          CONCERTO_BIN stages a binary already built)
set -euo pipefail
cd "$(dirname "$0")/.."

# The same target directory as the README's first command (cargo run --release -p concerto), so a
# newcomer builds once; CI sets CARGO_TARGET_DIR to its cache.
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$PWD/target}"
CONCERTO_IMAGE="${CONCERTO_IMAGE:-concerto:latest}"
PROMETHEUS_IMAGE="${PROMETHEUS_IMAGE:-concerto-prometheus:latest}"
PROMETHEUS_BIN="${PROMETHEUS_BIN:-/usr/bin/prometheus}"
STAGE="$CARGO_TARGET_DIR/docker-stage"

die() { echo "build-images.sh: $*" >&2; exit 1; }
command -v docker >/dev/null || die "docker not found"
command -v ldd >/dev/null || die "ldd not found (Debian package libc-bin)"
[ -x "$PROMETHEUS_BIN" ] || die "$PROMETHEUS_BIN not found: apt-get install prometheus"

# Copy binary $1 to $2/rootfs$3, and every shared library ldd lists for it to the same path under
# $2/rootfs. A static binary has none.
stage() {
    local bin=$1 dir=$2 dest=$3 lib
    mkdir -p "$dir/rootfs$(dirname "$dest")" "$dir/data"
    cp "$bin" "$dir/rootfs$dest"
    if ldd "$bin" >/dev/null 2>&1; then
        # "libc.so.6 => /lib/x86_64-linux-gnu/libc.so.6 (0x...)" and "/lib64/ld-linux-x86-64.so.2 (0x...)";
        # linux-vdso.so.1 is the kernel's and has no file.
        for lib in $(ldd "$bin" | awk '$2 == "=>" && $3 ~ /^\// {print $3} $1 ~ /^\// {print $1}'); do
            mkdir -p "$dir/rootfs$(dirname "$lib")"
            cp -L "$lib" "$dir/rootfs$lib"
        done
    fi
    # glibc's lookup order for hostnames without an nsswitch.conf is dns then files; make it files
    # (the /etc/hosts Docker writes) then dns (Docker's resolver for service names).
    mkdir -p "$dir/rootfs/etc"
    printf 'hosts: files dns\n' > "$dir/rootfs/etc/nsswitch.conf"
    echo "staged $dest:"
    (cd "$dir/rootfs" && find . -type f | sed 's|^\.|  |' | sort)
}

# CONCERTO_BIN stages that binary instead of building one (tests/run.sh passes the one its cargo test
# just built, which saves a second release build of the dependencies with other features).
if [ -n "${CONCERTO_BIN:-}" ]; then
    [ -x "$CONCERTO_BIN" ] || die "CONCERTO_BIN=$CONCERTO_BIN is not an executable"
    BIN="$CONCERTO_BIN"
else
    echo "== cargo build --release -p concerto --locked"
    cargo build --release -p concerto --locked
    BIN="$CARGO_TARGET_DIR/release/concerto"
fi
rm -rf "$STAGE"

# concerto: the debug info of the release profile (debug = 1) is for profiling on the host; the image
# keeps the symbols (backtraces) and drops the DWARF.
stage "$BIN" "$STAGE/concerto" /usr/local/bin/concerto
objcopy --strip-debug "$STAGE/concerto/rootfs/usr/local/bin/concerto"
echo "== docker build $CONCERTO_IMAGE"
docker build -q -t "$CONCERTO_IMAGE" -f deploy/concerto.Dockerfile "$STAGE/concerto"

stage "$PROMETHEUS_BIN" "$STAGE/prometheus" /bin/prometheus
mkdir -p "$STAGE/prometheus/rootfs/etc/prometheus"
cp deploy/prometheus/prometheus.yml "$STAGE/prometheus/rootfs/etc/prometheus/prometheus.yml"
echo "== docker build $PROMETHEUS_IMAGE"
docker build -q -t "$PROMETHEUS_IMAGE" -f deploy/prometheus.Dockerfile "$STAGE/prometheus"

docker images --format '{{.Repository}}:{{.Tag}} {{.Size}}' "${CONCERTO_IMAGE%%:*}"
docker images --format '{{.Repository}}:{{.Tag}} {{.Size}}' "${PROMETHEUS_IMAGE%%:*}"
