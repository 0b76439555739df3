-- Ground control points (CONTRACT "Ground control points and the absolute correction"): a pixel
-- `(image_id, t, sample)` of an image taken in attitude mode `pair`, and the WGS84 position the
-- reference imagery gives it, with its accuracy sigma_m. The schema matches
-- migrations/postgres/0004_control_points.sql column for column.

-- One row per received batch, as `batches` keeps them for telemetry; control-point batch ids
-- are a namespace of their own. `seq` is the provenance number the points carry.
CREATE TABLE control_point_batches (
    seq         INTEGER PRIMARY KEY AUTOINCREMENT,
    batch_id    TEXT    NOT NULL UNIQUE,
    points      INTEGER NOT NULL CHECK (points >= 0),
    accepted    INTEGER NOT NULL DEFAULT 0,
    duplicates  INTEGER NOT NULL DEFAULT 0,
    received_at INTEGER NOT NULL,
    digest      BLOB    NOT NULL CHECK (length(digest) = 32)
);

-- Keyed by (image_id, t, sample): a point sent again is a duplicate. `day` is the TAI instant of
-- the UTC midnight starting the day of `t` (computed by the service, which knows the leap
-- seconds), for the per-day summary. NaN binds as NULL in SQLite, so NOT NULL refuses it; the
-- range checks refuse infinities.
CREATE TABLE control_points (
    image_id TEXT    NOT NULL CHECK (image_id <> ''),
    t        INTEGER NOT NULL,
    sample   REAL    NOT NULL CHECK (abs(sample) <= 1.7976931348623157e308),
    pair     TEXT    NOT NULL CHECK (pair IN ('ss12', 'ss13', 'ss23')),
    day      INTEGER NOT NULL,
    lat_deg  REAL    NOT NULL CHECK (lat_deg BETWEEN -90 AND 90),
    lon_deg  REAL    NOT NULL CHECK (lon_deg BETWEEN -180 AND 360),
    height_m REAL    NOT NULL CHECK (abs(height_m) <= 1.7976931348623157e308),
    sigma_m  REAL    NOT NULL CHECK (sigma_m > 0 AND sigma_m <= 1.7976931348623157e308),
    batch    INTEGER NOT NULL,
    PRIMARY KEY (image_id, t, sample)
) WITHOUT ROWID;
-- Window reads (a fit's days of points) and the summary scan t.
CREATE INDEX control_points_t ON control_points (t);
