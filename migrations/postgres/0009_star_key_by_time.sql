-- The key of star_samples becomes (t, sensor) instead of (sensor, t): the same rows, the same
-- uniqueness, another index order. A batch's samples are later than what is stored, so in
-- (t, sensor) order every key lands on the index's rightmost leaf, which PostgreSQL appends to
-- without descending the tree; under (sensor, t) two of the three sensors' keys went into the
-- middle of the day's index. By hand on the 2-core machine, 10 000 rows into a 300 000-row
-- table: 32 ms with (sensor, t), 22 ms with (t, sensor), 13 ms with no index at all
-- (docs/storage.md, "Ingest"). Reads by a range of t (every read alfe makes, all sensors at
-- once) use the new key directly.
--
-- Upgrading rebuilds the key of every stored day partition, in this migration's transaction
-- (1.3 s for two days of 1 M samples each, by hand here: about 2 minutes for the 181-day
-- plan); no stored value changes.
ALTER TABLE star_samples DROP CONSTRAINT star_samples_pkey;
ALTER TABLE star_samples ADD PRIMARY KEY (t, sensor);
