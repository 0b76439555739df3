#!/usr/bin/env bash
# Every figure of README.md, BENCHMARKS.md and RELIABILITY.md, from one run at one commit:
#
#   scripts/figures.sh
#
# In order, each step's raw output under OUT (target/figures), and RUN.md there saying
# what ran, when, at which commit, on what machine, and how long each step took:
#   1. accuracy.txt     `cargo test --test it -- core_acceptance geolocation_http absolute_http
#                        --nocapture --test-threads 1` (the accuracy tables: each measured value
#                        is printed beside its threshold; accuracy does not depend on the
#                        profile); absolute-levers.txt, the absolute fit's lever table
#                        (`cargo test --lib levers -- --ignored`);
#   2. criterion-*.txt  `cargo bench` of benches/core.rs, model.rs, geolocation.rs, frames.rs,
#                        absolute.rs (each figure beside its in-run baseline), and core.rs's
#                        calibration group again under `taskset -c 0` (one core);
#   3. bench-http/      scripts/bench_http.sh (ingest, batch compensation by curl and by the
#                        project's client, wrk at 1/16/64 connections against a trivial axum
#                        handler, geolocation; both backends);
#   4. scale-run/       scripts/scale_run.py (DAYS days into PostgreSQL over HTTP);
#      ingest-run/      scripts/ingest_run.py (one sequential client's ingest beside psql's
#                        `\copy`, and single compensations idle and under ingest; both backends);
#   5. faults.txt       `cargo test --test faults -- --nocapture` (RELIABILITY 1–5; the test
#                        profile's alfe binary, as the test command runs it);
#   6. lifecycle.txt    `cargo test --test it -- job_start lifecycle_http evidence_gates
#                        --nocapture --test-threads 1` (job start latency and the gates'
#                        measured values, the glitch and the 56-day gap);
#   7. schemathesis-*/  scripts/schemathesis.sh on each backend;
#   8. readme-speed.md  scripts/readme_speed.py: README's speed table from the outputs above
#                        (`scripts/readme_speed.py target/figures README.md` puts it there).
# Steps can be left out with SKIP="scale faults …" (names: accuracy criterion http scale
# ingest faults lifecycle schemathesis readme); a left-out step is named in RUN.md, so no table can claim it.
# Nothing else of ours should run meanwhile: the machine has 2 cores.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
OUT=${OUT:-$ROOT/target/figures}
SKIP=" ${SKIP:-} "
mkdir -p "$OUT"
OUT=$(cd "$OUT" && pwd)
RUN=$OUT/RUN.md

log() { printf '== %s\n' "$*" >&2; }
skipped() { [[ $SKIP == *" $1 "* ]]; }

commit=$(git rev-parse HEAD)
dirty=$(git status --porcelain --untracked-files=no | wc -l)
{
  echo "# scripts/figures.sh run"
  echo
  echo "- commit: \`$commit\`$([[ $dirty == 0 ]] || echo " (with $dirty files changed, not committed)")"
  echo "- started: $(date -u +%Y-%m-%dT%H:%M:%SZ)"
  echo "- machine: $(nproc) cores, $(awk '/MemTotal/ {printf "%.0f GiB", $2/1048576}' /proc/meminfo), $(uname -sr)"
  echo "- rustc: $(rustc --version); PostgreSQL: $(psql --version | awk '{print $3}')"
  echo
  echo "| step | seconds | output |"
  echo "|---|---|---|"
} >"$RUN"

step() {
  local name=$1 output=$2
  shift 2
  if skipped "$name"; then
    echo "| $name | skipped | — |" >>"$RUN"
    return
  fi
  log "$name → $output"
  local start=$SECONDS
  # A failed step is recorded and the run goes on, so one missing tool does not cost the
  # steps after it; the script still exits non-zero at the end.
  if "$@"; then
    echo "| $name | $((SECONDS - start)) | \`$output\` |" >>"$RUN"
  else
    echo "| $name | FAILED after $((SECONDS - start)) | \`$output\` |" >>"$RUN"
    FAILED="$FAILED $name"
  fi
}
FAILED=

export ALFE_TEST_POSTGRES_URL=${ALFE_TEST_POSTGRES_URL:-postgres://postgres@127.0.0.1:5432/test}

accuracy() {
  cargo test --locked --test it -- core_acceptance geolocation_http absolute_http \
    --nocapture --test-threads 1 >"$OUT/accuracy.txt" 2>&1 ||
    { tail -n 40 "$OUT/accuracy.txt" >&2; return 1; }
  # docs/absolute.md's table of the absolute fit's levers against a plain polynomial.
  cargo test --locked --lib -- absolute::tests::levers --ignored --nocapture \
    >"$OUT/absolute-levers.txt" 2>&1 ||
    { tail -n 40 "$OUT/absolute-levers.txt" >&2; return 1; }
}

criterion() {
  cargo bench --locked --bench core -- --warm-up-time 2 --measurement-time 8 \
    >"$OUT/criterion-core.txt" 2>&1
  # The same on one core: with its affinity set to one CPU the core's parallel pieces run
  # one after the other (domain::parallel), as issue 15's one-core target asks.
  taskset -c 0 cargo bench --locked --bench core -- --warm-up-time 2 --measurement-time 8 \
    --save-baseline one-core 'calibration/' >"$OUT/criterion-core-one-core.txt" 2>&1
  cargo bench --locked --bench model -- --warm-up-time 1 --measurement-time 3 \
    >"$OUT/criterion-model.txt" 2>&1
  cargo bench --locked --bench geolocation -- --warm-up-time 1 --measurement-time 5 \
    >"$OUT/criterion-geolocation.txt" 2>&1
  cargo bench --locked --bench frames -- --warm-up-time 1 --measurement-time 3 \
    >"$OUT/criterion-frames.txt" 2>&1
  cargo bench --locked --bench absolute -- --warm-up-time 1 \
    >"$OUT/criterion-absolute.txt" 2>&1
}

http() {
  OUT=$OUT/bench-http scripts/bench_http.sh >"$OUT/bench-http.txt" 2>&1 ||
    { tail -n 40 "$OUT/bench-http.txt" >&2; return 1; }
}

scale() {
  OUT=$OUT/scale-run SKIP_BUILD=1 python3 scripts/scale_run.py >"$OUT/scale-run.txt" 2>&1 ||
    { tail -n 40 "$OUT/scale-run.txt" >&2; return 1; }
}

ingest() {
  OUT=$OUT/ingest-run SKIP_BUILD=1 python3 scripts/ingest_run.py >"$OUT/ingest-run.txt" 2>&1 ||
    { tail -n 40 "$OUT/ingest-run.txt" >&2; return 1; }
}

faults() {
  cargo test --locked --test faults -- --nocapture >"$OUT/faults.txt" 2>&1 ||
    { tail -n 40 "$OUT/faults.txt" >&2; return 1; }
}

lifecycle() {
  cargo test --locked --test it -- job_start lifecycle_http evidence_gates --nocapture --test-threads 1 \
    >"$OUT/lifecycle.txt" 2>&1 ||
    { tail -n 40 "$OUT/lifecycle.txt" >&2; return 1; }
}

schemathesis() {
  local backend
  for backend in sqlite postgres; do
    BACKEND=$backend OUT=$OUT/schemathesis-$backend ALFE=$ROOT/target/release/alfe \
      scripts/schemathesis.sh >"$OUT/schemathesis-$backend.txt" 2>&1 ||
      { tail -n 40 "$OUT/schemathesis-$backend.txt" >&2; return 1; }
  done
}

readme() {
  python3 scripts/readme_speed.py "$OUT" >"$OUT/readme-speed.md"
}

log "release build"
cargo build --release --locked --bin alfe --example baseline_server
step accuracy accuracy.txt accuracy
step criterion "criterion-*.txt" criterion
step http bench-http/summary.md http
step scale scale-run/summary.md scale
step ingest ingest-run/summary.md ingest
step faults faults.txt faults
step lifecycle lifecycle.txt lifecycle
step schemathesis "schemathesis-*.txt" schemathesis
step readme readme-speed.md readme
echo >>"$RUN"
echo "- finished: $(date -u +%Y-%m-%dT%H:%M:%SZ)" >>"$RUN"
log "done: $RUN"
cat "$RUN"
if [[ -n $FAILED ]]; then
  log "failed steps:$FAILED"
  exit 1
fi
