-- Earth orientation parameters, one row per tabulated UTC day (IERS finals2000A).
CREATE TABLE eop (
    mjd REAL PRIMARY KEY,
    x_arcsec REAL NOT NULL,
    y_arcsec REAL NOT NULL,
    ut1_minus_utc_s REAL NOT NULL,
    lod_ms REAL,
    loaded_at INTEGER NOT NULL
);
