-- alfe on SQLite: the embedded, zero-setup backend (see docs/storage.md).
--
-- Times are TAI nanoseconds since 1900-01-01T00:00:00 TAI (`Instant::tai_nanos`), so ordering
-- and differences are uniform across leap seconds; ids are integers the service hands out as
-- decimal strings. The schema matches migrations/postgres column for column.

-- One row per received batch. The key is (kind, batch_id) so that a production line may reuse
-- one id for the star and the orbit upload of the same pass; `seq` is the compact number the
-- samples carry as provenance.
CREATE TABLE batches (
    seq         INTEGER PRIMARY KEY AUTOINCREMENT,
    kind        TEXT    NOT NULL CHECK (kind IN ('star', 'orbit')),
    batch_id    TEXT    NOT NULL,
    samples     INTEGER NOT NULL CHECK (samples >= 0),
    accepted    INTEGER NOT NULL DEFAULT 0,
    duplicates  INTEGER NOT NULL DEFAULT 0,
    received_at INTEGER NOT NULL,
    UNIQUE (kind, batch_id)
);

-- Star-sensor samples, keyed by (sensor, t). WITHOUT ROWID makes the key the clustered
-- B-tree: no separate rowid and index, and each sensor's samples are contiguous in t, which is
-- what both the window reads and the interpolation look-ups scan. NaN binds as NULL in SQLite,
-- so NOT NULL also refuses non-finite values.
CREATE TABLE star_samples (
    sensor INTEGER NOT NULL CHECK (sensor BETWEEN 1 AND 3),
    t      INTEGER NOT NULL,
    qw     REAL    NOT NULL,
    qx     REAL    NOT NULL,
    qy     REAL    NOT NULL,
    qz     REAL    NOT NULL,
    valid  INTEGER NOT NULL CHECK (valid IN (0, 1)),
    batch  INTEGER NOT NULL,
    CHECK (abs(qw * qw + qx * qx + qy * qy + qz * qz - 1.0) < 1e-6),
    PRIMARY KEY (sensor, t)
) WITHOUT ROWID;

-- Samples per UTC day and sensor, kept by the ingest transaction so coverage over the whole
-- retention never counts the sample table. `day` is the TAI instant of the UTC midnight.
CREATE TABLE star_coverage (
    day     INTEGER NOT NULL,
    sensor  INTEGER NOT NULL CHECK (sensor BETWEEN 1 AND 3),
    samples INTEGER NOT NULL,
    valid   INTEGER NOT NULL,
    PRIMARY KEY (day, sensor)
) WITHOUT ROWID;

-- J2000 orbit state vectors keyed by t (the rowid itself).
CREATE TABLE orbit_samples (
    t     INTEGER PRIMARY KEY,
    x     REAL    NOT NULL CHECK (abs(x) <= 1.7976931348623157e308),
    y     REAL    NOT NULL CHECK (abs(y) <= 1.7976931348623157e308),
    z     REAL    NOT NULL CHECK (abs(z) <= 1.7976931348623157e308),
    vx    REAL    NOT NULL CHECK (abs(vx) <= 1.7976931348623157e308),
    vy    REAL    NOT NULL CHECK (abs(vy) <= 1.7976931348623157e308),
    vz    REAL    NOT NULL CHECK (abs(vz) <= 1.7976931348623157e308),
    batch INTEGER NOT NULL
);

-- On-orbit installation versions: q_body_from_sensor per sensor (Hamilton, scalar w) and the
-- correction from the ground value, arcsec. AUTOINCREMENT: an id is never reused, so a cached
-- version can't be confused with a later one.
CREATE TABLE installation_versions (
    id             INTEGER PRIMARY KEY AUTOINCREMENT,
    epoch          INTEGER NOT NULL,
    window_start   INTEGER NOT NULL,
    window_end     INTEGER NOT NULL,
    ss1_qw REAL NOT NULL, ss1_qx REAL NOT NULL, ss1_qy REAL NOT NULL, ss1_qz REAL NOT NULL,
    ss2_qw REAL NOT NULL, ss2_qx REAL NOT NULL, ss2_qy REAL NOT NULL, ss2_qz REAL NOT NULL,
    ss3_qw REAL NOT NULL, ss3_qx REAL NOT NULL, ss3_qy REAL NOT NULL, ss3_qz REAL NOT NULL,
    ss1_correction_arcsec REAL NOT NULL,
    ss2_correction_arcsec REAL NOT NULL,
    ss3_correction_arcsec REAL NOT NULL,
    created_at     INTEGER NOT NULL
);
CREATE INDEX installation_versions_newest ON installation_versions (epoch DESC, created_at DESC, id DESC);

-- Model versions of one pair. The models and residual statistics are the core's serde JSON,
-- stored as text exactly as serialised.
CREATE TABLE model_versions (
    id                      INTEGER PRIMARY KEY AUTOINCREMENT,
    pair                    TEXT    NOT NULL CHECK (pair IN ('ss12', 'ss13', 'ss23')),
    epoch                   INTEGER NOT NULL,
    window_start            INTEGER NOT NULL,
    window_end              INTEGER NOT NULL,
    segments                INTEGER NOT NULL CHECK (segments >= 0),
    harmonics               INTEGER NOT NULL CHECK (harmonics >= 0),
    family                  TEXT    NOT NULL,
    model                   TEXT    NOT NULL CHECK (json_valid(model)),
    residual_arcsec         TEXT    NOT NULL CHECK (json_valid(residual_arcsec)),
    fourier                 TEXT    NOT NULL CHECK (json_valid(fourier)),
    fourier_residual_arcsec TEXT    NOT NULL CHECK (json_valid(fourier_residual_arcsec)),
    installation_id         INTEGER NOT NULL REFERENCES installation_versions (id),
    created_at              INTEGER NOT NULL
);
CREATE INDEX model_versions_newest ON model_versions (epoch DESC, created_at DESC, id DESC);
CREATE INDEX model_versions_pair_newest ON model_versions (pair, epoch DESC, created_at DESC, id DESC);
CREATE INDEX model_versions_installation ON model_versions (installation_id);

-- Recalibration jobs. A job is queued, then running under a worker's lease, then succeeded or
-- failed; `attempts` counts claims, so a job whose workers keep dying is given up.
CREATE TABLE recalibration_jobs (
    id              INTEGER PRIMARY KEY AUTOINCREMENT,
    window_start    INTEGER NOT NULL,
    window_end      INTEGER NOT NULL,
    segments        INTEGER NOT NULL CHECK (segments >= 0),
    harmonics       INTEGER NOT NULL CHECK (harmonics >= 0),
    status          TEXT    NOT NULL CHECK (status IN ('queued', 'running', 'succeeded', 'failed')),
    attempts        INTEGER NOT NULL DEFAULT 0,
    worker          TEXT,
    lease_until     INTEGER,
    installation_id INTEGER REFERENCES installation_versions (id),
    model_ids       TEXT    NOT NULL DEFAULT '[]' CHECK (json_valid(model_ids)),
    error           TEXT,
    created_at      INTEGER NOT NULL,
    updated_at      INTEGER NOT NULL,
    CHECK (status <> 'running' OR (worker IS NOT NULL AND lease_until IS NOT NULL))
);
-- At most one pending job per identical request: enqueue answers the pending one.
CREATE UNIQUE INDEX recalibration_jobs_pending_request
    ON recalibration_jobs (window_start, window_end, segments, harmonics)
    WHERE status IN ('queued', 'running');
CREATE INDEX recalibration_jobs_claimable
    ON recalibration_jobs (id)
    WHERE status IN ('queued', 'running');
