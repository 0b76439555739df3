-- Star samples a second time, packed: one row per block of up to 4096 accepted samples of one
-- sensor, one UTC day and one batch, written by the ingest transaction beside the rows
-- (docs/storage.md, "Window reads"). A calibration reads a day as ~250 of these instead of
-- ~10^6 rows: the server's cost per row (deforming the tuple, formatting every field) is what
-- bounded the read at ~0.7-1.3 M samples/s. star_samples stays the table of record: it holds the
-- (sensor, t) key that makes duplicates "first one wins", and serves short reads.
--
-- payload: `samples` records of 41 bytes in t order, each t as int8send, qw, qx, qy, qz as
-- float8send (big-endian, as this migration's backfill builds them) and valid as one byte.
-- A block lies inside one UTC day, so retention deletes a day's blocks by t_first.
CREATE TABLE star_sample_blocks (
    t_first bigint   NOT NULL,
    t_last  bigint   NOT NULL CHECK (t_last >= t_first),
    batch   integer  NOT NULL,
    samples integer  NOT NULL CHECK (samples BETWEEN 1 AND 4096),
    sensor  smallint NOT NULL CHECK (sensor BETWEEN 1 AND 3),
    payload bytea    NOT NULL CHECK (octet_length(payload) = 41 * samples)
);
CREATE INDEX star_sample_blocks_by_t_first ON star_sample_blocks (t_first);
-- Packed floats do not compress: spare the ingest pglz's attempt.
ALTER TABLE star_sample_blocks ALTER COLUMN payload SET STORAGE EXTERNAL;

-- Blocks of the rows stored before this migration: per day partition, sensor and batch, in
-- t order, cut every 4096 samples.
INSERT INTO star_sample_blocks (t_first, t_last, batch, samples, sensor, payload)
SELECT min(t), max(t), batch, count(*), sensor,
       string_agg(int8send(t) || float8send(qw) || float8send(qx) || float8send(qy)
                  || float8send(qz) || CASE WHEN valid THEN '\x01'::bytea ELSE '\x00'::bytea END,
                  ''::bytea ORDER BY t)
FROM (
    SELECT s.*, (row_number() OVER (PARTITION BY tableoid, sensor, batch ORDER BY t) - 1) / 4096
               AS block, tableoid AS day_partition
    FROM star_samples s
) numbered
GROUP BY day_partition, sensor, batch, block;
