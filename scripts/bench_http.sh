#!/usr/bin/env bash
# HTTP benchmarks of issue 3 (and the load spread of issue 6), rerunnable:
#
#   scripts/bench_http.sh
#
# 1. builds `alfe` and `examples/baseline_server.rs` in release, once;
# 2. simulates HOURS of telemetry (`alfe simulate`) and derives the request bodies;
# 3. for SQLite (a temp file) and then PostgreSQL (a scratch database): starts `alfe serve`
#    with a config generated from the simulated `alfe.toml`, times the ingest of every batch
#    file over HTTP, recalibrates the first simulated day and waits for it, then times batch
#    compensation of 100 000 items (quaternions and u given / only pair and t) and runs wrk
#    against alfe and against the trivial axum baseline (same body, same run) at 1, 16 and
#    64 connections;
# 4. a psql `\copy` of the same star-sensor rows into a scratch table (the ingest baseline);
# 5. raw outputs in target/bench-http/, a summary table on stdout and in summary.md.
#
# Knobs (environment): HOURS (30), DURATION (seconds per wrk run of the spread, 10), CONNECTIONS
# ("1 16 64"), TARGET_ROUNDS (5) × TARGET_SECONDS (6) for the 64-connection target, alternated,
# UPLOAD_CONCURRENCY (4), REPEATS (batch repeats, 5), GCP_COPIES (renamed copies of the simulated
# control-point batches to ingest, 30; 0 leaves control points out, for builds without them), PG_URL (postgres://postgres@127.0.0.1:5432),
# OUT (target/bench-http), SKIP_BUILD (1 reuses the binaries as built), BACKENDS ("sqlite
# postgres"), BATCH_ONLY (1 skips the wrk runs and the \copy baseline: a quick batch check),
# ALFE and BASELINE (other binaries to measure; scripts/bench_ab.sh compares two builds).
#
# Every wrk run and batch timing also records the server's CPU time and the share of the machine
# that other processes used meanwhile ("others' share"): on a shared 2-core machine that share,
# not alfe, is often what moves the wall-clock numbers between runs.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD

HOURS=${HOURS:-30}
DURATION=${DURATION:-10}
CONNECTIONS=${CONNECTIONS:-"1 16 64"}
UPLOAD_CONCURRENCY=${UPLOAD_CONCURRENCY:-4}
REPEATS=${REPEATS:-5}
GCP_COPIES=${GCP_COPIES:-30}
TARGET_ROUNDS=${TARGET_ROUNDS:-5}
TARGET_SECONDS=${TARGET_SECONDS:-6}
PG_URL=${PG_URL:-postgres://postgres@127.0.0.1:5432}
PG_DB=alfe_bench
BACKENDS=${BACKENDS:-"sqlite postgres"}
BATCH_ONLY=${BATCH_ONLY:-0}
OUT=${OUT:-$ROOT/target/bench-http}
TOKEN=bench-admin-token
PY="python3 $ROOT/scripts/bench_http.py"
ALFE=${ALFE:-$ROOT/target/release/alfe}
BASELINE=${BASELINE:-$ROOT/target/release/examples/baseline_server}
SERVER_PIDS=()

log() { printf '== %s\n' "$*" >&2; }

need() { command -v "$1" >/dev/null || { echo "missing $1 ($2)" >&2; exit 1; }; }
# wrk comes from Debian's packages; a fresh machine has none, so install it as the test
# command installs its tools.
if ! command -v wrk >/dev/null && command -v apt-get >/dev/null; then
  log "installing wrk"
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq wrk >/dev/null ||
    { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq wrk >/dev/null; } || true
fi
need wrk "apt-get install -y wrk"
need psql "PostgreSQL client"
need python3 "Python 3"
need curl "curl"

stop_server() {
  local pid=$1
  if kill -0 "$pid" 2>/dev/null; then
    kill -TERM "$pid" 2>/dev/null || true
    for _ in $(seq 1 100); do kill -0 "$pid" 2>/dev/null || return 0; sleep 0.1; done
    kill -KILL "$pid" 2>/dev/null || true
  fi
}

cleanup() {
  for pid in "${SERVER_PIDS[@]}"; do stop_server "$pid"; done
  psql "$PG_URL/postgres" -qAt -c "DROP DATABASE IF EXISTS $PG_DB" >/dev/null 2>&1 || true
}
trap cleanup EXIT

free_port() {
  python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'
}

if [[ "${SKIP_BUILD:-0}" != 1 ]]; then
  log "cargo build --release --bin alfe --example baseline_server"
  cargo build --release --bin alfe --example baseline_server
fi

rm -rf "$OUT"
mkdir -p "$OUT/sim" "$OUT/bodies"

{
  echo "date: $(date -u +%FT%TZ)"
  echo "cores: $(nproc)"
  grep -m1 'model name' /proc/cpuinfo || true
  echo "memory: $(free -g | awk '/Mem:/ {print $2 " GiB"}')"
  echo "load average at start: $(cut -d' ' -f1-3 /proc/loadavg)"
  echo "wrk: $(wrk -v 2>&1 | head -n1)"
  echo "postgres: $(psql "$PG_URL/postgres" -qAt -c 'show server_version')"
  echo "--- top at start"
  top -b -n 1 | head -n 15
} >"$OUT/machine.txt"

log "simulating $HOURS h"
"$ALFE" simulate --start 2022-01-01T00:00:00Z --hours "$HOURS" --out "$OUT/sim" >"$OUT/simulate.txt"
cat "$OUT/simulate.txt" >&2
log "deriving request bodies"
$PY bodies "$OUT/sim" "$OUT/bodies" >"$OUT/bodies.json"
rm -rf "$OUT/gcp"
if ((GCP_COPIES > 0)); then
  log "control-point batches: $GCP_COPIES renamed copies of the simulated ones ($($PY gcp-copies "$OUT/sim" "$OUT/gcp" "$GCP_COPIES") files)"
fi

cat >"$OUT/post.lua" <<'LUA'
-- POST the file named by WRK_BODY; print one JSON line of results at the end.
local f = assert(io.open(os.getenv("WRK_BODY"), "rb"))
wrk.method = "POST"
wrk.body = f:read("*a")
f:close()
wrk.headers["Content-Type"] = "application/json"

function done(summary, latency, requests)
  local e = summary.errors
  io.write(string.format(
    '{"requests":%d,"duration_s":%.3f,"rps":%.1f,"p50_ms":%.3f,"p90_ms":%.3f,"p99_ms":%.3f,' ..
    '"max_ms":%.3f,"mean_ms":%.3f,"errors":{"connect":%d,"read":%d,"write":%d,"status":%d,"timeout":%d}}\n',
    summary.requests, summary.duration / 1e6, summary.requests / (summary.duration / 1e6),
    latency:percentile(50) / 1e3, latency:percentile(90) / 1e3, latency:percentile(99) / 1e3,
    latency.max / 1e3, latency.mean / 1e3,
    e.connect, e.read, e.write, e.status, e.timeout))
end
LUA
mkdir -p "$OUT/wrk"

# wrk_run NAME URL BODY CONNECTIONS SECONDS SERVER_PID: one wrk thread (on 2 cores a second one
# takes more from the server than it adds); results and CPU accounting in $OUT/wrk/NAME.json
wrk_run() {
  $PY wrk-run "$1" "$2" "$3" "$4" "$5" "$6" "$OUT/post.lua" "$OUT/wrk"
}

# load_sweep BACKEND ALFE_URL ALFE_PID: every body × connection count, alfe then the baseline
load_sweep() {
  local backend=$1 alfe_url=$2 alfe_pid=$3
  for body in single_full single_bare batch1k_full batch1k_bare; do
    local file=$OUT/bodies/$body.json
    # warm-up, not recorded
    WRK_BODY=$file wrk -t1 -c4 -d2s -s "$OUT/post.lua" "$alfe_url" >/dev/null 2>&1
    WRK_BODY=$file wrk -t1 -c4 -d2s -s "$OUT/post.lua" "$BASE_URL" >/dev/null 2>&1
    for c in $CONNECTIONS; do
      log "$backend wrk $body c=$c"
      wrk_run "$backend-$body-c$c-alfe" "$alfe_url" "$file" "$c" "$DURATION" "$alfe_pid"
      wrk_run "$backend-$body-c$c-baseline" "$BASE_URL" "$file" "$c" "$DURATION" "$BASE_PID"
    done
  done
}

# target_rounds BACKEND ALFE_URL ALFE_PID: issue 3's single-compensation target, alfe and the
# baseline alternated TARGET_ROUNDS times (other processes on the machine come and go; the
# medians of alternated rounds are what the verdict uses)
target_rounds() {
  local backend=$1 alfe_url=$2 alfe_pid=$3 file=$OUT/bodies/single_full.json
  for r in $(seq 1 "$TARGET_ROUNDS"); do
    log "$backend target 3, round $r of $TARGET_ROUNDS"
    wrk_run "$backend-target-r$r-alfe" "$alfe_url" "$file" 64 "$TARGET_SECONDS" "$alfe_pid"
    wrk_run "$backend-target-r$r-baseline" "$BASE_URL" "$file" 64 "$TARGET_SECONDS" "$BASE_PID"
  done
}

# The baseline server, for the whole run.
BASE_PORT=$(free_port)
"$BASELINE" "127.0.0.1:$BASE_PORT" >"$OUT/baseline_server.log" 2>&1 &
BASE_PID=$!
SERVER_PIDS+=($BASE_PID)
BASE_URL=http://127.0.0.1:$BASE_PORT/v1/attitude/compensate
for _ in $(seq 1 100); do
  curl -sf -o /dev/null -XPOST -H 'content-type: application/json' --data-binary @"$OUT/bodies/single_full.json" "$BASE_URL" && break
  sleep 0.1
done

run_backend() {
  local backend=$1 url=$2
  local dir=$OUT/$backend port
  mkdir -p "$dir"
  port=$(free_port)
  sed -e "s#^listen = .*#listen = \"127.0.0.1:$port\"#" \
      -e "s#^url = .*#url = \"$url\"#" \
      -e "s#^admin_token = .*#admin_token = \"$TOKEN\"#" \
      "$OUT/sim/alfe.toml" >"$dir/alfe.toml"
  log "$backend: alfe serve on 127.0.0.1:$port"
  # The job's "calibration computed" line (info) says how many star samples it read.
  RUST_LOG=warn,alfe::service::calibration=info NO_COLOR=1 "$ALFE" serve --config "$dir/alfe.toml" \
    >"$dir/serve.log" 2>&1 &
  local pid=$!
  SERVER_PIDS+=($pid)
  local base=http://127.0.0.1:$port
  $PY wait "$base/healthz"

  log "$backend: ingest (orbit, then star sensors; $UPLOAD_CONCURRENCY batches in flight)"
  SERVER_PID=$pid $PY upload "$base" "$UPLOAD_CONCURRENCY" "$OUT"/sim/orbit-*.json >"$dir/ingest_orbit.json"
  top -b -d 1 -n 8 >"$dir/top_ingest.txt" &
  local top_pid=$!
  SERVER_PID=$pid $PY upload "$base" "$UPLOAD_CONCURRENCY" "$OUT"/sim/star-sensors-*.json >"$dir/ingest_star.json"
  wait "$top_pid" 2>/dev/null || true
  cat "$dir/ingest_star.json" >&2
  if ((GCP_COPIES > 0)); then
    log "$backend: ingest of control points"
    SERVER_PID=$pid $PY upload "$base" "$UPLOAD_CONCURRENCY" "$OUT"/gcp/control-points-*.json >"$dir/ingest_gcp.json"
    cat "$dir/ingest_gcp.json" >&2
  fi

  log "$backend: recalibration of 2022-01-01"
  $PY recalibrate "$base" "$TOKEN" 2022-01-01T00:00:00Z 2022-01-01T23:59:59.75Z "$dir/serve.log" \
    >"$dir/recalibration.json"
  # The catalog picks the new versions up within catalog_refresh_s.
  for _ in $(seq 1 100); do
    code=$(curl -s -o /dev/null -w '%{http_code}' -XPOST -H 'content-type: application/json' \
      --data-binary @"$OUT/bodies/single_full.json" "$base/v1/attitude/compensate")
    [[ $code == 200 ]] && break
    sleep 0.2
  done
  [[ $code == 200 ]] || { echo "compensation answers $code after the recalibration" >&2; exit 1; }

  log "$backend: batch compensation, 100 000 items"
  $PY time-post "$base/v1/attitude/compensate" "$OUT/bodies/batch_full.json" "$REPEATS" "$pid" >"$dir/batch_full.json"
  $PY time-post "$base/v1/attitude/compensate" "$OUT/bodies/batch_bare.json" "$REPEATS" "$pid" >"$dir/batch_bare.json"
  $PY time-post "$BASE_URL" "$OUT/bodies/batch_full.json" "$REPEATS" "$BASE_PID" >"$dir/batch_full_baseline.json"
  $PY time-post "$BASE_URL" "$OUT/bodies/batch_bare.json" "$REPEATS" "$BASE_PID" >"$dir/batch_bare_baseline.json"
  $PY curl-post "$base/v1/attitude/compensate" "$OUT/bodies/batch_full.json" 5 >"$dir/batch_full_curl.json"
  $PY curl-post "$base/v1/attitude/compensate" "$OUT/bodies/batch_bare.json" 5 >"$dir/batch_bare_curl.json"
  cat "$dir/batch_full.json" "$dir/batch_bare.json" "$dir/batch_full_curl.json" "$dir/batch_bare_curl.json" >&2

  log "$backend: geolocation, 100 000 points"
  $PY time-post "$base/v1/geolocate" "$OUT/bodies/geolocate_100k.json" "$REPEATS" "$pid" >"$dir/geolocate.json"
  $PY time-post "$BASE_URL" "$OUT/bodies/geolocate_100k.json" "$REPEATS" "$BASE_PID" >"$dir/geolocate_baseline.json"
  cat "$dir/geolocate.json" >&2

  if [[ $BATCH_ONLY != 1 ]]; then
    target_rounds "$backend" "$base/v1/attitude/compensate" "$pid"
    load_sweep "$backend" "$base/v1/attitude/compensate" "$pid"
  fi
  stop_server "$pid"
}

if [[ " $BACKENDS " == *" sqlite "* ]]; then
  SQLITE_FILE=$OUT/sqlite/alfe.db
  mkdir -p "$OUT/sqlite"
  run_backend sqlite "sqlite://$SQLITE_FILE?mode=rwc"
  du -b "$SQLITE_FILE"* >"$OUT/sqlite/db_size.txt" 2>/dev/null || true
fi

if [[ " $BACKENDS " != *" postgres "* ]]; then
  exit 0
fi
psql "$PG_URL/postgres" -qAt -c "DROP DATABASE IF EXISTS $PG_DB" -c "CREATE DATABASE $PG_DB" >/dev/null
run_backend postgres "$PG_URL/$PG_DB"
[[ $BATCH_ONLY == 1 ]] && exit 0

log "postgres: \\copy of the same star-sensor rows (ingest baseline)"
psql "$PG_URL/$PG_DB" -qAt -c "CREATE TABLE copy_baseline (LIKE star_samples INCLUDING ALL)" >/dev/null
started=$(date +%s.%N)
psql "$PG_URL/$PG_DB" -qAt -c "\\copy copy_baseline (t, qw, qx, qy, qz, batch, sensor, valid) FROM '$OUT/bodies/star_rows.csv' WITH (FORMAT csv)" >/dev/null
ended=$(date +%s.%N)
rows=$(psql "$PG_URL/$PG_DB" -qAt -c "SELECT count(*) FROM copy_baseline")
python3 - "$started" "$ended" "$rows" >"$OUT/postgres/copy_baseline.json" <<'PY'
import json, sys
s, e, rows = float(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3])
print(json.dumps({"rows": rows, "seconds": round(e - s, 4), "rows_per_s": round(rows / (e - s))}))
PY
cat "$OUT/postgres/copy_baseline.json" >&2
psql "$PG_URL/$PG_DB" -qAt -c "SELECT pg_size_pretty(pg_database_size('$PG_DB'))" >"$OUT/postgres/db_size.txt"

echo "load average at end: $(cut -d' ' -f1-3 /proc/loadavg)" >>"$OUT/machine.txt"
$PY summary "$OUT" | tee "$OUT/summary.md"
