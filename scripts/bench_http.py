#!/usr/bin/env python3
"""Helpers of scripts/bench_http.sh (standard library only).

  upload URL CONCURRENCY FILE...        POST the batch files over keep-alive connections, print JSON
                                        (with SERVER_PID set, also the server's CPU time)
  bodies SIM_DIR OUT_DIR                the compensation bodies, the wrk bodies and the \\copy CSV
  gcp-copies SIM_DIR OUT_DIR COPIES     COPIES renamed copies of the simulated control-point batches
  recalibrate URL TOKEN START END       queue a recalibration, wait for it, print the job JSON
  time-post URL FILE REPEATS [PID]      POST one body REPEATS times in sequence, print JSON timings
  curl-post URL FILE REPEATS            the same through `curl --data-binary` (its time_total)
  wait URL                              wait until GET URL answers 200
  wrk-run NAME URL BODY C SECONDS PID LUA OUT_DIR
                                        one wrk run with CPU accounting, NAME.json in OUT_DIR
  summary OUT_DIR                       the markdown summary of a run
"""

import glob
import http.client
import json
import math
import os
import queue
import re
import resource
import statistics
import subprocess
import sys
import threading
import time
import urllib.parse
from datetime import datetime, timezone


def connection(url):
    parts = urllib.parse.urlsplit(url)
    return http.client.HTTPConnection(parts.hostname, parts.port, timeout=600), parts.path


def post(conn, path, body, headers=None):
    h = {"content-type": "application/json"}
    h.update(headers or {})
    conn.request("POST", path, body=body, headers=h)
    response = conn.getresponse()
    data = response.read()
    return response.status, data


def upload(url, concurrency, files, pid=None):
    """Every file once, `concurrency` requests in flight; the route from the file name."""
    bodies = []
    for f in files:
        name = os.path.basename(f)
        if name.startswith("orbit"):
            route = "/v1/telemetry/orbit"
        elif name.startswith("control-points"):
            route = "/v1/control-points"
        else:
            route = "/v1/telemetry/star-sensors"
        with open(f, "rb") as fh:
            bodies.append((route, fh.read()))
    work = queue.Queue()
    for b in bodies:
        work.put(b)
    totals = {"accepted": 0, "duplicates": 0, "replayed": 0, "failed": 0, "requests": 0}
    latencies = []
    lock = threading.Lock()
    host = urllib.parse.urlsplit(url)

    def worker():
        conn = http.client.HTTPConnection(host.hostname, host.port, timeout=600)
        while True:
            try:
                route, body = work.get_nowait()
            except queue.Empty:
                break
            started = time.perf_counter()
            status, data = post(conn, route, body)
            elapsed = time.perf_counter() - started
            with lock:
                totals["requests"] += 1
                latencies.append(elapsed)
                if status != 200:
                    totals["failed"] += 1
                    sys.stderr.write(f"{route}: HTTP {status}: {data[:300]!r}\n")
                    continue
                answer = json.loads(data)
                totals["accepted"] += answer["accepted"]
                totals["duplicates"] += answer["duplicates"]
                totals["replayed"] += int(answer["replayed"])
        conn.close()

    busy, cpu, client = machine_busy_seconds(), cpu_seconds(pid), time.process_time()
    started = time.perf_counter()
    threads = [threading.Thread(target=worker) for _ in range(concurrency)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    elapsed = time.perf_counter() - started
    shares = accounting(elapsed, machine_busy_seconds() - busy, cpu_seconds(pid) - cpu, time.process_time() - client)
    latencies.sort()
    samples = totals["accepted"] + totals["duplicates"]
    result = dict(totals)
    result.update(
        concurrency=concurrency,
        files=len(files),
        bytes=sum(len(b) for _, b in bodies),
        seconds=round(elapsed, 4),
        samples=samples,
        samples_per_s=round(samples / elapsed) if elapsed > 0 else None,
        request_p50_s=round(latencies[len(latencies) // 2], 4) if latencies else None,
        request_max_s=round(latencies[-1], 4) if latencies else None,
        # on PostgreSQL the database server's CPU is part of "others"
        **shares,
    )
    return result


def parse_t(text):
    return datetime.fromisoformat(text.replace("Z", "+00:00"))


def arg_lat_deg(r, v):
    """u from a J2000 state: the angle from the ascending node to r in the orbit plane."""
    h = (r[1] * v[2] - r[2] * v[1], r[2] * v[0] - r[0] * v[2], r[0] * v[1] - r[1] * v[0])
    node = (-h[1], h[0], 0.0)  # z × h
    nn = math.hypot(node[0], node[1])
    hn = math.sqrt(sum(c * c for c in h))
    rr = math.sqrt(sum(c * c for c in r))
    cos_u = (node[0] * r[0] + node[1] * r[1]) / (nn * rr)
    # sin u = (h × node)·r / (|h||node||r|) along the direction of motion
    hxn = (h[1] * node[2] - h[2] * node[1], h[2] * node[0] - h[0] * node[2], h[0] * node[1] - h[1] * node[0])
    sin_u = sum(a * b for a, b in zip(hxn, r)) / (hn * nn * rr)
    return math.degrees(math.atan2(sin_u, cos_u)) % 360.0


def bodies(sim_dir, out_dir, items=100_000, small=1_000):
    """Compensation bodies from the simulated files.

    Epochs where all three sensors are valid and the 1 Hz orbit brackets t on both sides
    (samples at floor(t) and floor(t) + 1 s), well inside the data, so that every item can be
    compensated both with its quaternions given and from the stored telemetry alone.
    Pairs alternate ss12 / ss13 (the two that carry a model).
    """
    orbit = {}
    for f in sorted(glob.glob(os.path.join(sim_dir, "orbit-*.json"))):
        with open(f) as fh:
            for s in json.load(fh)["samples"]:
                orbit[int(parse_t(s["t"]).timestamp())] = (s["position_m"], s["velocity_mps"])
    epochs = {}
    star_files = sorted(glob.glob(os.path.join(sim_dir, "star-sensors-*.json")))
    csv_path = os.path.join(out_dir, "star_rows.csv")
    codes = {"ss1": 1, "ss2": 2, "ss3": 3}
    with open(csv_path, "w") as csv:
        for f in star_files:
            with open(f) as fh:
                batch = json.load(fh)
            for s in batch["samples"]:
                t = s["t"]
                dt = parse_t(t)
                q = s["q_j2000_from_sensor"]
                nanos = int(dt.timestamp()) * 1_000_000_000 + dt.microsecond * 1000
                csv.write(
                    f"{nanos},{q['w']!r},{q['x']!r},{q['y']!r},{q['z']!r},0,"
                    f"{codes[s['sensor']]},{'t' if s['valid'] else 'f'}\n"
                )
                e = epochs.setdefault(t, {})
                e[s["sensor"]] = q if s["valid"] else None
    selected = []
    for t, e in epochs.items():
        if len(e) != 3 or any(v is None for v in e.values()):
            continue
        second = int(parse_t(t).timestamp())
        # Orbit around t, and some margin (the star samples ±2 s) so no item sits at a gap edge.
        if all(second + k in orbit for k in range(-3, 5)):
            selected.append((t, e, orbit[second]))
    selected.sort(key=lambda x: parse_t(x[0]))
    # Skip the first hour, then take epochs in order.
    start = parse_t(selected[0][0]).timestamp() + 3600
    selected = [s for s in selected if parse_t(s[0]).timestamp() >= start]
    need = (items + 1) // 2
    if len(selected) < need:
        sys.exit(f"only {len(selected)} usable epochs, need {need}: simulate more hours")
    full, bare = [], []
    for k in range(items):
        t, e, (r, v) = selected[k // 2]
        pair = "ss12" if k % 2 == 0 else "ss13"
        other = "ss2" if pair == "ss12" else "ss3"
        full.append({
            "pair": pair,
            "t": t,
            "arg_lat_deg": round(arg_lat_deg(r, v), 9),
            "q_j2000_from_sensor": {"ss1": e["ss1"], other: e[other]},
        })
        bare.append({"pair": pair, "t": t})

    def write(name, value):
        with open(os.path.join(out_dir, name), "w") as fh:
            json.dump(value, fh, separators=(",", ":"))

    # Geolocation: 100 000 pixels as an image would ask for them, 1 000 lines of 100 samples
    # each (the lines at the selected epochs, 1 s apart), ss12 compensated.
    lines = [selected[k * 4][0] for k in range(1_000)]
    points = [{"t": t, "sample": 30 * s + 0.5, "height_m": 250.0} for t in lines for s in range(100)]
    write("geolocate_100k.json", {"pair": "ss12", "points": points})
    write("batch_full.json", {"items": full})
    write("batch_bare.json", {"items": bare})
    write("batch1k_full.json", {"items": full[:small]})
    write("batch1k_bare.json", {"items": bare[:small]})
    write("single_full.json", full[len(full) // 2])
    write("single_bare.json", bare[len(bare) // 2])
    summary = {
        "usable_epochs": len(selected),
        "items": items,
        "first_t": full[0]["t"],
        "last_t": full[-1]["t"],
        "csv_rows": sum(len(e) for e in epochs.values()),
    }
    print(json.dumps(summary))


def gcp_copies(sim_dir, out_dir, copies):
    """The simulated control points, `copies` times over with distinct image ids and batch ids,
    so that every copy is stored (a duplicate `(image_id, t, sample)` would only be counted)."""
    os.makedirs(out_dir, exist_ok=True)
    files = sorted(glob.glob(os.path.join(sim_dir, "control-points-*.json")))
    n = 0
    for k in range(copies):
        for f in files:
            batch = load(f)
            batch["batch_id"] = f"{batch['batch_id']}-copy{k}"
            for p in batch["points"]:
                p["image_id"] = f"{p['image_id']}-copy{k}"
            n += 1
            with open(os.path.join(out_dir, f"control-points-{n:05}.json"), "w") as fh:
                json.dump(batch, fh)
    return n


def phase_seconds(conn):
    """Sums of `alfe_job_phase_seconds{phase=...}` from /metrics, by phase."""
    conn.request("GET", "/metrics")
    response = conn.getresponse()
    text = response.read().decode()
    sums = {}
    for m in re.finditer(r'^alfe_job_phase_seconds_sum\{phase="(\w+)"\} (\S+)$', text, re.M):
        sums[m.group(1)] = float(m.group(2))
    return sums


def recalibrate(url, token, start, end, server_log=None):
    """One recalibration timed as a client sees it: from the POST to `succeeded`.

    The job's phases (load, fit, absolute, store) are the server's own histograms, read from
    /metrics before and after, so the breakdown is of this job alone. With the server's log,
    also the star samples the job read and the control points its absolute fit used (its log
    lines)."""
    conn, _ = connection(url)
    auth = {"authorization": f"Bearer {token}"}
    before = phase_seconds(conn)
    started = time.perf_counter()
    status, data = post(conn, "/v1/admin/recalibrations", json.dumps({"start": start, "end": end}), auth)
    if status != 202:
        sys.exit(f"recalibration refused: HTTP {status}: {data[:500]!r}")
    job_id = json.loads(data)["job_id"]
    while True:
        conn.request("GET", f"/v1/admin/recalibrations/{job_id}", headers=auth)
        response = conn.getresponse()
        job = json.loads(response.read())
        if job["status"] in ("succeeded", "failed"):
            break
        if time.perf_counter() - started > 900:
            sys.exit("recalibration did not finish in 900 s")
        time.sleep(0.01)
    job["wall_s"] = round(time.perf_counter() - started, 3)
    # The worker records "store" just after the commit that makes the job `succeeded`.
    after = phase_seconds(conn)
    waited = time.perf_counter()
    while after.get("store") == before.get("store") and time.perf_counter() - waited < 2:
        time.sleep(0.01)
        after = phase_seconds(conn)
    job["phases_s"] = {k: round(v - before.get(k, 0.0), 3) for k, v in sorted(after.items())}
    if server_log:
        text = re.sub(r"\x1b\[[0-9;]*m", "", open(server_log, encoding="utf-8", errors="replace").read())
        counts = re.findall(r"job=%s\b.*star_samples=(\d+)" % re.escape(job_id), text)
        job["star_samples"] = int(counts[-1]) if counts else None
        # The absolute fit's line comes after the job's star line, within the job's span.
        after_job = text[text.rfind("calibration computed job=%s " % job_id):]
        fitted = re.search(r"absolute correction computed points=(\d+)", after_job)
        job["control_points"] = int(fitted.group(1)) if fitted else None
        # Where the absolute phase's time went, from the same line.
        line = re.search(r"absolute correction computed .*", after_job)
        job["absolute_s"] = {
            name: round(float(value), 3)
            for name, value in re.findall(r"\b(points_read|lines|validation|fit)_s=([0-9.e-]+)", line.group(0))
        } if line else None
    return job


def cpu_seconds(pid):
    """utime + stime of a process (all its threads), seconds."""
    if pid is None:
        return 0.0
    with open(f"/proc/{pid}/stat") as fh:
        fields = fh.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def machine_busy_seconds():
    """CPU seconds that processes used on the whole machine, all cores (/proc/stat user + nice +
    system; interrupt time, e.g. loopback TCP in softirq, and steal are left out)."""
    with open("/proc/stat") as fh:
        v = [int(x) for x in fh.readline().split()[1:4]]
    return sum(v) / os.sysconf("SC_CLK_TCK")


def accounting(wall, busy, server, client):
    """What else ran: the machine's busy CPU minus the server's and the load generator's."""
    others = max(0.0, busy - server - client)
    return {
        "server_cpu_s": round(server, 3),
        "client_cpu_s": round(client, 3),
        "others_cpu_s": round(others, 3),
        "others_share_of_machine": round(others / (wall * os.cpu_count()), 3),
    }


def wrk_run(name, url, body, connections, duration, pid, lua, out_dir):
    """One wrk run (one thread) with CPU accounting; writes NAME.txt and NAME.json."""
    busy0, cpu0 = machine_busy_seconds(), cpu_seconds(pid)
    children0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    started = time.perf_counter()
    proc = subprocess.run(
        ["wrk", "-t1", f"-c{connections}", f"-d{duration}s", "--timeout", "30s", "--latency", "-s", lua, url],
        env=dict(os.environ, WRK_BODY=body), capture_output=True, text=True, check=True)
    wall = time.perf_counter() - started
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    client = (children.ru_utime - children0.ru_utime) + (children.ru_stime - children0.ru_stime)
    server = cpu_seconds(pid) - cpu0
    with open(os.path.join(out_dir, f"{name}.txt"), "w") as fh:
        fh.write(proc.stdout + proc.stderr)
    line = next(l for l in proc.stdout.splitlines() if l.startswith('{"requests"'))
    result = json.loads(line)
    result.update(accounting(wall, machine_busy_seconds() - busy0, server, client))
    result["connections"] = connections
    result["server_cpu_us_per_request"] = round(server / result["requests"] * 1e6, 1) if result["requests"] else None
    with open(os.path.join(out_dir, f"{name}.json"), "w") as fh:
        json.dump(result, fh)


def time_post(url, path_file, repeats, pid=None):
    """Sequential POSTs of one body on one keep-alive connection (the first is a warm-up).

    With the server's pid, also the server's CPU time per request: unlike the wall time, it
    does not grow when other processes share the cores."""
    conn, path = connection(url)
    with open(path_file, "rb") as fh:
        body = fh.read()
    doc = json.loads(body)
    items = len(doc.get("items") or doc.get("points") or [None])
    times, sizes = [], []
    cpu = busy = client = wall = 0.0
    for k in range(repeats + 1):
        if k == 1:
            cpu, busy, client, wall = cpu_seconds(pid), machine_busy_seconds(), time.process_time(), time.perf_counter()
        started = time.perf_counter()
        status, data = post(conn, path, body)
        elapsed = time.perf_counter() - started
        if status != 200:
            sys.exit(f"HTTP {status}: {data[:500]!r}")
        if k:
            times.append(elapsed)
            sizes.append(len(data))
    cpu = cpu_seconds(pid) - cpu
    wall = time.perf_counter() - wall
    shares = accounting(wall, machine_busy_seconds() - busy, cpu, time.process_time() - client)
    times.sort()
    median = times[len(times) // 2]
    print(json.dumps({
        "server_cpu_s_per_request": round(cpu / repeats, 4) if pid else None,
        "others_share_of_machine": shares["others_share_of_machine"],
        "items": items,
        "request_bytes": len(body),
        "response_bytes": sizes[0],
        "repeats": repeats,
        "median_s": round(median, 4),
        "min_s": round(times[0], 4),
        "max_s": round(times[-1], 4),
        "items_per_s": round(items / median),
    }))


def curl_post(url, path_file, repeats):
    """`curl --data-binary @FILE` REPEATS times after one warm-up: time_total as a user sees it."""
    with open(path_file, "rb") as fh:
        doc = json.load(fh)
    items = len(doc.get("items") or doc.get("points") or [None])
    times, sizes = [], []
    for k in range(repeats + 1):
        out = subprocess.run(
            ["curl", "-sS", "-o", "/dev/null", "-w", "%{http_code} %{time_total} %{size_download}",
             "-H", "content-type: application/json", "--data-binary", f"@{path_file}", url],
            check=True, capture_output=True, text=True).stdout.split()
        if out[0] != "200":
            sys.exit(f"curl: HTTP {out[0]} from {url}")
        if k:
            times.append(float(out[1]))
            sizes.append(int(out[2]))
    median = statistics.median(times)
    print(json.dumps({
        "items": items,
        "response_bytes": sizes[0],
        "repeats": repeats,
        "median_s": round(median, 4),
        "min_s": round(min(times), 4),
        "max_s": round(max(times), 4),
        "items_per_s": round(items / median),
    }))


def wait(url):
    for _ in range(300):
        try:
            conn, path = connection(url)
            conn.request("GET", path)
            if conn.getresponse().status == 200:
                return
        except OSError:
            pass
        time.sleep(0.1)
    sys.exit(f"{url} did not come up")


def load(path):
    with open(path) as fh:
        return json.loads(fh.read())


def target_ratios(out, backend):
    """Target 3 on `backend`: medians over the alternated wrk rounds, alfe against the baseline
    (None when the run has no such rounds)."""
    wrk_dir = os.path.join(out, "wrk")
    files = [f for f in os.listdir(wrk_dir) if f.startswith(f"{backend}-target-") and f.endswith(".json")]
    rounds = sorted({int(re.search(r"-r(\d+)-", f).group(1)) for f in files})
    if not rounds:
        return None
    a = [load(os.path.join(wrk_dir, f"{backend}-target-r{k}-alfe.json")) for k in rounds]
    b = [load(os.path.join(wrk_dir, f"{backend}-target-r{k}-baseline.json")) for k in rounds]
    med = lambda xs, key: statistics.median(x[key] for x in xs)
    rr = med(a, "rps") / med(b, "rps")
    pr = med(a, "p99_ms") / med(b, "p99_ms")
    errors = sum(sum(x["errors"].values()) for x in a)
    return {
        "rounds": len(rounds),
        "alfe_rps": med(a, "rps"),
        "alfe_p99_ms": med(a, "p99_ms"),
        "baseline_rps": med(b, "rps"),
        "baseline_p99_ms": med(b, "p99_ms"),
        "rps_ratio": rr,
        "p99_ratio": pr,
        "cpu_ratio": med(a, "server_cpu_us_per_request") / med(b, "server_cpu_us_per_request"),
        "others": statistics.median(x["others_share_of_machine"] for x in a + b),
        "met": rr >= 0.5 and pr <= 1.5 and errors == 0,
    }


def summary(out):
    """Markdown tables of one run, with the ratios against the baselines of the same run."""
    lines = []
    w = lines.append
    machine = open(os.path.join(out, "machine.txt")).read().splitlines()
    keep = ("cores", "model name", "load average at start", "load average at end")
    w("Machine: " + "; ".join(l.strip() for l in machine if l.split(":")[0].strip() in keep) + ".")
    w("")
    copy = load(os.path.join(out, "postgres", "copy_baseline.json"))
    w("### Ingest over HTTP (10 000-sample JSON batches)")
    w("")
    w("| backend | batches in flight | star samples | seconds | samples/s | target | ratio to psql `\\copy` of the same rows | alfe server CPU s | others' share of the CPU (PostgreSQL's included) |")
    w("|---|---|---|---|---|---|---|---|---|")
    verdicts = []
    targets = {"sqlite": 100_000, "postgres": 200_000}
    for backend in ("sqlite", "postgres"):
        r = load(os.path.join(out, backend, "ingest_star.json"))
        o = load(os.path.join(out, backend, "ingest_orbit.json"))
        ratio = r["samples_per_s"] / copy["rows_per_s"]
        met = r["samples_per_s"] >= targets[backend]
        w(f"| {backend} | {r['concurrency']} | {r['samples']:,} | {r['seconds']:.2f} | **{r['samples_per_s']:,}** | "
          f"≥ {targets[backend]:,} | {ratio:.2f} | {r.get('server_cpu_s')} | {r.get('others_share_of_machine', 0):.0%} |")
        verdicts.append(f"ingest into {backend}: {r['samples_per_s']:,} samples/s (target ≥ {targets[backend]:,}): "
                        f"**{'met' if met else 'not met'}** (orbit batches: {o['samples_per_s']:,} samples/s)")
    w(f"| psql `\\copy` into a table like star_samples (baseline) | 1 | {copy['rows']:,} | {copy['seconds']:.2f} | "
      f"{copy['rows_per_s']:,} | | 1 | | |")
    w("")
    w("### Ground control points over HTTP (`POST /v1/control-points`, the simulated batches under renamed copies)")
    w("")
    w("| backend | batches in flight | batches | points | seconds | points/s | target | request p50 s | alfe server CPU s | others' share of the CPU |")
    w("|---|---|---|---|---|---|---|---|---|---|")
    for backend in ("sqlite", "postgres"):
        path = os.path.join(out, backend, "ingest_gcp.json")
        if not os.path.exists(path):
            continue
        g = load(path)
        met = g["samples_per_s"] >= 50_000
        w(f"| {backend} | {g['concurrency']} | {g['files']} | {g['samples']:,} | {g['seconds']:.2f} | **{g['samples_per_s']:,}** | "
          f"≥ 50,000 | {g['request_p50_s']} | {g.get('server_cpu_s')} | {g.get('others_share_of_machine', 0):.0%} |")
        verdicts.append(f"control-point ingest into {backend}: {g['samples_per_s']:,} points/s (target ≥ 50,000): "
                        f"**{'met' if met else 'not met'}**")
    w("")
    w("### Recalibration of one day through the job API (POST to `succeeded`, polled every 10 ms)")
    w("")
    w("| backend | POST to succeeded s | target | load s | fit s | absolute s | store s |")
    w("|---|---|---|---|---|---|---|")
    for backend in ("sqlite", "postgres"):
        path = os.path.join(out, backend, "recalibration.json")
        if not os.path.exists(path):
            continue
        j = load(path)
        p = j.get("phases_s", {})
        met = j["status"] == "succeeded" and j["wall_s"] <= 1.5
        w(f"| {backend} | **{j['wall_s']:.2f}** | ≤ 1.5 | {p.get('load', 0):.2f} | "
          f"{p.get('fit', 0):.2f} | {p.get('absolute', 0):.2f} | {p.get('store', 0):.2f} |")
        verdicts.append(f"recalibration of a day, {backend}: {j['wall_s']:.2f} s POST to {j['status']} "
                        f"(target ≤ 1.5 s): **{'met' if met else 'not met'}**")
    w("")
    w("### Batch compensation: 100 000 items per request, one request at a time, JSON both ways included")
    w("")
    w("`curl` is `curl --data-binary @body.json` (time_total, median of 5 after a warm-up); the client "
      "is this script's keep-alive POST, which the baseline (a server that only parses the body) also answers.")
    w("")
    w("| backend | items carry | request / response MB | curl median s | curl items/s | target | client median s | client items/s | baseline items/s | ratio | alfe server CPU s / request | others' share of the CPU |")
    w("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for backend in ("sqlite", "postgres"):
        for variant, label in (("full", "pair, t, u, quaternions"), ("bare", "pair, t (interpolated)")):
            r = load(os.path.join(out, backend, f"batch_{variant}.json"))
            b = load(os.path.join(out, backend, f"batch_{variant}_baseline.json"))
            c = load(os.path.join(out, backend, f"batch_{variant}_curl.json"))
            met = c["items_per_s"] >= 500_000
            w(f"| {backend} | {label} | {r['request_bytes'] / 1e6:.1f} / {r['response_bytes'] / 1e6:.1f} | {c['median_s']:.3f} | "
              f"**{c['items_per_s']:,}** | ≥ 500,000 | {r['median_s']:.3f} | {r['items_per_s']:,} | {b['items_per_s']:,} | "
              f"{r['items_per_s'] / b['items_per_s']:.2f} | {r['server_cpu_s_per_request']} | {r['others_share_of_machine']:.0%} |")
            verdicts.append(f"batch compensation by curl, {backend}, items with {label}: {c['items_per_s']:,} items/s "
                            f"(target ≥ 500,000): **{'met' if met else 'not met'}**")
    w("")
    w("### Geolocation: 100 000 points per request (1 000 lines × 100 samples, ss12 compensated)")
    w("")
    w("| backend | median s | points/s | target | baseline (parse to Value only) points/s | alfe server CPU s / request | others' share of the CPU |")
    w("|---|---|---|---|---|---|---|")
    for backend in ("sqlite", "postgres"):
        path = os.path.join(out, backend, "geolocate.json")
        if not os.path.exists(path):
            continue
        r, b = load(path), load(os.path.join(out, backend, "geolocate_baseline.json"))
        met = r["items_per_s"] >= 200_000
        w(f"| {backend} | {r['median_s']:.3f} | **{r['items_per_s']:,}** | ≥ 200,000 | {b['items_per_s']:,} | "
          f"{r['server_cpu_s_per_request']} | {r['others_share_of_machine']:.0%} |")
        verdicts.append(f"geolocation over HTTP, {backend}: {r['items_per_s']:,} points/s (target ≥ 200,000): "
                        f"**{'met' if met else 'not met'}**")
    w("")
    wrk_dir = os.path.join(out, "wrk")
    duration = os.environ.get("DURATION", "10")
    target = sorted(f for f in os.listdir(wrk_dir) if "-target-" in f and f.endswith(".json"))
    if target:
        w("### Target 3: single compensations (full item) at 64 connections, alfe and baseline alternated")
        w("")
        w("| backend | rounds | alfe req/s (median) | alfe p99 ms (median) | baseline req/s (median) | baseline p99 ms (median) | req/s ratio | p99 ratio | alfe / baseline server CPU per request | others' share of the CPU |")
        w("|---|---|---|---|---|---|---|---|---|---|")
        for backend in ("sqlite", "postgres"):
            r = target_ratios(out, backend)
            if not r:
                continue
            rr, pr = r["rps_ratio"], r["p99_ratio"]
            w(f"| {backend} | {r['rounds']} | {r['alfe_rps']:,.0f} | {r['alfe_p99_ms']:.2f} | {r['baseline_rps']:,.0f} | "
              f"{r['baseline_p99_ms']:.2f} | **{rr:.2f}** | **{pr:.2f}** | {r['cpu_ratio']:.2f} | {r['others']:.0%} |")
            verdicts.append(f"single compensations at 64 connections, {backend}: {rr:.0%} of the baseline's throughput "
                            f"(target ≥ 50 %), p99 {pr:.2f} × the baseline's (target ≤ 1.5): **{'met' if r['met'] else 'not met'}**"
                            f" (medians of {r['rounds']} alternated rounds)")
        w("")
    w(f"### Load spread (wrk, one thread, {duration} s per run; alfe, then the baseline, on the same body)")
    w("")
    w("| backend | body | conns | alfe req/s | p50 ms | p99 ms | baseline req/s | p50 ms | p99 ms | req/s ratio | p99 ratio | alfe server CPU µs / request | baseline µs / request | others' share | alfe errors |")
    w("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    bodies_label = {
        "single_full": "single, full item",
        "single_bare": "single, pair + t",
        "batch1k_full": "1 000 items, full",
        "batch1k_bare": "1 000 items, pair + t",
    }
    for backend in ("sqlite", "postgres"):
        for body, label in bodies_label.items():
            conns = sorted({int(re.search(r"-c(\d+)-", f).group(1)) for f in os.listdir(wrk_dir)
                            if f.startswith(f"{backend}-{body}-") and f.endswith(".json")})
            for c in conns:
                a = load(os.path.join(wrk_dir, f"{backend}-{body}-c{c}-alfe.json"))
                b = load(os.path.join(wrk_dir, f"{backend}-{body}-c{c}-baseline.json"))
                errors = sum(a["errors"].values())
                w(f"| {backend} | {label} | {c} | {a['rps']:,.0f} | {a['p50_ms']:.2f} | {a['p99_ms']:.2f} | {b['rps']:,.0f} | "
                  f"{b['p50_ms']:.2f} | {b['p99_ms']:.2f} | {a['rps'] / b['rps']:.2f} | {a['p99_ms'] / b['p99_ms']:.2f} | "
                  f"{a['server_cpu_us_per_request']} | {b['server_cpu_us_per_request']} | "
                  f"{statistics.mean([a['others_share_of_machine'], b['others_share_of_machine']]):.0%} | {errors} |")
    w("")
    w("### Verdicts")
    w("")
    for v in verdicts:
        w(f"- {v}")
    print("\n".join(lines))


def main():
    command, args = sys.argv[1], sys.argv[2:]
    if command == "upload":
        pid = int(os.environ["SERVER_PID"]) if os.environ.get("SERVER_PID") else None
        result = upload(args[0], int(args[1]), args[2:], pid)
        print(json.dumps(result))
        if result["failed"]:
            sys.exit(1)
    elif command == "bodies":
        bodies(args[0], args[1])
    elif command == "gcp-copies":
        print(gcp_copies(args[0], args[1], int(args[2])))
    elif command == "recalibrate":
        job = recalibrate(*args)
        print(json.dumps(job))
        if job["status"] != "succeeded":
            sys.exit(1)
    elif command == "time-post":
        time_post(args[0], args[1], int(args[2]), int(args[3]) if len(args) > 3 else None)
    elif command == "curl-post":
        curl_post(args[0], args[1], int(args[2]))
    elif command == "wait":
        wait(args[0])
    elif command == "wrk-run":
        wrk_run(args[0], args[1], args[2], int(args[3]), args[4], int(args[5]), args[6], args[7])
    elif command == "summary":
        summary(args[0])
    else:
        sys.exit(__doc__)


if __name__ == "__main__":
    main()
