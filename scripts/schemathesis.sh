#!/usr/bin/env bash
# Bad-input testing of the HTTP API with schemathesis (issue 6), rerunnable:
#
#   scripts/schemathesis.sh
#
# 1. installs schemathesis 4.32.5 from PyPI into target/py-schemathesis (once);
# 2. simulates HOURS of telemetry (`alfe simulate`) and writes a config from its alfe.toml with
#    a temp SQLite file, a free loopback port and an admin token;
# 3. starts `alfe serve`, ingests the simulated batches (`alfe ingest`) and recalibrates over
#    them, so read routes and compensation meet real data and a model version;
# 4. runs `schemathesis run http://127.0.0.1:PORT/openapi.json` with the admin token on every
#    request and the checks: no 5xx, documented status codes, documented content types, and
#    bodies matching the response schemas;
# 5. fails when schemathesis does or when the server logged a panic or a 5xx;
# 6. stops the server on exit. Outputs (config, server log, schemathesis output and reports)
#    in target/schemathesis/.
#
# Knobs (environment): ALFE (binary; default target/debug/alfe, built if missing, else
# target/release/alfe), HOURS (2; 0 skips simulate, ingest and recalibration), MAX_EXAMPLES (per operation, 50),
# WORKERS (2), SEED (42), CHECKS (see below), PHASES (examples,coverage,fuzzing),
# OUT (target/schemathesis), EXTRA (more schemathesis arguments).
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD

HOURS=${HOURS:-2}
MAX_EXAMPLES=${MAX_EXAMPLES:-50}
WORKERS=${WORKERS:-2}
SEED=${SEED:-42}
CHECKS=${CHECKS:-not_a_server_error,status_code_conformance,content_type_conformance,response_schema_conformance}
PHASES=${PHASES:-examples,coverage,fuzzing}
OUT=${OUT:-$ROOT/target/schemathesis}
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

if [[ ! -x $ST ]]; then
  log "installing schemathesis into $VENV"
  python3 -m venv "$VENV"
  "$VENV/bin/pip" install -q schemathesis==4.32.5
fi
log "$("$ST" --version)"

rm -rf "$OUT"
mkdir -p "$OUT/sim"

SERVER_PID=
cleanup() {
  if [[ -n $SERVER_PID ]] && kill -0 "$SERVER_PID" 2>/dev/null; then
    kill -TERM "$SERVER_PID" 2>/dev/null || true
    for _ in $(seq 1 100); do kill -0 "$SERVER_PID" 2>/dev/null || return 0; sleep 0.1; done
    kill -KILL "$SERVER_PID" 2>/dev/null || true
  fi
}
trap cleanup EXIT

PORT=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
BASE=http://127.0.0.1:$PORT

if [[ $HOURS != 0 ]]; then
  log "simulating $HOURS h"
  "$ALFE" simulate --start 2022-01-01T00:00:00Z --hours "$HOURS" --out "$OUT/sim" >"$OUT/simulate.txt"
  SOURCE=$OUT/sim/alfe.toml
else
  SOURCE=$ROOT/config/gf5b.toml
fi
sed -e "s#^listen = .*#listen = \"127.0.0.1:$PORT\"#" \
    -e "s#^url = .*#url = \"sqlite://$OUT/alfe.db?mode=rwc\"#" \
    -e "s#^admin_token = .*#admin_token = \"$TOKEN\"#" \
    "$SOURCE" >"$OUT/alfe.toml"

log "alfe serve on $BASE ($ALFE)"
RUST_LOG=warn "$ALFE" serve --config "$OUT/alfe.toml" >"$OUT/serve.log" 2>&1 &
SERVER_PID=$!
for _ in $(seq 1 200); do
  curl -sf -o /dev/null "$BASE/healthz" && break
  kill -0 "$SERVER_PID" 2>/dev/null || { cat "$OUT/serve.log" >&2; exit 1; }
  sleep 0.1
done

if [[ $HOURS != 0 ]]; then
  log "ingesting the simulated batches"
  "$ALFE" ingest "$OUT/sim" --url "$BASE" >"$OUT/ingest.txt" 2>&1
  # A model version, so compensation and the read routes answer 200 and not only 409.
  END=$(python3 -c "import datetime as d; print((d.datetime(2022,1,1)+d.timedelta(hours=$HOURS)-d.timedelta(seconds=0.25)).strftime('%Y-%m-%dT%H:%M:%S.%fZ'))")
  log "recalibrating 2022-01-01T00:00:00Z .. $END"
  JOB=$(curl -sf -H "authorization: Bearer $TOKEN" -H 'content-type: application/json' \
    -d "{\"start\": \"2022-01-01T00:00:00Z\", \"end\": \"$END\"}" "$BASE/v1/admin/recalibrations" |
    python3 -c 'import json,sys; print(json.load(sys.stdin)["job_id"])')
  STATUS=queued
  for _ in $(seq 1 300); do
    STATUS=$(curl -sf -H "authorization: Bearer $TOKEN" "$BASE/v1/admin/recalibrations/$JOB" |
      python3 -c 'import json,sys; print(json.load(sys.stdin)["status"])')
    [[ $STATUS == succeeded || $STATUS == failed ]] && break
    sleep 0.5
  done
  log "recalibration job $JOB: $STATUS"
  sleep 1
fi
curl -sf "$BASE/openapi.json" >"$OUT/openapi.json"

log "schemathesis run $BASE/openapi.json"
set +e
"$ST" run "$BASE/openapi.json" \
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
log "schemathesis exit code $rc; output in $OUT"
exit "$rc"
