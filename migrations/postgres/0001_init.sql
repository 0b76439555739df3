-- alfe on PostgreSQL: the production backend (see docs/storage.md for the full sizing plan).
--
-- SIZING AND THE PARTITIONING DECISION
-- The plan is 181 days x ~1 M star samples a day (three sensors at ~4 Hz), ~181 M rows.
-- A row of star_samples is 24 B of tuple header + 47 B of data padded to 48 (columns are
-- ordered widest first so nothing else pads) + a 4 B line pointer = 76 B, ~107 rows a page:
-- ~77 MB of heap a day. The key (sensor, t) needs a B-tree both for uniqueness and for
-- ON CONFLICT DO NOTHING: 24 B index tuples + 4 B line pointer at ~90 % fill, ~31 MB a day.
-- So ~108 MB a day, ~19.5 GB for 181 days.
--
-- star_samples is range-partitioned by UTC day on t (one partition per day, created on demand
-- by the ingest path), rather than one table with a BRIN index on t, because:
--  * the unique B-tree is needed anyway (BRIN cannot enforce a key), and partitioned it is
--    ~31 MB a day: the partition being filled stays in shared_buffers, so ingest speed does
--    not degrade as history grows, and a back-filled day touches only its own partition;
--  * retention is DROP TABLE of a day (instant, no DELETE of 1 M rows, no vacuum, no index
--    bloat), and a day can be detached, dumped or re-indexed on its own;
--  * a calibration window (a day) is a sequential scan of one or two pruned partitions;
--    BRIN would give the same only while rows stay physically in t order, which out-of-order
--    and back-filled batches break.
-- No DEFAULT partition: it would have to be scanned whenever a new day is attached.
-- orbit_samples (1 Hz at most, ~16 M rows over the plan) and everything else stay plain tables.
--
-- Times are TAI nanoseconds since 1900-01-01T00:00:00 TAI; ids are bigint identities that the
-- service hands out as decimal strings.

CREATE TABLE batches (
    kind        text    NOT NULL CHECK (kind IN ('star', 'orbit')),
    batch_id    text    NOT NULL,
    seq         integer GENERATED ALWAYS AS IDENTITY UNIQUE,
    samples     integer NOT NULL CHECK (samples >= 0),
    accepted    integer NOT NULL DEFAULT 0,
    duplicates  integer NOT NULL DEFAULT 0,
    received_at bigint  NOT NULL,
    PRIMARY KEY (kind, batch_id)
);

-- Column order is physical layout: 8-byte columns first, then int4, int2, bool (no padding).
-- `batch` is batches.seq, kept as provenance without a foreign key (a per-row FK check would
-- cost ingest throughput for nothing the ingest transaction does not already guarantee).
CREATE TABLE star_samples (
    t      bigint           NOT NULL,
    qw     double precision NOT NULL,
    qx     double precision NOT NULL,
    qy     double precision NOT NULL,
    qz     double precision NOT NULL,
    batch  integer          NOT NULL,
    sensor smallint         NOT NULL CHECK (sensor BETWEEN 1 AND 3),
    valid  boolean          NOT NULL,
    -- NaN compares greater than everything in PostgreSQL, so non-finite values fail here too.
    CONSTRAINT star_samples_unit_quaternion
        CHECK (abs(qw * qw + qx * qx + qy * qy + qz * qz - 1.0) < 1e-6),
    PRIMARY KEY (sensor, t)
) PARTITION BY RANGE (t);

-- Samples per UTC day and sensor, kept by the ingest transaction: coverage over the whole
-- retention reads 181 x 3 rows instead of counting 181 M. Dropping a day's partition deletes
-- its rows here too (docs/storage.md).
CREATE TABLE star_coverage (
    day     bigint   NOT NULL,
    sensor  smallint NOT NULL CHECK (sensor BETWEEN 1 AND 3),
    samples bigint   NOT NULL,
    valid   bigint   NOT NULL,
    PRIMARY KEY (day, sensor)
);

CREATE TABLE orbit_samples (
    t     bigint           PRIMARY KEY,
    x     double precision NOT NULL CHECK (abs(x) <= 1.7976931348623157e308),
    y     double precision NOT NULL CHECK (abs(y) <= 1.7976931348623157e308),
    z     double precision NOT NULL CHECK (abs(z) <= 1.7976931348623157e308),
    vx    double precision NOT NULL CHECK (abs(vx) <= 1.7976931348623157e308),
    vy    double precision NOT NULL CHECK (abs(vy) <= 1.7976931348623157e308),
    vz    double precision NOT NULL CHECK (abs(vz) <= 1.7976931348623157e308),
    batch integer          NOT NULL
);

CREATE TABLE installation_versions (
    id           bigint GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
    epoch        bigint NOT NULL,
    window_start bigint NOT NULL,
    window_end   bigint NOT NULL,
    ss1_qw double precision NOT NULL, ss1_qx double precision NOT NULL,
    ss1_qy double precision NOT NULL, ss1_qz double precision NOT NULL,
    ss2_qw double precision NOT NULL, ss2_qx double precision NOT NULL,
    ss2_qy double precision NOT NULL, ss2_qz double precision NOT NULL,
    ss3_qw double precision NOT NULL, ss3_qx double precision NOT NULL,
    ss3_qy double precision NOT NULL, ss3_qz double precision NOT NULL,
    ss1_correction_arcsec double precision NOT NULL,
    ss2_correction_arcsec double precision NOT NULL,
    ss3_correction_arcsec double precision NOT NULL,
    created_at   bigint NOT NULL
);
CREATE INDEX installation_versions_newest ON installation_versions (epoch DESC, created_at DESC, id DESC);

-- `json` (not jsonb) keeps the text exactly as the service serialised it, so a model reads
-- back bit for bit; nothing queries inside it.
CREATE TABLE model_versions (
    id                      bigint GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
    pair                    text   NOT NULL CHECK (pair IN ('ss12', 'ss13', 'ss23')),
    epoch                   bigint NOT NULL,
    window_start            bigint NOT NULL,
    window_end              bigint NOT NULL,
    segments                bigint NOT NULL CHECK (segments >= 0),
    harmonics               bigint NOT NULL CHECK (harmonics >= 0),
    family                  text   NOT NULL,
    model                   json   NOT NULL,
    residual_arcsec         json   NOT NULL,
    fourier                 json   NOT NULL,
    fourier_residual_arcsec json   NOT NULL,
    installation_id         bigint NOT NULL REFERENCES installation_versions (id),
    created_at              bigint NOT NULL
);
CREATE INDEX model_versions_newest ON model_versions (epoch DESC, created_at DESC, id DESC);
CREATE INDEX model_versions_pair_newest ON model_versions (pair, epoch DESC, created_at DESC, id DESC);
CREATE INDEX model_versions_installation ON model_versions (installation_id);

-- Jobs are claimed with FOR UPDATE SKIP LOCKED under a lease (lease_until, TAI ns), so
-- replicas sharing this database never run one job twice at once, and a crashed worker's job
-- is claimed again once its lease expires; attempts counts claims.
CREATE TABLE recalibration_jobs (
    id              bigint GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
    window_start    bigint  NOT NULL,
    window_end      bigint  NOT NULL,
    segments        bigint  NOT NULL CHECK (segments >= 0),
    harmonics       bigint  NOT NULL CHECK (harmonics >= 0),
    status          text    NOT NULL CHECK (status IN ('queued', 'running', 'succeeded', 'failed')),
    attempts        bigint  NOT NULL DEFAULT 0,
    worker          text,
    lease_until     bigint,
    installation_id bigint  REFERENCES installation_versions (id),
    model_ids       json    NOT NULL DEFAULT '[]',
    error           text,
    created_at      bigint  NOT NULL,
    updated_at      bigint  NOT NULL,
    CHECK (status <> 'running' OR (worker IS NOT NULL AND lease_until IS NOT NULL))
);
-- At most one pending job per identical request; enqueue's ON CONFLICT names this index.
CREATE UNIQUE INDEX recalibration_jobs_pending_request
    ON recalibration_jobs (window_start, window_end, segments, harmonics)
    WHERE status IN ('queued', 'running');
CREATE INDEX recalibration_jobs_claimable
    ON recalibration_jobs (id)
    WHERE status IN ('queued', 'running');
