#!/usr/bin/env bash
# Build the Dockerfile as it is, start the image and use it, with Debian's podman:
#
#   scripts/container_test.sh
#
# This machine reaches Debian's and crates.io's package servers but no container registry,
# so the two images the Dockerfile starts FROM are made here first (once, cached):
#   - debian:bookworm-slim: `debootstrap --variant=minbase bookworm` (Debian's own packages);
#   - rust:1-bookworm: the same root file system plus gcc and libc6-dev from Debian and this
#     machine's Rust toolchain (`rustc --print sysroot`), as the official image lays it out
#     (CARGO_HOME=/usr/local/cargo, cargo and rustc on PATH), trusting the certificate
#     authorities this machine trusts (it reaches crates.io through them).
# Everything after that is the real thing: `podman build` of the unchanged Dockerfile (its
# builder stage runs scripts/build_release.sh, fetching crates from crates.io; Docker image
# format, as OCI has no HEALTHCHECK), then
# `podman run` of the image with a volume, and these checks from outside the container:
#   1. /healthz and /readyz answer 200 through the port the container listens on;
#   2. the image's HEALTHCHECK (`alfe healthcheck`) passes (`podman healthcheck run`);
#   3. the service runs as uid 10001, not root;
#   4. a star-sensor batch is stored (accepted = its size) and, after the container is
#      removed and a new one started on the same volume, its re-send is a replay: the SQLite
#      file lives in the volume, not in the container.
#
# Knobs (environment): OUT (target/container), IMAGE (localhost/alfe:test), PORT (a free one).
# podman.log in OUT keeps podman's own complaints (no systemd here for health-check timers).
# The container runtime is runc: this sandbox's cgroups (v1, hybrid) are not ones crun takes,
# and it forbids setrlimit, so the default ulimits are dropped (containers.conf in OUT).
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
OUT=${OUT:-$ROOT/target/container}
IMAGE=${IMAGE:-localhost/alfe:test}
TOKEN=container-admin-token
NAME=alfe-container-test-$$
mkdir -p "$OUT"
OUT=$(cd "$OUT" && pwd)

log() { printf '== %s\n' "$*" >&2; }

apt_install() {
  export DEBIAN_FRONTEND=noninteractive
  apt-get install -y -qq "$@" >/dev/null || { apt-get update -qq && apt-get install -y -qq "$@" >/dev/null; }
}
for tool in podman runc debootstrap; do
  command -v "$tool" >/dev/null 2>&1 || { log "installing $tool"; apt_install "$tool"; }
done

cat >"$OUT/containers.conf" <<'CONF'
[containers]
default_ulimits = []
[engine]
runtime = "runc"
CONF
export CONTAINERS_CONF=$OUT/containers.conf
log "$(podman --version), runtime $(runc --version | head -n 1)"

# --- the base images ------------------------------------------------------------------
ROOTFS=$OUT/rootfs-bookworm
# Both images start from this root file system; podman may hold one image and not the other
# while the directory is gone (a clean checkout has no target/), so either rebuilds it.
ensure_rootfs() {
  [[ -x $ROOTFS/bin/bash ]] && return 0
  log "debootstrap bookworm (minbase) into $ROOTFS"
  rm -rf "$ROOTFS"
  debootstrap --variant=minbase bookworm "$ROOTFS" http://deb.debian.org/debian >"$OUT/debootstrap.log"
  chroot "$ROOTFS" apt-get clean
}
if ! podman image exists docker.io/library/debian:bookworm-slim; then
  ensure_rootfs
  log "importing debian:bookworm-slim"
  tar -C "$ROOTFS" -c . | podman import --change 'CMD ["bash"]' - docker.io/library/debian:bookworm-slim >/dev/null
fi

if ! podman image exists docker.io/library/rust:1-bookworm; then
  RUSTFS=$OUT/rootfs-rust
  ensure_rootfs
  log "making rust:1-bookworm: gcc from Debian and $(rustc --version)"
  rm -rf "$RUSTFS"
  cp -a "$ROOTFS" "$RUSTFS"
  cp /etc/resolv.conf "$RUSTFS/etc/resolv.conf"
  chroot "$RUSTFS" apt-get update -qq
  chroot "$RUSTFS" env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
    gcc libc6-dev ca-certificates >/dev/null
  # The builder fetches crates: it trusts the certificate authorities this machine trusts
  # (here an egress proxy's, besides Debian's).
  cp /usr/local/share/ca-certificates/*.crt "$RUSTFS/usr/local/share/ca-certificates/" 2>/dev/null || true
  chroot "$RUSTFS" update-ca-certificates >/dev/null
  chroot "$RUSTFS" apt-get clean
  mkdir -p "$RUSTFS/usr/local/rust" "$RUSTFS/usr/local/cargo"
  cp -a "$(rustc --print sysroot)/." "$RUSTFS/usr/local/rust/"
  tar -C "$RUSTFS" -c . | podman import \
    --change 'ENV PATH=/usr/local/cargo/bin:/usr/local/rust/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
    --change 'ENV CARGO_HOME=/usr/local/cargo' \
    - docker.io/library/rust:1-bookworm >/dev/null
  rm -rf "$RUSTFS"
fi

# --- build the image from the Dockerfile as it is ---------------------------------------
log "podman build -t $IMAGE . (the builder stage compiles alfe in release)"
start_s=$(date +%s)
podman build --format docker --network=host --pull=never -t "$IMAGE" . >"$OUT/build.log" 2>&1 ||
  { tail -n 40 "$OUT/build.log" >&2; exit 1; }
log "built in $(( $(date +%s) - start_s )) s; $(podman image inspect "$IMAGE" --format '{{.Size}}' | awk '{printf "%.1f MB", $1/1e6}')"

# --- run it -----------------------------------------------------------------------------
PORT=${PORT:-$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')}
BASE=http://127.0.0.1:$PORT
VOLUME=$OUT/data
rm -rf "$VOLUME" && mkdir -p "$VOLUME" && chown 10001:10001 "$VOLUME"

cleanup() { podman rm -f "$NAME" >/dev/null 2>&1 || true; }
trap cleanup EXIT

run_container() {
  # Host networking: this sandbox has no container network; ALFE_LISTEN picks the port.
  podman run -d --name "$NAME" --network=host \
    -e ALFE_LISTEN=127.0.0.1:$PORT -e ALFE_ADMIN_TOKEN=$TOKEN \
    -v "$VOLUME:/data" "$IMAGE" >/dev/null 2>>"$OUT/podman.log"
  for _ in $(seq 1 100); do
    curl -sf -o /dev/null "$BASE/healthz" && return 0
    sleep 0.2
  done
  podman logs "$NAME" >&2
  echo "the container did not answer /healthz within 20 s" >&2
  exit 1
}

fail() { echo "FAILED: $*" >&2; podman logs "$NAME" 2>&1 | tail -n 20 >&2; exit 1; }

log "podman run $IMAGE on $BASE"
run_container
[[ $(curl -s -o /dev/null -w '%{http_code}' "$BASE/readyz") == 200 ]] || fail "/readyz"
log "1. /healthz and /readyz: 200"
podman healthcheck run "$NAME" 2>>"$OUT/podman.log" || fail "the image's HEALTHCHECK"
log "2. HEALTHCHECK (alfe healthcheck): healthy"
uid=$(podman top "$NAME" huser | tail -n 1 | tr -d ' ')
[[ $uid == 10001 ]] || fail "the service runs as uid $uid, not 10001"
log "3. the service runs as uid $uid"

BATCH='{"batch_id": "container-1", "samples": ['
for k in $(seq 0 39); do
  BATCH+="{\"sensor\": \"ss1\", \"t\": \"2022-01-01T00:00:$(printf '%02d' $((k / 4))).$(printf '%02d' $(((k % 4) * 25)))Z\", \"q_j2000_from_sensor\": {\"w\": 1.0, \"x\": 0.0, \"y\": 0.0, \"z\": 0.0}, \"valid\": true}"
  [[ $k == 39 ]] || BATCH+=', '
done
BATCH+=']}'
post() {
  curl -s -H "authorization: Bearer $TOKEN" -H 'content-type: application/json' \
    --data-binary "$BATCH" "$BASE/v1/telemetry/star-sensors"
}
answer=$(post)
[[ $answer == '{"batch_id":"container-1","accepted":40,"duplicates":0,"replayed":false}' ]] ||
  fail "first ingest answered $answer"
podman rm -f "$NAME" >/dev/null
run_container
answer=$(post)
[[ $answer == '{"batch_id":"container-1","accepted":0,"duplicates":0,"replayed":true}' ]] ||
  fail "ingest after a new container answered $answer"
log "4. 40 samples stored; a new container on the same volume replays the batch: $answer"
log "container test passed"
