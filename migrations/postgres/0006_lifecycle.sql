-- Version lifecycle (CONTRACT "Reproducible answers"): every version has a status and the
-- quality gates' results; `version_events` logs every status change and is what `as_of`
-- reads. Versions stored before this migration were served, so they are active.
ALTER TABLE installation_versions ADD COLUMN status text NOT NULL DEFAULT 'active'
    CHECK (status IN ('candidate', 'active', 'rejected', 'retired'));
ALTER TABLE installation_versions ADD COLUMN checks json NOT NULL DEFAULT '[]';
ALTER TABLE model_versions ADD COLUMN status text NOT NULL DEFAULT 'active'
    CHECK (status IN ('candidate', 'active', 'rejected', 'retired'));
ALTER TABLE model_versions ADD COLUMN checks json NOT NULL DEFAULT '[]';
ALTER TABLE absolute_versions ADD COLUMN status text NOT NULL DEFAULT 'active'
    CHECK (status IN ('candidate', 'active', 'rejected', 'retired'));
ALTER TABLE absolute_versions ADD COLUMN checks json NOT NULL DEFAULT '[]';

-- Append-only: what changed, when, by which route and why.
CREATE TABLE version_events (
    id          bigint GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
    at          bigint NOT NULL,
    kind        text   NOT NULL CHECK (kind IN ('installation', 'model', 'absolute')),
    version     bigint NOT NULL,
    from_status text CHECK (from_status IN ('candidate', 'active', 'rejected', 'retired')),
    to_status   text   NOT NULL CHECK (to_status IN ('candidate', 'active', 'rejected', 'retired')),
    route       text   NOT NULL,
    reason      text   NOT NULL
);
CREATE INDEX version_events_of_version ON version_events (kind, version, at);

INSERT INTO version_events (at, kind, version, from_status, to_status, route, reason)
SELECT created_at, 'installation', id, NULL, 'active', 'migration 0006', 'stored before version statuses existed'
FROM installation_versions;
INSERT INTO version_events (at, kind, version, from_status, to_status, route, reason)
SELECT created_at, 'model', id, NULL, 'active', 'migration 0006', 'stored before version statuses existed'
FROM model_versions;
INSERT INTO version_events (at, kind, version, from_status, to_status, route, reason)
SELECT created_at, 'absolute', id, NULL, 'active', 'migration 0006', 'stored before version statuses existed'
FROM absolute_versions;
