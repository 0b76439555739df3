#!/usr/bin/env bash
# Builds the release binary alfe ships, into DIR (default target/dist). The container's
# builder stage RUNs exactly this script, so a local run gives the same binary.
#
#   scripts/build_release.sh [DIR]
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:-target/dist}"

# --locked: the versions in Cargo.lock, as CI tests them.
cargo build --release --locked --bin alfe
# Where cargo put it: CARGO_TARGET_DIR moves it out of ./target (plain shell: the container's
# builder has no Python for `cargo metadata`'s JSON).
mkdir -p "$out"
install -m 0755 "${CARGO_TARGET_DIR:-target}/release/alfe" "$out/alfe"
# The binary must start on its own: no TLS library or other shared object beyond libc.
"$out/alfe" --version
