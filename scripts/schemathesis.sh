#!/usr/bin/env bash
# Bad-input testing of the HTTP API with schemathesis (issue 6), rerunnable:
#
#   scripts/schemathesis.sh                     # SQLite, then PostgreSQL
#   BACKEND=sqlite scripts/schemathesis.sh      # one backend
#
# 1. installs schemathesis and hypothesis (pinned below) from PyPI into target/py-schemathesis
#    (again when the installed versions differ from the pins);
# 2. simulates HOURS of telemetry (`alfe simulate`) and writes a config from its alfe.toml with
#    a free loopback port, an admin token and the database: a temp SQLite file, or, for
#    BACKEND=postgres, a fresh uniquely named database on the server of ALFE_TEST_POSTGRES_URL
#    (default postgres://postgres@127.0.0.1:5432/test), created with psql and dropped at exit;
# 3. starts `alfe serve`, ingests the simulated batches (`alfe ingest`) and recalibrates over
#    them, so read routes and compensation meet real data and a model version; a set-up step
#    that fails (simulation, ingest, a recalibration job that fails or does not finish) fails
#    the run;
# 4. runs `schemathesis run http://127.0.0.1:PORT/openapi.json` (config: scripts/schemathesis.toml)
#    with the admin token on every
#    request and the checks: no 5xx, documented status codes, documented content types, bodies
#    matching the response schemas, and schema-valid requests accepted;
# 5. fails when schemathesis does or when the server logged a panic or a 5xx;
# 6. stops the server on exit. Outputs (config, server log, schemathesis output and reports)
#    in target/schemathesis/BACKEND/.
#
# Knobs (environment): BACKEND (sqlite, postgres or both; default both, each in turn, and the
# run fails if either does), ALFE (binary; default target/debug/alfe, built if missing, else
# target/release/alfe), HOURS (2; 0 skips simulate, ingest and recalibration), MAX_EXAMPLES
# (per operation, 50), WORKERS (2), SEED (42), CHECKS (see below), PHASES
# (examples,coverage,fuzzing), OUT (target/schemathesis), EXTRA (more schemathesis arguments),
# ALFE_TEST_POSTGRES_URL.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD

HOURS=${HOURS:-2}
MAX_EXAMPLES=${MAX_EXAMPLES:-50}
WORKERS=${WORKERS:-2}
SEED=${SEED:-42}
CHECKS=${CHECKS:-not_a_server_error,status_code_conformance,content_type_conformance,response_schema_conformance,positive_data_acceptance}
PHASES=${PHASES:-examples,coverage,fuzzing}
OUT=${OUT:-$ROOT/target/schemathesis}
BACKEND=${BACKEND:-both}
SCHEMATHESIS_VERSION=4.32.5
HYPOTHESIS_VERSION=${HYPOTHESIS_VERSION:-6.130.12}
VENV=$ROOT/target/py-schemathesis
ST=$VENV/bin/schemathesis
TOKEN=schemathesis-admin-token

log() { printf '== %s\n' "$*" >&2; }

if [[ -z "${ALFE:-}" ]]; then
  if [[ -x $ROOT/target/debug/alfe ]]; then
    ALFE=$ROOT/target/debug/alfe
  elif [[ -x $ROOT/target/release/alfe ]]; then
    ALFE=$ROOT/target/release/alfe
  else
    log "cargo build --bin alfe"
    cargo build --bin alfe
    ALFE=$ROOT/target/debug/alfe
  fi
fi

installed() {
  "$VENV/bin/python" -c 'import importlib.metadata as m; print(m.version("schemathesis"), m.version("hypothesis"))' 2>/dev/null
}
if [[ "$(installed)" != "$SCHEMATHESIS_VERSION $HYPOTHESIS_VERSION" ]]; then
  log "installing schemathesis $SCHEMATHESIS_VERSION, hypothesis $HYPOTHESIS_VERSION into $VENV"
  [[ -x $VENV/bin/pip ]] || python3 -m venv "$VENV"
  "$VENV/bin/pip" install -q "schemathesis==$SCHEMATHESIS_VERSION" "hypothesis==$HYPOTHESIS_VERSION"
fi
log "$("$ST" --version), hypothesis $HYPOTHESIS_VERSION"

case $BACKEND in
  both)
    rc=0
    rm -rf "$OUT"
    for backend in sqlite postgres; do
      BACKEND=$backend OUT=$OUT/$backend ALFE=$ALFE "$ROOT/scripts/schemathesis.sh" ||
        { rc=$?; log "schemathesis on $backend failed ($rc)"; }
    done
    exit "$rc"
    ;;
  sqlite | postgres) ;;
  *) log "BACKEND must be sqlite, postgres or both, not $BACKEND"; exit 2 ;;
esac
log "backend: $BACKEND"

rm -rf "$OUT"
mkdir -p "$OUT/sim"

SERVER_PID=
PG_DB=
cleanup() {
  if [[ -n $SERVER_PID ]] && kill -0 "$SERVER_PID" 2>/dev/null; then
    kill -TERM "$SERVER_PID" 2>/dev/null || true
    for _ in $(seq 1 100); do kill -0 "$SERVER_PID" 2>/dev/null || break; sleep 0.1; done
    kill -KILL "$SERVER_PID" 2>/dev/null || true
  fi
  if [[ -n $PG_DB ]]; then
    psql -q -X -v ON_ERROR_STOP=1 "$PG_URL" -c "DROP DATABASE IF EXISTS $PG_DB WITH (FORCE)" >/dev/null ||
      log "could not drop database $PG_DB"
  fi
}
# A set-up step failed: say which, show its output, stop.
setup_failed() {
  log "set-up failed: $1"
  [[ -n ${2:-} && -f $2 ]] && tail -n 20 "$2" >&2
  exit 1
}
trap cleanup EXIT

PORT=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
BASE=http://127.0.0.1:$PORT

if [[ $BACKEND == postgres ]]; then
  PG_URL=${ALFE_TEST_POSTGRES_URL:-postgres://postgres@127.0.0.1:5432/test}
  name=alfe_st_$$_$(date +%s%N)
  psql -q -X -v ON_ERROR_STOP=1 "$PG_URL" -c "CREATE DATABASE $name" >"$OUT/createdb.txt" 2>&1 ||
    setup_failed "creating database $name on $PG_URL" "$OUT/createdb.txt"
  PG_DB=$name
  DATABASE_URL=$(python3 -c 'import sys, urllib.parse as u; p = u.urlsplit(sys.argv[1]); print(u.urlunsplit(p._replace(path="/" + sys.argv[2])))' "$PG_URL" "$PG_DB")
  log "database $DATABASE_URL"
else
  DATABASE_URL="sqlite://$OUT/alfe.db?mode=rwc"
fi

if [[ $HOURS != 0 ]]; then
  log "simulating $HOURS h"
  "$ALFE" simulate --start 2022-01-01T00:00:00Z --hours "$HOURS" --out "$OUT/sim" >"$OUT/simulate.txt" 2>&1 ||
    setup_failed "alfe simulate" "$OUT/simulate.txt"
  SOURCE=$OUT/sim/alfe.toml
else
  SOURCE=$ROOT/config/gf5b.toml
fi
sed -e "s#^listen = .*#listen = \"127.0.0.1:$PORT\"#" \
    -e "s#^url = .*#url = \"$DATABASE_URL\"#" \
    -e "s#^admin_token = .*#admin_token = \"$TOKEN\"#" \
    "$SOURCE" >"$OUT/alfe.toml"

log "alfe serve on $BASE ($ALFE)"
RUST_LOG=warn "$ALFE" serve --config "$OUT/alfe.toml" >"$OUT/serve.log" 2>&1 &
SERVER_PID=$!
for k in $(seq 1 200); do
  curl -sf -o /dev/null "$BASE/healthz" && break
  kill -0 "$SERVER_PID" 2>/dev/null || setup_failed "alfe serve exited" "$OUT/serve.log"
  [[ $k != 200 ]] || setup_failed "alfe serve did not answer /healthz within 20 s" "$OUT/serve.log"
  sleep 0.1
done

if [[ $HOURS != 0 ]]; then
  log "ingesting the simulated batches"
  "$ALFE" ingest "$OUT/sim" --url "$BASE" >"$OUT/ingest.txt" 2>&1 ||
    setup_failed "alfe ingest" "$OUT/ingest.txt"
  # A model version, so compensation and the read routes answer 200 and not only 409.
  END=$(python3 -c "import datetime as d; print((d.datetime(2022,1,1)+d.timedelta(hours=$HOURS)-d.timedelta(seconds=0.25)).strftime('%Y-%m-%dT%H:%M:%S.%fZ'))")
  log "recalibrating 2022-01-01T00:00:00Z .. $END"
  curl -sS -f -H "authorization: Bearer $TOKEN" -H 'content-type: application/json' \
    -d "{\"start\": \"2022-01-01T00:00:00Z\", \"end\": \"$END\"}" "$BASE/v1/admin/recalibrations" \
    >"$OUT/recalibration.json" 2>&1 || setup_failed "POST /v1/admin/recalibrations" "$OUT/recalibration.json"
  JOB=$(python3 -c 'import json,sys; print(json.load(sys.stdin)["job_id"])' <"$OUT/recalibration.json") ||
    setup_failed "no job_id in the recalibration answer" "$OUT/recalibration.json"
  STATUS=queued
  for _ in $(seq 1 300); do
    curl -sS -f -H "authorization: Bearer $TOKEN" "$BASE/v1/admin/recalibrations/$JOB" \
      >"$OUT/job.json" 2>&1 || setup_failed "GET /v1/admin/recalibrations/$JOB" "$OUT/job.json"
    STATUS=$(python3 -c 'import json,sys; print(json.load(sys.stdin)["status"])' <"$OUT/job.json") ||
      setup_failed "no status in the job" "$OUT/job.json"
    [[ $STATUS == succeeded || $STATUS == failed ]] && break
    sleep 0.5
  done
  log "recalibration job $JOB: $STATUS"
  case $STATUS in
    succeeded) ;;
    failed) setup_failed "recalibration job $JOB failed" "$OUT/job.json" ;;
    *) setup_failed "recalibration job $JOB still $STATUS after 150 s" "$OUT/job.json" ;;
  esac
  sleep 1
fi
curl -sf "$BASE/openapi.json" >"$OUT/openapi.json" || setup_failed "GET /openapi.json" "$OUT/serve.log"

log "schemathesis run $BASE/openapi.json"
set +e
"$ST" --config-file "$ROOT/scripts/schemathesis.toml" run "$BASE/openapi.json" \
  --checks "$CHECKS" \
  --phases "$PHASES" \
  --max-examples "$MAX_EXAMPLES" \
  --workers "$WORKERS" \
  --seed "$SEED" \
  --header "Authorization: Bearer $TOKEN" \
  --request-timeout 30 \
  --report junit,ndjson --report-dir "$OUT/report" \
  ${EXTRA:-} 2>&1 | tee "$OUT/schemathesis.txt"
rc=${PIPESTATUS[0]}
set -e
if grep -qE 'panicked|request failed' "$OUT/serve.log"; then
  log "server log has errors (see $OUT/serve.log):"
  grep -E 'panicked|request failed' "$OUT/serve.log" | head -n 20 >&2
  [[ $rc != 0 ]] || rc=1
fi
log "schemathesis ($BACKEND) exit code $rc; output in $OUT"
exit "$rc"
