#!/usr/bin/env python3
"""README's speed table, computed from one scripts/figures.sh run (nothing typed by hand).

    scripts/readme_speed.py FIGURES_DIR              # print the table
    scripts/readme_speed.py FIGURES_DIR README.md    # replace README's table with it

FIGURES_DIR is figures.sh's OUT (target/figures): its criterion-*.txt, bench-http/ and
lifecycle.txt. README's table sits between the two marker lines below; figures.sh writes the
table to FIGURES_DIR/readme-speed.md, and the second form copies it into README.
"""
import os
import re
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_http import load, target_ratios  # noqa: E402

BEGIN = "<!-- speed table: scripts/readme_speed.py from target/figures; do not edit by hand -->"
END = "<!-- end of the speed table -->"

UNITS_S = {"ps": 1e-12, "ns": 1e-9, "µs": 1e-6, "us": 1e-6, "ms": 1e-3, "s": 1.0}
UNITS_PER_S = {"elem/s": 1.0, "Kelem/s": 1e3, "Melem/s": 1e6, "Gelem/s": 1e9}


def criterion(path, name, field="time"):
    """The median of a criterion estimate (seconds, or elements/s for `thrpt`): the `field:`
    line of the block that starts with the benchmark's name (criterion indents the rest)."""
    block = None
    for line in open(path, encoding="utf-8").read().splitlines():
        if line.startswith(name) and (line == name or line[len(name)] == " "):
            block = [line[len(name):]]
        elif block is not None and line[:1] in (" ", "\t"):
            block.append(line)
        elif block is not None:
            break
    pattern = field + r":\s+\[\S+ \S+ (\S+) (\S+) \S+ \S+\]"
    match = next((m for m in (re.search(pattern, l) for l in block or []) if m), None)
    if not match:
        sys.exit(f"{path}: no {field} for {name!r}")
    value, unit = float(match.group(1)), match.group(2)
    return value * (UNITS_S if field == "time" else UNITS_PER_S)[unit]


def verdict(met):
    return "met" if met else "**not met**"


def spread(values, fmt):
    """`a` when all round to the same text, else `low–high` (SQLite and PostgreSQL)."""
    low, high = fmt(min(values)), fmt(max(values))
    return low if low == high else f"{low}–{high}"


def k(x):
    return f"{x / 1e3:.0f}k"


def table(figures):
    http = os.path.join(figures, "bench-http")
    backends = ("sqlite", "postgres")
    rows = []
    row = lambda *cells: rows.append("| " + " | ".join(cells) + " |")

    core = os.path.join(figures, "criterion-core.txt")
    one_core = os.path.join(figures, "criterion-core-one-core.txt")
    day_name = "calibration/full day at 4 Hz (installation, extraction, both fits)"
    base_name = "calibration/baseline: one pass, quaternion to matrix per sample"
    day, base = criterion(core, day_name), criterion(core, base_name)
    day1, base1 = criterion(one_core, day_name), criterion(one_core, base_name)
    row("full-day calibration (1.03 M samples), criterion",
        f"{day * 1e3:.0f} ms on 2 cores ({day / base:.0f}× its baseline), "
        f"{day1 * 1e3:.0f} ms on one core ({day1 / base1:.0f}×)",
        f"≤ 1 s: {verdict(day <= 1.0)}; issue 15's ≤ 150 ms on one core: {verdict(day1 <= 0.150)}")

    compensation = criterion(core, "compensation/one ss12 compensation (chosen model)")
    row("one compensation, criterion", f"{compensation * 1e9:.0f} ns", f"≤ 1 µs: {verdict(compensation <= 1e-6)}")

    geo = os.path.join(figures, "criterion-geolocation.txt")
    pixels = criterion(geo, "geolocation/one line of 3000 pixels, light-time + aberration", "thrpt")
    rotations = criterion(geo, "geolocation/baseline: 3000 rotations of a vector", "thrpt")
    row("pixel geolocation with light-time and aberration, one core, criterion",
        f"{pixels / 1e6:.2f} M pixels/s ({rotations / pixels:.0f}× its baseline)",
        f"≥ 1 M/s: {verdict(pixels >= 1e6)}")

    fit = criterion(os.path.join(figures, "criterion-absolute.txt"), "absolute/fit, 7 days of control points")
    row("absolute fit, 7 days of control points (28 480 points), criterion", f"{fit * 1e3:.0f} ms",
        f"≤ 0.2 s: {verdict(fit <= 0.2)}")

    copy = load(os.path.join(http, "postgres", "copy_baseline.json"))
    ingest = {b: load(os.path.join(http, b, "ingest_star.json"))["samples_per_s"] for b in backends}
    row("ingest over HTTP, 10 000-sample batches",
        f"SQLite {k(ingest['sqlite'])}, PostgreSQL {k(ingest['postgres'])} samples/s "
        f"({ingest['sqlite'] / copy['rows_per_s']:.2f}× and {ingest['postgres'] / copy['rows_per_s']:.2f}× psql `\\copy`)",
        f"≥ 100k: {verdict(ingest['sqlite'] >= 100e3)}, ≥ 200k: {verdict(ingest['postgres'] >= 200e3)}")

    run = os.path.join(figures, "ingest-run", "results.json")
    if os.path.exists(run):
        runs = {b["backend"]: b for b in load(run)["backends"]}
        cli = {b: runs[b]["sequential_cli"]["samples_per_s"] for b in backends}
        baseline = runs["postgres"]["copy_baseline"]["rows_per_s"]
        row("ingest from one sequential client (`alfe ingest --concurrency 1`, 10 000-sample batches)",
            f"SQLite {k(cli['sqlite'])}, PostgreSQL {k(cli['postgres'])} samples/s "
            f"(psql `\\copy` of the same rows {k(baseline)})",
            f"issue 30: ≥ 250k: SQLite {verdict(cli['sqlite'] >= 250e3)}, PostgreSQL {verdict(cli['postgres'] >= 250e3)}")

    gcp = {b: load(os.path.join(http, b, "ingest_gcp.json"))["samples_per_s"] for b in backends}
    row("control-point ingest over HTTP",
        f"SQLite {k(gcp['sqlite'])}, PostgreSQL {k(gcp['postgres'])} points/s",
        "≥ 50k: " + ", ".join(f"{name} {verdict(gcp[b] >= 50e3)}" for b, name in
                              (("sqlite", "SQLite"), ("postgres", "PostgreSQL"))))

    curl = {(b, v): load(os.path.join(http, b, f"batch_{v}_curl.json"))["items_per_s"]
            for b in backends for v in ("full", "bare")}
    full = [curl[(b, "full")] for b in backends]
    bare = [curl[(b, "bare")] for b in backends]
    row("batch compensation, 100 000 items, JSON both ways, plain `curl` (lowest–highest of SQLite and PostgreSQL)",
        f"{spread(full, k)} items/s with quaternions given, {spread(bare, k)} with pair + t only",
        f"≥ 500k: {verdict(min(full + bare) >= 500e3)}")

    ratios = [target_ratios(http, b) for b in backends]
    ratios = [r for r in ratios if r]
    rps = [r["rps_ratio"] for r in ratios]
    p99 = [r["p99_ratio"] for r in ratios]
    met = all(r["met"] for r in ratios) and bool(ratios)
    row("single compensations at 64 connections, against a trivial axum handler",
        f"{spread(rps, lambda x: f'{x:.0%}')} of its throughput, p99 {spread(p99, lambda x: f'{x:.2f}×')}",
        f"≥ 50 %, ≤ 1.5×: {verdict(met)}")

    geolocate = [load(os.path.join(http, b, "geolocate.json"))["items_per_s"] for b in backends]
    row("geolocation over HTTP, 100 000 points", f"{spread(geolocate, k)} points/s",
        f"≥ 200k: {verdict(min(geolocate) >= 200e3)}")

    jobs = {b: load(os.path.join(http, b, "recalibration.json")) for b in backends}
    reads = {b: j["star_samples"] / j["phases_s"]["load"] for b, j in jobs.items()}
    wall = {b: j["wall_s"] for b, j in jobs.items()}
    points = spread([j["control_points"] or 0 for j in jobs.values()], lambda n: f"{n:,}".replace(",", " "))
    row("recalibration of one day through the job API, POST to `succeeded` (LFE and absolute fits, gates; "
        f"{points} control points)",
        f"SQLite {wall['sqlite']:.2f} s, PostgreSQL {wall['postgres']:.2f} s; reading the day "
        f"{reads['sqlite'] / 1e6:.2f} M and {reads['postgres'] / 1e6:.2f} M star samples/s",
        f"issue 15: ≤ 1.5 s: {verdict(max(wall.values()) <= 1.5)}; reads ≥ 1 M/s (SQLite: "
        f"{verdict(reads['sqlite'] >= 1e6)}), ≥ 2 M/s (PostgreSQL: {verdict(reads['postgres'] >= 2e6)})")

    text = open(os.path.join(figures, "lifecycle.txt"), encoding="utf-8").read()
    starts = dict(re.findall(r"job start, (SQLite|PostgreSQL)[^:]*: \d+ jobs, p50 \S+ ms, p99 (\S+) ms", text))
    if set(starts) != {"SQLite", "PostgreSQL"}:
        sys.exit(f"{figures}/lifecycle.txt: job start figures missing")
    row("job start, POST to the first status after `queued`, poll at 10 s",
        f"p99 SQLite {starts['SQLite']} ms (one process), PostgreSQL {starts['PostgreSQL']} ms "
        "(queued on one replica, run by another)",
        f"≤ 100 ms: {verdict(max(map(float, starts.values())) <= 100)}")

    return "\n".join(["| what | measured | target |", "|---|---|---|", *rows])


def main():
    if len(sys.argv) not in (2, 3):
        sys.exit(__doc__)
    generated = table(sys.argv[1])
    if len(sys.argv) == 2:
        print(generated)
        return
    readme = sys.argv[2]
    text = open(readme, encoding="utf-8").read()
    begin, end = text.find(BEGIN), text.find(END)
    if begin < 0 or end < begin:
        sys.exit(f"{readme}: the marker lines are missing")
    text = text[: begin + len(BEGIN)] + "\n" + generated + "\n" + text[end:]
    with open(readme, "w", encoding="utf-8") as fh:
        fh.write(text)


if __name__ == "__main__":
    main()
