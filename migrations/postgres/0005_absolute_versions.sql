-- Absolute-correction versions (CONTRACT "Ground control points and the absolute correction"):
-- R_ABS(u) fitted by a recalibration job on the control points of [window_start, window_end),
-- stored in the job's transaction beside its installation and model versions. `correction` is
-- the core's serde JSON (spline control values and covered arcs); `detail` (every point's and
-- image's residual) is read only when one version is asked for.
CREATE TABLE absolute_versions (
    id              bigint GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
    epoch           bigint NOT NULL,
    window_start    bigint NOT NULL,
    window_end      bigint NOT NULL,
    summary         json   NOT NULL,
    correction      json   NOT NULL,
    detail          json   NOT NULL,
    installation_id bigint NOT NULL REFERENCES installation_versions (id),
    created_at      bigint NOT NULL
);
CREATE INDEX absolute_versions_newest ON absolute_versions (epoch DESC, created_at DESC, id DESC);

-- A job may be asked not to fit one (`"absolute": false`); what it did is kept with it.
ALTER TABLE recalibration_jobs ADD COLUMN absolute boolean NOT NULL DEFAULT true;
ALTER TABLE recalibration_jobs ADD COLUMN absolute_version bigint REFERENCES absolute_versions (id);
ALTER TABLE recalibration_jobs ADD COLUMN absolute_skipped text;
-- Two requests that differ only in `absolute` are different jobs.
DROP INDEX recalibration_jobs_pending_request;
CREATE UNIQUE INDEX recalibration_jobs_pending_request
    ON recalibration_jobs (window_start, window_end, segments, harmonics, absolute)
    WHERE status IN ('queued', 'running');
