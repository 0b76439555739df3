#!/usr/bin/env python3
"""Issue 30's ingest and load run, on SQLite and PostgreSQL, in one run:

  scripts/ingest_run.py                 # ~6 minutes after a release build

For each backend, a fresh store behind a release `alfe serve`:
  1. `alfe simulate` writes days 1-3 (10 000-sample batch files; not timed);
  2. day 1's orbit goes in first, then its star-sensor files through ONE SEQUENTIAL CLIENT,
     `alfe ingest --concurrency 1`, timed from the command's start to its end (its own start-up
     included), and again through `curl`, one batch after the other, for day 2's first hour of
     files into the same store (curl's time_total summed);
  3. day 1 is recalibrated (POST to `succeeded`, with the job's load phase: the window read);
  4. IDLE: wrk sends single compensations from stored telemetry (`pair` and `t` only, REQUESTS
     random times in day 1, cycled) at 8 and then 32 connections, DURATION s each;
  5. UNDER LOAD, at 8 connections: wrk again while day 2 (the rest of it) is ingested by the
     sequential CLI and day 1 is recalibrated again; at 32 connections the same with day 3 and
     a recalibration of day 2. wrk runs for the idle ingest's duration (rounded down), so the
     load lasts its whole run.
On PostgreSQL also psql's `\\copy` of day 1's star rows into a copy of `star_samples` (a
baseline of the same rows, in the same run).

Results: OUT/results.json and OUT/summary.md (BENCHMARKS' ingest table, RELIABILITY's load
table). Environment: BACKENDS ("sqlite postgres"), DURATION (10), REQUESTS (2000), PG_URL
(postgres://postgres@127.0.0.1:5432), OUT (target/ingest-run), SKIP_BUILD (1 reuses
target/release/alfe). Needs: cargo, wrk, curl, psql, python3 (standard library only).
"""

import json
import math
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from datetime import datetime, timedelta, timezone

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import bench_http  # noqa: E402  (upload, recalibrate, CPU accounting)
from scale_run import free_port, log, psql, rfc3339  # noqa: E402  (PG_URL from the same environment)

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BACKENDS = os.environ.get("BACKENDS", "sqlite postgres").split()
DURATION = int(os.environ.get("DURATION", 10))
REQUESTS = int(os.environ.get("REQUESTS", 2000))
PG_URL = os.environ.get("PG_URL", "postgres://postgres@127.0.0.1:5432")
PG_DB = "alfe_ingest_run"
OUT = os.environ.get("OUT", os.path.join(ROOT, "target", "ingest-run"))
ALFE = os.path.join(ROOT, "target", "release", "alfe")
TOKEN = "ingest-run-admin-token"
FIRST_DAY = datetime(2022, 1, 1, tzinfo=timezone.utc)
CURL_FILES = 10  # day 2's first files, sent by curl

LUA = r"""
-- POST the bodies of WRK_BODIES (one JSON per line) in turn; print one JSON line at the end.
local bodies = {}
for line in io.lines(os.getenv("WRK_BODIES")) do bodies[#bodies + 1] = line end
local i = 0
wrk.method = "POST"
wrk.headers["Content-Type"] = "application/json"
request = function()
  i = i % #bodies + 1
  return wrk.format(nil, nil, nil, bodies[i])
end
function done(summary, latency, requests)
  local e = summary.errors
  io.write(string.format(
    '{"requests":%d,"duration_s":%.3f,"rps":%.1f,"p50_ms":%.3f,"p90_ms":%.3f,"p99_ms":%.3f,' ..
    '"max_ms":%.3f,"errors":{"connect":%d,"read":%d,"write":%d,"status":%d,"timeout":%d}}\n',
    summary.requests, summary.duration / 1e6, summary.requests / (summary.duration / 1e6),
    latency:percentile(50) / 1e3, latency:percentile(90) / 1e3, latency:percentile(99) / 1e3,
    latency.max / 1e3, e.connect, e.read, e.write, e.status, e.timeout))
end
"""


def simulate(day):
    out = os.path.join(OUT, "sim", f"day{day}")
    if not os.path.isdir(out):
        first = FIRST_DAY + timedelta(days=day - 1)
        subprocess.run([ALFE, "simulate", "--start", rfc3339(first), "--hours", "24", "--out", out],
                       check=True, capture_output=True)
    files = sorted(os.listdir(out))
    return {
        "dir": out,
        "orbit": [os.path.join(out, f) for f in files if f.startswith("orbit-")],
        "star": [os.path.join(out, f) for f in files if f.startswith("star-sensors-")],
    }


def star_samples_in(files):
    return sum(len(bench_http.load(f)["samples"]) for f in files)


def singles(sim, path, n):
    """`n` single compensations (`pair`, `t`) at random epochs of a day where all three sensors
    report valid and the 1 Hz orbit brackets t, one JSON per line."""
    valid = {}
    for f in sim["star"]:
        for s in bench_http.load(f)["samples"]:
            valid.setdefault(s["t"], []).append(s["valid"])
    orbit = set()
    for f in sim["orbit"]:
        for s in bench_http.load(f)["samples"]:
            orbit.add(int(bench_http.parse_t(s["t"]).timestamp()))
    epochs = sorted(t for t, v in valid.items() if len(v) == 3 and all(v)
                    and all(int(bench_http.parse_t(t).timestamp()) + k in orbit for k in range(-3, 5)))
    rng = random.Random(30)
    with open(path, "w") as fh:
        for k, t in enumerate(rng.sample(epochs, n)):
            fh.write(json.dumps({"pair": ("ss12", "ss13")[k % 2], "t": t}) + "\n")


def start_server(backend, sim):
    port = free_port()
    directory = os.path.join(OUT, backend)
    os.makedirs(directory, exist_ok=True)
    if backend == "sqlite":
        url = f"sqlite://{directory}/alfe.db?mode=rwc"
    else:
        psql("postgres", f"DROP DATABASE IF EXISTS {PG_DB}")
        psql("postgres", f"CREATE DATABASE {PG_DB}")
        url = f"{PG_URL}/{PG_DB}"
    with open(os.path.join(sim["dir"], "alfe.toml")) as fh:
        text = fh.read()
    text = re.sub(r'(?m)^listen = .*$', f'listen = "127.0.0.1:{port}"', text)
    text = re.sub(r'(?m)^url = .*$', f'url = "{url}"', text)
    text = re.sub(r'(?m)^admin_token = .*$', f'admin_token = "{TOKEN}"', text)
    config = os.path.join(directory, "alfe.toml")
    with open(config, "w") as fh:
        fh.write(text)
    serve_log = open(os.path.join(directory, "serve.log"), "w")
    env = dict(os.environ, RUST_LOG="warn,alfe::service::calibration=info", NO_COLOR="1")
    proc = subprocess.Popen([ALFE, "serve", "--config", config], stdout=serve_log, stderr=serve_log, env=env)
    base = f"http://127.0.0.1:{port}"
    bench_http.wait(base + "/healthz")
    return proc, base, directory


def cli_ingest(base, files):
    """`alfe ingest --concurrency 1` of `files`, timed from start to end."""
    started = time.perf_counter()
    out = subprocess.run([ALFE, "ingest", "--url", base, "--token", TOKEN, "--concurrency", "1",
                          "--no-progress", *files], check=True, capture_output=True, text=True)
    seconds = time.perf_counter() - started
    samples = star_samples_in(files)
    return {"files": len(files), "samples": samples, "seconds": round(seconds, 3),
            "samples_per_s": round(samples / seconds), "cli_output": out.stdout.strip()[-300:]}


def curl_ingest(base, files):
    """One `curl --data-binary @FILE` per batch, in sequence; time_total summed."""
    total = 0.0
    for f in files:
        out = subprocess.run(
            ["curl", "-sS", "-o", "/dev/null", "-w", "%{http_code} %{time_total}", "-H",
             "content-type: application/json", "-H", f"authorization: Bearer {TOKEN}",
             "--data-binary", f"@{f}", base + "/v1/telemetry/star-sensors"],
            check=True, capture_output=True, text=True).stdout.split()
        if out[0] != "200":
            sys.exit(f"curl ingest of {f}: HTTP {out[0]}")
        total += float(out[1])
    samples = star_samples_in(files)
    return {"files": len(files), "samples": samples, "seconds": round(total, 3),
            "samples_per_s": round(samples / total)}


def recalibrate(base, directory, day):
    first = FIRST_DAY + timedelta(days=day - 1)
    job = bench_http.recalibrate(base, TOKEN, rfc3339(first),
                                 rfc3339(first + timedelta(days=1) - timedelta(milliseconds=250)),
                                 os.path.join(directory, "serve.log"))
    if job["status"] != "succeeded":
        sys.exit(f"recalibration of day {day}: {job['status']}: {job.get('error')}")
    return {"day": day, "wall_s": job["wall_s"], "phases_s": job["phases_s"],
            "star_samples": job.get("star_samples")}


def wrk(base, bodies, lua, connections, seconds, pid):
    busy, cpu = bench_http.machine_busy_seconds(), bench_http.cpu_seconds(pid)
    started = time.perf_counter()
    proc = subprocess.run(
        ["wrk", "-t1", f"-c{connections}", f"-d{seconds}s", "--timeout", "30s", "--latency", "-s", lua,
         base + "/v1/attitude/compensate"],
        env=dict(os.environ, WRK_BODIES=bodies), capture_output=True, text=True, check=True)
    wall = time.perf_counter() - started
    result = json.loads(next(l for l in proc.stdout.splitlines() if l.startswith('{"requests"')))
    result["connections"] = connections
    result["errors_total"] = sum(result["errors"].values())
    result["server_cpu_s"] = round(bench_http.cpu_seconds(pid) - cpu, 3)
    result["machine_busy_share"] = round((bench_http.machine_busy_seconds() - busy) / (wall * os.cpu_count()), 3)
    return result


def under_load(base, directory, bodies, lua, connections, seconds, pid, ingest_files, recal_day):
    """wrk for `seconds` while `ingest_files` go in through the sequential CLI and `recal_day`
    is recalibrated, all three started together."""
    results = {}

    def ingest():
        results["ingest"] = cli_ingest(base, ingest_files)

    def job():
        results["recalibration"] = recalibrate(base, directory, recal_day)

    threads = [threading.Thread(target=ingest), threading.Thread(target=job)]
    for t in threads:
        t.start()
    results["wrk"] = wrk(base, bodies, lua, connections, seconds, pid)
    for t in threads:
        t.join()
    missing = {"ingest", "recalibration"} - results.keys()
    if missing:
        sys.exit(f"under load at {connections} connections: {', '.join(sorted(missing))} failed "
                 f"(its error is above; the server's log is in {directory})")
    return results


def copy_baseline(sim):
    """psql's `\\copy` of the same star rows into a table like star_samples, rows/s."""
    csv_path = os.path.join(OUT, "star_rows.csv")
    codes = {"ss1": 1, "ss2": 2, "ss3": 3}
    with open(csv_path, "w") as csv:
        for f in sim["star"]:
            for s in bench_http.load(f)["samples"]:
                dt = bench_http.parse_t(s["t"])
                nanos = int(dt.timestamp()) * 1_000_000_000 + dt.microsecond * 1000
                q = s["q_j2000_from_sensor"]
                csv.write(f"{nanos},{q['w']!r},{q['x']!r},{q['y']!r},{q['z']!r},0,"
                          f"{codes[s['sensor']]},{'t' if s['valid'] else 'f'}\n")
    psql(PG_DB, "CREATE TABLE copy_baseline (LIKE star_samples INCLUDING ALL)")
    started = time.perf_counter()
    psql(PG_DB, f"\\copy copy_baseline (t, qw, qx, qy, qz, batch, sensor, valid) FROM '{csv_path}' WITH (FORMAT csv)")
    seconds = time.perf_counter() - started
    rows = int(psql(PG_DB, "SELECT count(*) FROM copy_baseline"))
    return {"rows": rows, "seconds": round(seconds, 3), "rows_per_s": round(rows / seconds)}


def run_backend(backend, days, bodies, lua):
    proc, base, directory = start_server(backend, days[1])
    result = {"backend": backend}
    try:
        bench_http.upload(base, 1, days[1]["orbit"] + days[2]["orbit"] + days[3]["orbit"], proc.pid)
        log(f"{backend}: day 1 through one sequential `alfe ingest`")
        result["sequential_cli"] = cli_ingest(base, days[1]["star"])
        log(f"{backend}: {result['sequential_cli']['samples_per_s']} samples/s")
        result["sequential_curl"] = curl_ingest(base, days[2]["star"][:CURL_FILES])
        log(f"{backend}: curl {result['sequential_curl']['samples_per_s']} samples/s")
        result["recalibration_idle"] = recalibrate(base, directory, 1)
        log(f"{backend}: recalibration {result['recalibration_idle']}")
        result["idle"] = [wrk(base, bodies, lua, c, DURATION, proc.pid) for c in (8, 32)]
        log(f"{backend}: idle {result['idle']}")
        seconds = max(2, math.floor(result["sequential_cli"]["seconds"]))
        result["load_seconds"] = seconds
        result["loaded"] = [
            under_load(base, directory, bodies, lua, 8, seconds, proc.pid, days[2]["star"][CURL_FILES:], 1),
            under_load(base, directory, bodies, lua, 32, seconds, proc.pid, days[3]["star"], 2),
        ]
        log(f"{backend}: loaded {result['loaded']}")
        if backend == "postgres":
            result["copy_baseline"] = copy_baseline(days[1])
            log(f"postgres: \\copy {result['copy_baseline']}")
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=30)
        if backend == "postgres":
            psql("postgres", f"DROP DATABASE IF EXISTS {PG_DB}")
    return result


def render(results):
    lines = [f"Ingest run of {results['date']} at `{results['commit']}`, {results['cores']} cores; "
             f"`scripts/ingest_run.py`.", ""]
    w = lines.append
    w("| backend | client | batches | star samples | seconds | samples/s | ratio to psql `\\copy` |")
    w("|---|---|---|---|---|---|---|")
    copy = next((b["copy_baseline"] for b in results["backends"] if "copy_baseline" in b), None)
    for b in results["backends"]:
        for key, name in (("sequential_cli", "`alfe ingest --concurrency 1`"), ("sequential_curl", "curl, one batch after the other")):
            r = b[key]
            ratio = f"{r['samples_per_s'] / copy['rows_per_s']:.2f}" if copy else "-"
            w(f"| {b['backend']} | {name} | {r['files']} | {r['samples']:,} | {r['seconds']} | {r['samples_per_s']:,} | {ratio} |")
    if copy:
        w(f"| postgres | psql `\\copy` of day 1's rows (baseline) | - | {copy['rows']:,} | {copy['seconds']} | {copy['rows_per_s']:,} | 1 |")
    w("")
    w("| backend | recalibration of day 1, idle: POST → succeeded | its load phase (window read) |")
    w("|---|---|---|")
    for b in results["backends"]:
        r = b["recalibration_idle"]
        w(f"| {b['backend']} | {r['wall_s']} s | {r['phases_s'].get('load')} s ({r['star_samples']:,} samples) |")
    w("")
    w("| backend | connections | state | requests/s | p50 ms | p99 ms | errors | ingest while measured, samples/s | recalibration POST → succeeded |")
    w("|---|---|---|---|---|---|---|---|---|")
    for b in results["backends"]:
        for idle, loaded in zip(b["idle"], b["loaded"]):
            c = idle["connections"]
            w(f"| {b['backend']} | {c} | idle ({DURATION} s) | {idle['rps']:,.0f} | {idle['p50_ms']} | {idle['p99_ms']} | {idle['errors_total']} | - | - |")
            lw, li, lr = loaded["wrk"], loaded["ingest"], loaded["recalibration"]
            w(f"| {b['backend']} | {c} | ingesting day {lr['day'] + 1}, recalibrating day {lr['day']} ({b['load_seconds']} s) | "
              f"{lw['rps']:,.0f} | {lw['p50_ms']} | {lw['p99_ms']} | {lw['errors_total']} | {li['samples_per_s']:,} | {lr['wall_s']} s |")
    return "\n".join(lines) + "\n"


def main():
    for tool in ("wrk", "curl", "psql"):
        if shutil.which(tool) is None:
            sys.exit(f"missing {tool}")
    if os.environ.get("SKIP_BUILD") != "1":
        log("cargo build --release --bin alfe")
        subprocess.run(["cargo", "build", "--release", "--bin", "alfe"], cwd=ROOT, check=True)
    shutil.rmtree(OUT, ignore_errors=True)
    os.makedirs(OUT)
    log("simulating days 1-3")
    days = {d: simulate(d) for d in (1, 2, 3)}
    bodies = os.path.join(OUT, "singles.ndjson")
    singles(days[1], bodies, REQUESTS)
    lua = os.path.join(OUT, "singles.lua")
    with open(lua, "w") as fh:
        fh.write(LUA)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                            text=True).stdout.strip()
    results = {"date": datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"), "commit": commit,
               "cores": os.cpu_count(), "backends": []}
    for backend in BACKENDS:
        results["backends"].append(run_backend(backend, days, bodies, lua))
        with open(os.path.join(OUT, "results.json"), "w") as fh:
            json.dump(results, fh, indent=1)
    summary = render(results)
    with open(os.path.join(OUT, "summary.md"), "w") as fh:
        fh.write(summary)
    print(summary)


if __name__ == "__main__":
    main()
