-- The SHA-256 of each batch's parsed content (storage/batch.rs), so that a re-sent batch_id
-- with the same content is a replay and with other content a 409 batch_conflict. Batches
-- stored before this migration have none and keep counting as replays.
ALTER TABLE batches ADD COLUMN digest bytea CHECK (octet_length(digest) = 32);
