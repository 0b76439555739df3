-- An absolute version's per-point residuals, packed: 45 bytes a point (t as TAI ns, sample,
-- u, image index, x and y residual, outlier; little-endian, storage/absolute.rs) instead of
-- ~175 bytes of JSON a point in `detail`, which for the 105 600 points of three days of
-- control points made the version's insert a quarter of a second. `detail` keeps the images;
-- versions stored before this migration keep their points there (detail_points NULL).
ALTER TABLE absolute_versions ADD COLUMN detail_points bytea
    CHECK (octet_length(detail_points) % 45 = 0);
