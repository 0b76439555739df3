#!/usr/bin/env bash
# Two builds of alfe side by side over HTTP, in one run: did a change slow anything down?
#
#   BASE_REV=82e0a9d scripts/bench_ab.sh
#
# 1. builds BASE_REV (a git worktree under target/bench-ab/, its own target directory) and this
#    checkout, both in release (SKIP_BUILD=1 reuses what is built);
# 2. runs scripts/bench_http.sh with BATCH_ONLY=1 for each build, alternating base and new ROUNDS
#    times: ingest over HTTP, one day's recalibration through the job API (POST to `succeeded`),
#    100 000-item batch compensations (given / interpolated) and 100 000-point geolocation, on
#    SQLite and PostgreSQL;
# 3. prints a table of the medians over rounds per build and the ratio new / base (> 1 is slower
#    for times, faster for rates), also in target/bench-ab/summary.md.
#
# Knobs: BASE_REV (required), ROUNDS (2), HOURS (26), REPEATS (5), BACKENDS ("sqlite postgres").
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
: "${BASE_REV:?set BASE_REV to the commit to compare against}"
ROUNDS=${ROUNDS:-2}
AB=$ROOT/target/bench-ab
BASE_SRC=$AB/base-src
BASE_TARGET=$AB/base-target
export HOURS=${HOURS:-26} REPEATS=${REPEATS:-5} BACKENDS=${BACKENDS:-"sqlite postgres"}

log() { printf '== %s\n' "$*" >&2; }

if [[ "${SKIP_BUILD:-0}" != 1 ]]; then
  if [[ ! -d $BASE_SRC ]]; then
    git worktree add --detach "$BASE_SRC" "$BASE_REV"
  else
    git -C "$BASE_SRC" checkout -q --detach "$BASE_REV"
  fi
  log "building $BASE_REV"
  (cd "$BASE_SRC" && CARGO_TARGET_DIR=$BASE_TARGET cargo build --release --locked --bin alfe --example baseline_server)
  log "building this checkout ($(git rev-parse --short HEAD))"
  cargo build --release --locked --bin alfe --example baseline_server
fi

for round in $(seq 1 "$ROUNDS"); do
  for side in base new; do
    if [[ $side == base ]]; then bin=$BASE_TARGET/release; else bin=$ROOT/target/release; fi
    log "round $round of $ROUNDS: $side"
    ALFE=$bin/alfe BASELINE=$bin/examples/baseline_server OUT=$AB/$side-r$round \
      BATCH_ONLY=1 SKIP_BUILD=1 scripts/bench_http.sh >/dev/null
  done
done

python3 - "$AB" "$ROUNDS" "$BASE_REV" "$(git rev-parse --short HEAD)" <<'PY' | tee "$AB/summary.md"
import json, os, statistics, sys

ab, rounds, base_rev, new_rev = sys.argv[1], int(sys.argv[2]), sys.argv[3], sys.argv[4]
backends = os.environ.get("BACKENDS", "sqlite postgres").split()

def value(side, backend, file, key):
    runs = []
    for r in range(1, rounds + 1):
        with open(os.path.join(ab, f"{side}-r{r}", backend, file)) as fh:
            runs.append(json.load(fh)[key])
    return statistics.median(runs), runs

rows = [
    ("ingest, star samples/s", "ingest_star.json", "samples_per_s", "rate"),
    ("recalibration of one day, POST to succeeded, s", "recalibration.json", "wall_s", "time"),
    ("batch, 100 000 items with quaternions and u, median s", "batch_full.json", "median_s", "time"),
    ("batch, 100 000 items pair + t, median s", "batch_bare.json", "median_s", "time"),
    ("geolocation, 100 000 points, median s", "geolocate.json", "median_s", "time"),
]
print(f"Base {base_rev} against new {new_rev}: medians of {rounds} alternated rounds "
      f"(each round's value in brackets).")
print()
print("| backend | quantity | base | new | new / base |")
print("|---|---|---|---|---|")
for backend in backends:
    for label, file, key, kind in rows:
        b, b_runs = value("base", backend, file, key)
        n, n_runs = value("new", backend, file, key)
        fmt = (lambda v: f"{v:,.0f}") if kind == "rate" else (lambda v: f"{v:.3f}")
        runs = lambda xs: ", ".join(fmt(x) for x in xs)
        print(f"| {backend} | {label} | {fmt(b)} ({runs(b_runs)}) | {fmt(n)} ({runs(n_runs)}) | {n / b:.2f} |")
PY
