-- Earth orientation parameters, one row per tabulated UTC day (IERS finals2000A):
-- a few thousand rows at most, so a plain table keyed by MJD.
CREATE TABLE eop (
    mjd DOUBLE PRECISION PRIMARY KEY,
    x_arcsec DOUBLE PRECISION NOT NULL,
    y_arcsec DOUBLE PRECISION NOT NULL,
    ut1_minus_utc_s DOUBLE PRECISION NOT NULL,
    lod_ms DOUBLE PRECISION,
    loaded_at BIGINT NOT NULL
);
