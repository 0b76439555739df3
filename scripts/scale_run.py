#!/usr/bin/env python3
"""Issue 6's scale run: DAYS days of 4 Hz GF-5B-like telemetry into PostgreSQL over HTTP.

  scripts/scale_run.py                  # 30 days, 31.1 M star-sensor samples

For each simulated day, in time order:
  1. `alfe simulate` writes the day's batch files (10 000 samples each; not timed as ingest);
  2. they are POSTed to a running `alfe serve` on PostgreSQL, orbit first, UPLOAD_CONCURRENCY
     batches in flight, and timed;
  3. the database's size is read (pg_database_size, and star_samples with its index);
  4. the day is recalibrated through the admin API (POST /v1/admin/recalibrations, polled
     every 50 ms), timed end to end, with the job's own load / fit split from the service log.
After CHECKPOINTS days are stored, compensation latency is measured on one keep-alive
connection: REQUESTS single compensations (pair and t only, so each reads stored telemetry and
orbit) at random times in the newest day and at random times over all stored days, and
SCENES batches of 10 000 items covering a 10-minute scene, also in the newest day and anywhere.

Results: OUT/results.json (everything), OUT/summary.md (the tables of RELIABILITY.md), the
service log in OUT/serve.log. The scratch database is dropped at the end.

Environment: DAYS (30), CHECKPOINTS ("1 7 30"), REQUESTS (2000), SCENES (10),
UPLOAD_CONCURRENCY (4), PG_URL (postgres://postgres@127.0.0.1:5432), OUT (target/scale-run),
SKIP_BUILD (1 reuses target/release/alfe), KEEP_DB (1 keeps the database alfe_scale).
Needs: cargo, psql, python3 (standard library only).
"""

import json
import os
import random
import re
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import time
from datetime import datetime, timedelta, timezone

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import bench_http  # noqa: E402  (the upload, recalibration and CPU-accounting helpers)

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DAYS = int(os.environ.get("DAYS", 30))
CHECKPOINTS = sorted({int(d) for d in os.environ.get("CHECKPOINTS", "1 7 30").split() if int(d) <= DAYS})
REQUESTS = int(os.environ.get("REQUESTS", 2000))
SCENES = int(os.environ.get("SCENES", 10))
SCENE_ITEMS = 10_000
SCENE_S = 600.0
UPLOAD_CONCURRENCY = int(os.environ.get("UPLOAD_CONCURRENCY", 4))
PG_URL = os.environ.get("PG_URL", "postgres://postgres@127.0.0.1:5432")
PG_DB = "alfe_scale"
OUT = os.environ.get("OUT", os.path.join(ROOT, "target", "scale-run"))
ALFE = os.path.join(ROOT, "target", "release", "alfe")
TOKEN = "scale-admin-token"
FIRST_DAY = datetime(2022, 1, 1, tzinfo=timezone.utc)
PAIRS = ("ss12", "ss13", "ss23")


def log(message):
    sys.stderr.write(f"== {message}\n")
    sys.stderr.flush()


def rfc3339(dt):
    return dt.strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3] + "Z"


def psql(database, sql):
    out = subprocess.run(["psql", f"{PG_URL}/{database}", "-qAt", "-F", " ", "-c", sql],
                         check=True, capture_output=True, text=True).stdout
    return out.strip()


def rss_mib(pid):
    with open(f"/proc/{pid}/status") as fh:
        kib = next(int(line.split()[1]) for line in fh if line.startswith("VmRSS:"))
    return round(kib / 1024, 1)


def percentiles(seconds):
    s = sorted(seconds)
    pick = lambda q: s[min(len(s) - 1, int(q * len(s)))] * 1e3  # noqa: E731
    return {"n": len(s), "p50_ms": round(pick(0.50), 3), "p90_ms": round(pick(0.90), 3),
            "p99_ms": round(pick(0.99), 3), "max_ms": round(s[-1] * 1e3, 3),
            "mean_ms": round(statistics.fmean(s) * 1e3, 3)}


def random_time(rng, first_day, days):
    """A time in [first_day, first_day + days), away from the span's very ends."""
    span_s = days * 86400.0 - 120.0
    return FIRST_DAY + timedelta(days=first_day, seconds=60.0 + rng.uniform(0.0, span_s))


def single_latencies(url, rng, first_day, days):
    conn, _ = bench_http.connection(url)
    times, statuses = [], {}
    for k in range(REQUESTS + 50):
        body = json.dumps({"pair": PAIRS[k % 3], "t": rfc3339(random_time(rng, first_day, days))})
        started = time.perf_counter()
        status, data = bench_http.post(conn, "/v1/attitude/compensate", body)
        elapsed = time.perf_counter() - started
        if k < 50:  # warm-up
            continue
        statuses[status] = statuses.get(status, 0) + 1
        if status == 200:
            times.append(elapsed)
        elif status != 422:
            sys.exit(f"single compensation: HTTP {status}: {data[:300]!r}")
    conn.close()
    result = percentiles(times)
    result["statuses"] = {str(k): v for k, v in sorted(statuses.items())}
    return result


def scene_latencies(url, rng, first_day, days):
    """Batches of SCENE_ITEMS pair + t items, 60 ms apart over one 10-minute scene each."""
    conn, _ = bench_http.connection(url)
    times, refused = [], 0
    for k in range(SCENES + 1):
        start = random_time(rng, first_day, days)
        if start + timedelta(seconds=SCENE_S) > FIRST_DAY + timedelta(days=first_day + days):
            start -= timedelta(seconds=SCENE_S)
        items = [{"pair": PAIRS[i % 2], "t": rfc3339(start + timedelta(seconds=i * SCENE_S / SCENE_ITEMS))}
                 for i in range(SCENE_ITEMS)]
        body = json.dumps({"items": items})
        started = time.perf_counter()
        status, data = bench_http.post(conn, "/v1/attitude/compensate", body)
        elapsed = time.perf_counter() - started
        if status == 422:
            # A scene over a stretch with no valid samples of a pair: counted, not timed.
            refused += 1
            continue
        if status != 200:
            sys.exit(f"scene compensation: HTTP {status}: {data[:300]!r}")
        if k:
            times.append(elapsed)
    conn.close()
    result = percentiles(times)
    result["items_per_s_median"] = round(SCENE_ITEMS / (result["p50_ms"] / 1e3))
    result["scenes_refused"] = refused
    return result


def job_split(serve_log, job_id):
    """load_s and fit_s of a job from the service's "calibration computed" line."""
    pattern = re.compile(rf"calibration computed job={re.escape(job_id)} .*?load_s=([0-9.e-]+) fit_s=([0-9.e-]+)")
    with open(serve_log, errors="replace") as fh:
        for line in fh:
            m = pattern.search(re.sub(r"\x1b\[[0-9;]*m", "", line))
            if m:
                return float(m.group(1)), float(m.group(2))
    return None, None


def start_server(sim_dir):
    port = free_port()
    config = os.path.join(OUT, "alfe.toml")
    with open(os.path.join(sim_dir, "alfe.toml")) as fh:
        text = fh.read()
    text = re.sub(r'(?m)^listen = .*$', f'listen = "127.0.0.1:{port}"', text)
    text = re.sub(r'(?m)^url = .*$', f'url = "{PG_URL}/{PG_DB}"', text)
    text = re.sub(r'(?m)^admin_token = .*$', f'admin_token = "{TOKEN}"', text)
    with open(config, "w") as fh:
        fh.write(text)
    serve_log = open(os.path.join(OUT, "serve.log"), "w")
    env = dict(os.environ, RUST_LOG="warn,alfe::jobs=info", NO_COLOR="1")
    proc = subprocess.Popen([ALFE, "serve", "--config", config], stdout=serve_log, stderr=serve_log, env=env)
    url = f"http://127.0.0.1:{port}"
    bench_http.wait(url + "/healthz")
    return proc, url


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for_models(url, day):
    """The catalog picks a new version up within catalog_refresh_s; wait for it at `day`."""
    conn, _ = bench_http.connection(url)
    t = rfc3339(FIRST_DAY + timedelta(days=day, hours=12))
    for _ in range(200):
        status, data = bench_http.post(conn, "/v1/attitude/compensate", json.dumps({"pair": "ss12", "t": t}))
        if status == 200 and json.loads(data)["model_version"]:
            return
        time.sleep(0.1)
    sys.exit(f"no model serves day {day}: HTTP {status}: {data[:300]!r}")


def checkpoint(url, pid, days):
    rng = random.Random(days)
    log(f"day {days}: compensation latency")
    busy, cpu = bench_http.machine_busy_seconds(), bench_http.cpu_seconds(pid)
    wall = time.perf_counter()
    result = {
        "days_stored": days,
        "single_newest_day": single_latencies(url, rng, days - 1, 1),
        "single_any_day": single_latencies(url, rng, 0, days),
        "scene_newest_day": scene_latencies(url, rng, days - 1, 1),
        "scene_any_day": scene_latencies(url, rng, 0, days),
        "server_rss_mib": rss_mib(pid),
    }
    result.update(bench_http.accounting(time.perf_counter() - wall, bench_http.machine_busy_seconds() - busy,
                                        bench_http.cpu_seconds(pid) - cpu, 0.0))
    log(json.dumps(result))
    return result


def main():
    if shutil.which("psql") is None:
        sys.exit("missing psql (the PostgreSQL client)")
    if os.environ.get("SKIP_BUILD") != "1":
        log("cargo build --release --bin alfe")
        subprocess.run(["cargo", "build", "--release", "--bin", "alfe"], cwd=ROOT, check=True)
    shutil.rmtree(OUT, ignore_errors=True)
    sim_dir = os.path.join(OUT, "day")
    os.makedirs(OUT)
    psql("postgres", f"DROP DATABASE IF EXISTS {PG_DB}")
    psql("postgres", f"CREATE DATABASE {PG_DB}")
    results = {
        "date": datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "machine": {"cores": os.cpu_count(), "postgres": psql("postgres", "show server_version"),
                    "load_average_at_start": open("/proc/loadavg").read().split()[:3]},
        "days": [], "checkpoints": [],
    }
    proc = url = None
    try:
        for day in range(DAYS):
            first = FIRST_DAY + timedelta(days=day)
            shutil.rmtree(sim_dir, ignore_errors=True)
            started = time.perf_counter()
            subprocess.run([ALFE, "simulate", "--start", rfc3339(first), "--hours", "24", "--out", sim_dir],
                           check=True, capture_output=True)
            simulate_s = time.perf_counter() - started
            if proc is None:
                proc, url = start_server(sim_dir)
            files = sorted(os.listdir(sim_dir))
            orbit = [os.path.join(sim_dir, f) for f in files if f.startswith("orbit-")]
            star = [os.path.join(sim_dir, f) for f in files if f.startswith("star-sensors-")]
            ingest_orbit = bench_http.upload(url, UPLOAD_CONCURRENCY, orbit, proc.pid)
            ingest_star = bench_http.upload(url, UPLOAD_CONCURRENCY, star, proc.pid)
            if ingest_orbit["failed"] or ingest_star["failed"] or ingest_star["replayed"]:
                sys.exit(f"day {day + 1}: ingest failed: {ingest_star}")
            # star_samples is partitioned by time: its size is its partitions' (with indexes).
            db_bytes, star_bytes, orbit_bytes, partitions, samples = psql(PG_DB, (
                "SELECT pg_database_size(current_database()), "
                "(SELECT sum(pg_total_relation_size(relid)) FROM pg_partition_tree('star_samples')), "
                "pg_total_relation_size('orbit_samples'), "
                "(SELECT count(*) FROM pg_partition_tree('star_samples') WHERE isleaf), "
                "(SELECT count(*) FROM star_samples)")).split()
            job = bench_http.recalibrate(url, TOKEN, rfc3339(first),
                                         rfc3339(first + timedelta(days=1) - timedelta(milliseconds=250)))
            if job["status"] != "succeeded":
                sys.exit(f"day {day + 1}: recalibration {job['status']}: {job.get('error')}")
            load_s, fit_s = job_split(os.path.join(OUT, "serve.log"), job["job_id"])
            record = {
                "day": day + 1,
                "simulate_s": round(simulate_s, 2),
                "star_samples_ingested": ingest_star["accepted"],
                "ingest_s": round(ingest_orbit["seconds"] + ingest_star["seconds"], 3),
                "star_samples_per_s": ingest_star["samples_per_s"],
                "ingest_others_share": ingest_star["others_share_of_machine"],
                "star_samples_stored": int(samples),
                "database_bytes": int(db_bytes),
                "star_samples_bytes": int(star_bytes),
                "star_partitions": int(partitions),
                "orbit_samples_bytes": int(orbit_bytes),
                "recalibration_s": job["wall_s"],
                "recalibration_load_s": load_s,
                "recalibration_fit_s": fit_s,
                "server_rss_mib": rss_mib(proc.pid),
            }
            results["days"].append(record)
            log(json.dumps(record))
            if day + 1 in CHECKPOINTS:
                wait_for_models(url, day)
                results["checkpoints"].append(checkpoint(url, proc.pid, day + 1))
            with open(os.path.join(OUT, "results.json"), "w") as fh:
                json.dump(results, fh, indent=1)
    finally:
        if proc is not None:
            proc.send_signal(signal.SIGTERM)
            proc.wait(timeout=30)
        shutil.rmtree(sim_dir, ignore_errors=True)
        if os.environ.get("KEEP_DB") != "1":
            psql("postgres", f"DROP DATABASE IF EXISTS {PG_DB}")
    results["load_average_at_end"] = open("/proc/loadavg").read().split()[:3]
    with open(os.path.join(OUT, "results.json"), "w") as fh:
        json.dump(results, fh, indent=1)
    summary = render(results)
    with open(os.path.join(OUT, "summary.md"), "w") as fh:
        fh.write(summary)
    print(summary)


def render(results):
    days = results["days"]
    lines = [f"Scale run of {results['date']}: {len(days)} days, PostgreSQL {results['machine']['postgres']}, "
             f"{results['machine']['cores']} cores.", ""]
    total_samples = sum(d["star_samples_ingested"] for d in days)
    total_ingest = sum(d["ingest_s"] for d in days)
    rates = [d["star_samples_per_s"] for d in days]
    last = days[-1]
    growth = [b["database_bytes"] - a["database_bytes"] for a, b in zip(days, days[1:])]
    per_day = statistics.median(growth) if growth else last["database_bytes"]
    recal = [d["recalibration_s"] for d in days]
    lines += [
        "| quantity | value |", "|---|---|",
        f"| star-sensor samples stored | {last['star_samples_stored']:,} |",
        f"| ingest time over HTTP, all days (orbit included) | {total_ingest:.1f} s ({total_samples / total_ingest:,.0f} samples/s) |",
        f"| ingest rate per day, min / median / max | {min(rates):,} / {statistics.median(rates):,.0f} / {max(rates):,} samples/s |",
        f"| database size after {len(days)} days | {last['database_bytes'] / 2**30:.2f} GiB |",
        f"| database growth per day (median) | {per_day / 2**20:.0f} MiB |",
        f"| recalibration of one day, min / median / max | {min(recal):.2f} / {statistics.median(recal):.2f} / {max(recal):.2f} s |",
        f"| server RSS, day 1 / day {len(days)} | {days[0]['server_rss_mib']} / {last['server_rss_mib']} MiB |",
        "",
        "| days stored | single, newest day p50 / p99 | single, any day p50 / p99 | 10k-item scene, newest day p50 | 10k-item scene, any day p50 | others' share |",
        "|---|---|---|---|---|---|",
    ]
    for c in results["checkpoints"]:
        a, b, s, t = c["single_newest_day"], c["single_any_day"], c["scene_newest_day"], c["scene_any_day"]
        lines.append(f"| {c['days_stored']} | {a['p50_ms']} / {a['p99_ms']} ms | {b['p50_ms']} / {b['p99_ms']} ms "
                     f"| {s['p50_ms']:.0f} ms | {t['p50_ms']:.0f} ms | {c['others_share_of_machine']:.0%} |")
    lines += ["", "| day | ingest s | samples/s | DB GiB | recalibration s (load / fit) |", "|---|---|---|---|---|"]
    for d in days:
        split = (f" ({d['recalibration_load_s']:.2f} / {d['recalibration_fit_s']:.2f})"
                 if d["recalibration_load_s"] is not None else "")
        lines.append(f"| {d['day']} | {d['ingest_s']:.2f} | {d['star_samples_per_s']:,} | "
                     f"{d['database_bytes'] / 2**30:.2f} | {d['recalibration_s']:.2f}{split} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
