#!/usr/bin/env bash
# The one command that passes alfe's tests on a fresh machine.
# It makes sure a PostgreSQL server answers on 127.0.0.1:5432 (installing it from
# Debian's packages when missing), that headless Chromium and the Python CCSDS parsers are
# there, then runs every check: format, lints, all tests, and schemathesis against the served
# OpenAPI description (scripts/schemathesis.sh, which installs it into target/ from PyPI).
set -euo pipefail
cd "$(dirname "$0")/.."

ensure_postgres() {
  if ! command -v pg_ctlcluster >/dev/null 2>&1; then
    echo "== installing PostgreSQL"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq && apt-get install -y -qq postgresql >/dev/null
  fi
  if ! pg_isready -q -h 127.0.0.1 -p 5432; then
    echo "== starting PostgreSQL"
    version=$(ls /etc/postgresql | sort -V | tail -n 1)
    pg_ctlcluster --skip-systemctl-redirect "$version" main start || true
    for _ in $(seq 1 30); do pg_isready -q -h 127.0.0.1 -p 5432 && break; sleep 1; done
  fi
  pg_isready -h 127.0.0.1 -p 5432
}

apt_install() {
  export DEBIAN_FRONTEND=noninteractive
  apt-get install -y -qq "$@" >/dev/null || { apt-get update -qq && apt-get install -y -qq "$@" >/dev/null; }
}

# Headless Chromium for the dashboard test; the independent CCSDS parsers (PyPI) for the
# AEM/OEM interoperability test, in a virtualenv under target/ so the system stays untouched.
ensure_test_tools() {
  command -v chromium >/dev/null 2>&1 || { echo "== installing chromium"; apt_install chromium; }
  python3 -m venv --help >/dev/null 2>&1 || apt_install python3-venv
  local venv=target/py-tools
  [[ -x $venv/bin/python ]] || python3 -m venv "$venv"
  "$venv/bin/python" -c 'import oem, ccsds_ndm' 2>/dev/null ||
    "$venv/bin/pip" install -q oem==0.4.5 ccsds-ndm-py==0.0.9
  export ALFE_PYTHON=$PWD/$venv/bin/python
}

ensure_postgres
ensure_test_tools
export ALFE_TEST_POSTGRES_URL="${ALFE_TEST_POSTGRES_URL:-postgres://postgres@127.0.0.1:5432/test}"
# Tests that need a browser or the Python parsers fail, rather than skip, under this command.
export ALFE_REQUIRE_BROWSER=1 ALFE_REQUIRE_CCSDS_CHECK=1

echo "== cargo fmt --check"
cargo fmt --all -- --check
echo "== cargo clippy"
cargo clippy --all-targets --locked -- -D warnings
echo "== cargo test"
cargo test --all-targets --locked
cargo test --doc --locked
echo "== schemathesis against /openapi.json (bad input: no 5xx, every answer as documented)"
# Where cargo put the binary: CARGO_TARGET_DIR or a config may move it out of ./target.
target_dir=$(cargo metadata --format-version 1 --no-deps --locked |
  python3 -c 'import json, sys; print(json.load(sys.stdin)["target_directory"])')
ALFE=$target_dir/debug/alfe scripts/schemathesis.sh
