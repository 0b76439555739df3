#!/usr/bin/env python3
"""Generate the frame fixtures that tests/it/frames_erfa.rs checks alfe against.

    pip install pyerfa astropy-iers-data    # both from PyPI
    python3 scripts/gen_frame_fixtures.py [--refresh-eop]

Writes tests/fixtures/c2t06a.json: for ~30 UTC instants in 2021-2023 (most at non-integer
seconds), ERFA's celestial-to-terrestrial matrix `erfa.c2t06a(tta, ttb, uta, utb, xp, yp)`
(IAU 2006/2000A, IERS Conventions 2010 ch. 5) twice:

* without EOP: UT1 = UTC, xp = yp = 0 (what alfe does when no EOP are loaded);
* with EOP: UT1 - UTC and the pole interpolated from tests/fixtures/finals2000A_2021_2023.txt.

The time scales are ERFA's own (dtf2d, utctai, taitt, utcut1, dat), independent of alfe's.
The EOP interpolation is reimplemented here the way src/domain/eop.rs documents it (Bulletin B
columns where present, else A; four-point Lagrange on a TAI axis of UT1 - TAI, window shifted
inward at the table's ends), and its results are written beside each row so the Rust test can
check its own interpolation and, separately, the matrix for the very same inputs.

--refresh-eop re-extracts the EOP fixtures from the finals2000A.all that the astropy-iers-data
package ships (the IERS Rapid Service/Prediction Center's file, as distributed by astropy):
2020-12-30 .. 2024-01-02 into finals2000A_2021_2023.txt, and 2016-12-25 .. 2017-01-07 (the
leap second of 2016-12-31) into finals2000A_2016_leap.txt. Lines are copied verbatim.
"""

import argparse
import json
import math
import os
import random
import sys

import erfa

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
FIXTURES = os.path.join(ROOT, "tests", "fixtures")
EOP_FILE = os.path.join(FIXTURES, "finals2000A_2021_2023.txt")
LEAP_FILE = os.path.join(FIXTURES, "finals2000A_2016_leap.txt")
OUT_FILE = os.path.join(FIXTURES, "c2t06a.json")


def refresh_eop():
    import astropy_iers_data

    src = os.path.join(os.path.dirname(astropy_iers_data.__file__), "data", "finals2000A.all")
    with open(src) as f:
        lines = f.read().splitlines(keepends=True)
    for path, lo, hi in [(EOP_FILE, 59213, 60311), (LEAP_FILE, 57747, 57760)]:
        with open(path, "w") as out:
            for line in lines:
                mjd = float(line[7:15])
                if lo <= mjd <= hi:
                    out.write(line)
    print(f"EOP extracted from {src} (astropy-iers-data {astropy_iers_data.__version__})")


def field(line, a, b):
    """1-based inclusive columns, stripped; '' where the line is short or blank."""
    return line[a - 1 : b].strip()


def parse_finals(path):
    rows = []
    with open(path) as f:
        for line in f:
            line = line.rstrip("\r\n")
            if not line.strip():
                continue
            mjd = float(field(line, 8, 15))
            xb, yb, ub = field(line, 135, 144), field(line, 145, 154), field(line, 155, 165)
            if xb and yb and ub:
                x, y, u = float(xb), float(yb), float(ub)
            else:
                ua = field(line, 59, 68)
                if not ua:
                    continue
                x, y, u = float(field(line, 19, 27)), float(field(line, 38, 46)), float(ua)
            lod = field(line, 80, 86)
            rows.append(
                {"mjd": mjd, "x": x, "y": y, "dut1": u, "lod": float(lod) if lod else None}
            )
    # Nodes on a TAI axis (two-part JD) with UT1 - TAI, continuous across leap seconds.
    for r in rows:
        r["tai"] = erfa.utctai(2400000.5, r["mjd"])
        iy, im, iday, fd = erfa.jd2cal(2400000.5, r["mjd"])
        r["ut1_tai"] = r["dut1"] - erfa.dat(iy, im, iday, fd)
    return rows


def days_between(a, b):
    """b - a in days for two-part JDs."""
    return (b[0] - a[0]) + (b[1] - a[1])


def interpolate(rows, tai, dat_now):
    n = len(rows)
    if days_between(rows[0]["tai"], tai) < 0 or days_between(tai, rows[-1]["tai"]) < 0:
        raise ValueError("outside the EOP table")
    i = 0
    while i + 2 < n and days_between(rows[i + 1]["tai"], tai) >= 0:
        i += 1
    lo = min(max(i - 1, 0), n - 4)
    window = range(lo, lo + 4)
    origin = rows[i]["tai"]
    xs = [days_between(origin, rows[k]["tai"]) for k in window]
    xq = days_between(origin, tai)
    w = []
    for j in range(4):
        p = 1.0
        for k in range(4):
            if k != j:
                p *= (xq - xs[k]) / (xs[j] - xs[k])
        w.append(p)

    def mix(key):
        return sum(wj * rows[k][key] for wj, k in zip(w, window))

    return {
        "x_arcsec": mix("x"),
        "y_arcsec": mix("y"),
        "ut1_minus_utc_s": mix("ut1_tai") + dat_now,
    }


def rfc3339(y, mo, d, h, mi, s, ns):
    text = f"{y:04d}-{mo:02d}-{d:02d}T{h:02d}:{mi:02d}:{s:02d}"
    if ns:
        text += "." + f"{ns:09d}".rstrip("0")
    return text + "Z"


def instants():
    """Fixed edge cases, then seeded random instants over 2021-2023 at nanosecond fractions."""
    out = [
        (2021, 1, 1, 0, 0, 0, 500_000_000),
        (2021, 6, 30, 23, 59, 59, 999_999_999),
        (2022, 1, 1, 0, 0, 0, 0),
        (2022, 1, 2, 3, 46, 10, 234_000_000),  # CONTRACT.md's example time
        (2023, 12, 31, 23, 59, 59, 750_000_000),
    ]
    rng = random.Random(20210101)
    start = erfa.cal2jd(2021, 1, 1)[1]
    end = erfa.cal2jd(2024, 1, 1)[1]
    while len(out) < 30:
        mjd = rng.randrange(int(start), int(end))
        y, mo, d, _ = erfa.jd2cal(2400000.5, mjd)
        out.append(
            (
                int(y),
                int(mo),
                int(d),
                rng.randrange(24),
                rng.randrange(60),
                rng.randrange(60),
                rng.randrange(1_000_000_000),
            )
        )
    return out


def matrix(m):
    return [[float(v) for v in row] for row in m]


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--refresh-eop", action="store_true", help="re-extract the EOP fixtures")
    args = parser.parse_args()
    if args.refresh_eop:
        refresh_eop()
    rows = parse_finals(EOP_FILE)
    cases = []
    for y, mo, d, h, mi, s, ns in instants():
        utc = erfa.dtf2d("UTC", y, mo, d, h, mi, s + ns * 1e-9)
        tai = erfa.utctai(*utc)
        tt = erfa.taitt(*tai)
        fd = (h * 3600 + mi * 60 + s + ns * 1e-9) / 86400.0
        dat = erfa.dat(y, mo, d, fd)
        eop = interpolate(rows, tai, dat)
        ut1 = erfa.utcut1(*utc, eop["ut1_minus_utc_s"])
        xp = eop["x_arcsec"] * erfa.DAS2R
        yp = eop["y_arcsec"] * erfa.DAS2R
        cases.append(
            {
                "t": rfc3339(y, mo, d, h, mi, s, ns),
                "tt_jd": [float(tt[0]), float(tt[1])],
                "utc_jd": [float(utc[0]), float(utc[1])],
                "tai_minus_utc_s": float(dat),
                "eop": eop,
                "ut1_jd_eop": [float(ut1[0]), float(ut1[1])],
                "c2t_no_eop": matrix(erfa.c2t06a(*tt, *utc, 0.0, 0.0)),
                "c2t_eop": matrix(erfa.c2t06a(*tt, *ut1, xp, yp)),
            }
        )
    doc = {
        "generator": "scripts/gen_frame_fixtures.py",
        "reference": f"pyerfa {erfa.__version__} (ERFA {erfa.version.erfa_version}), c2t06a",
        "eop_file": "tests/fixtures/finals2000A_2021_2023.txt",
        "eop_interpolation": "4-point Lagrange of UT1-TAI, x, y on a TAI axis; Bulletin B else A",
        "matrix_convention": "row-major rc2t: v_itrs = rc2t . v_gcrs (R_wgs84_from_j2000)",
        "cases": cases,
    }
    with open(OUT_FILE, "w") as f:
        json.dump(doc, f, indent=1)
        f.write("\n")
    print(f"wrote {len(cases)} cases to {os.path.relpath(OUT_FILE, ROOT)}", file=sys.stderr)
    assert all(math.isfinite(v) for c in cases for r in c["c2t_eop"] for v in r)


if __name__ == "__main__":
    main()
