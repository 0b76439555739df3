-- Ground control points (CONTRACT "Ground control points and the absolute correction"): a pixel
-- `(image_id, t, sample)` of an image taken in attitude mode `pair`, and the WGS84 position the
-- reference imagery gives it, with its accuracy sigma_m. The schema matches
-- migrations/sqlite/0004_control_points.sql column for column. Points are few (thousands a
-- day, against a million star samples): a plain table.

-- One row per received batch, as `batches` keeps them for telemetry; control-point batch ids
-- are a namespace of their own. `seq` is the provenance number the points carry.
CREATE TABLE control_point_batches (
    batch_id    text    PRIMARY KEY,
    seq         integer GENERATED ALWAYS AS IDENTITY UNIQUE,
    points      integer NOT NULL CHECK (points >= 0),
    accepted    integer NOT NULL DEFAULT 0,
    duplicates  integer NOT NULL DEFAULT 0,
    received_at bigint  NOT NULL,
    digest      bytea   NOT NULL CHECK (octet_length(digest) = 32)
);

-- Keyed by (image_id, t, sample): a point sent again is a duplicate. image_id sorts by its
-- bytes (COLLATE "C"), as the service orders points, whatever the database's locale. `day` is
-- the TAI instant of the UTC midnight starting the day of `t` (computed by the service, which
-- knows the leap seconds), for the per-day summary. NaN compares greater than everything in
-- PostgreSQL, so the range checks refuse it as they refuse infinities.
CREATE TABLE control_points (
    t        bigint           NOT NULL,
    sample   double precision NOT NULL CHECK (abs(sample) <= 1.7976931348623157e308),
    day      bigint           NOT NULL,
    lat_deg  double precision NOT NULL CHECK (lat_deg BETWEEN -90 AND 90),
    lon_deg  double precision NOT NULL CHECK (lon_deg BETWEEN -180 AND 360),
    height_m double precision NOT NULL CHECK (abs(height_m) <= 1.7976931348623157e308),
    sigma_m  double precision NOT NULL CHECK (sigma_m > 0 AND sigma_m <= 1.7976931348623157e308),
    batch    integer          NOT NULL,
    image_id text COLLATE "C" NOT NULL CHECK (image_id <> ''),
    pair     text             NOT NULL CHECK (pair IN ('ss12', 'ss13', 'ss23')),
    PRIMARY KEY (image_id, t, sample)
);
-- Window reads (a fit's days of points) and the summary scan t.
CREATE INDEX control_points_t ON control_points (t);
