#!/usr/bin/env bash
# The one command that passes alfe's tests on a fresh machine.
# It makes sure a PostgreSQL server answers on 127.0.0.1:5432 (installing it from
# Debian's packages when missing) with a role and database for the tests, that headless Chromium and the Python CCSDS parsers are
# there, then runs every check: format, lints, all tests, and schemathesis against the served
# OpenAPI description (scripts/schemathesis.sh, which installs it into target/ from PyPI).
set -euo pipefail
cd "$(dirname "$0")/.."

# The PostgreSQL cluster the tests use: Debian's `main` on 5432 unless told otherwise
# (ALFE_PG_CLUSTER / ALFE_PG_PORT, e.g. a second cluster made with pg_createcluster).
PG_CLUSTER=${ALFE_PG_CLUSTER:-main}
PG_PORT=${ALFE_PG_PORT:-5432}
# The role and database the tests log in as. They are made here, as the `postgres` system
# user over the local socket (Debian's default `peer` authentication), with a password, so
# that the tests' TCP logins pass Debian's default `scram-sha-256` rule for 127.0.0.1 as well
# as a `trust` one.
PG_TEST_ROLE=alfe_test
# Not a secret (a test database), but distinct from every name, so the fault test that looks
# for the password in the service's logs cannot mistake the role or database name for it.
PG_TEST_PASSWORD=alfe-test-pw-5b2c

ensure_postgres() {
  if ! command -v pg_ctlcluster >/dev/null 2>&1; then
    echo "== installing PostgreSQL"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq && apt-get install -y -qq postgresql >/dev/null
  fi
  if ! pg_isready -q -h 127.0.0.1 -p "$PG_PORT"; then
    echo "== starting PostgreSQL ($PG_CLUSTER on port $PG_PORT)"
    version=$(ls /etc/postgresql | sort -V | tail -n 1)
    pg_ctlcluster --skip-systemctl-redirect "$version" "$PG_CLUSTER" start || true
    for _ in $(seq 1 30); do pg_isready -q -h 127.0.0.1 -p "$PG_PORT" && break; sleep 1; done
  fi
  pg_isready -h 127.0.0.1 -p "$PG_PORT"
}

# psql as the database superuser, over the socket, as Debian's default authentication allows.
psql_as_postgres() {
  if [[ $(id -un) == postgres ]]; then
    psql -X -q -v ON_ERROR_STOP=1 -p "$PG_PORT" "$@"
  elif [[ $(id -u) == 0 ]]; then
    runuser -u postgres -- psql -X -q -v ON_ERROR_STOP=1 -p "$PG_PORT" "$@"
  else
    sudo -n -u postgres psql -X -q -v ON_ERROR_STOP=1 -p "$PG_PORT" "$@"
  fi
}

ensure_test_database() {
  echo "== PostgreSQL role and database $PG_TEST_ROLE"
  # psql runs from / : the postgres user may not be able to enter this checkout.
  (cd / && psql_as_postgres -d postgres) <<SQL
SELECT format('CREATE ROLE %I LOGIN CREATEDB PASSWORD %L', '$PG_TEST_ROLE', '$PG_TEST_PASSWORD')
WHERE NOT EXISTS (SELECT FROM pg_roles WHERE rolname = '$PG_TEST_ROLE')
\gexec
ALTER ROLE $PG_TEST_ROLE LOGIN CREATEDB PASSWORD '$PG_TEST_PASSWORD';
SELECT format('CREATE DATABASE %I OWNER %I', '$PG_TEST_ROLE', '$PG_TEST_ROLE')
WHERE NOT EXISTS (SELECT FROM pg_database WHERE datname = '$PG_TEST_ROLE')
\gexec
SQL
  export ALFE_TEST_POSTGRES_URL="postgres://$PG_TEST_ROLE:$PG_TEST_PASSWORD@127.0.0.1:$PG_PORT/$PG_TEST_ROLE"
  # Prove the tests' own login works before an hour of tests finds out it does not.
  PGPASSWORD=$PG_TEST_PASSWORD psql -X -q -h 127.0.0.1 -p "$PG_PORT" -U "$PG_TEST_ROLE" \
    -d "$PG_TEST_ROLE" -c 'SELECT 1' >/dev/null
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
# A URL given from outside is used as it is; otherwise the role and database made here.
if [[ -z ${ALFE_TEST_POSTGRES_URL:-} ]]; then ensure_test_database; fi
ensure_test_tools
# Tests that need a browser or the Python parsers fail, rather than skip, under this command.
export ALFE_REQUIRE_BROWSER=1 ALFE_REQUIRE_CCSDS_CHECK=1 ALFE_REQUIRE_FAULT_TOOLS=1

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
