//! A batch as the store receives it: its client-chosen id, its samples, and a digest of
//! its content, so that a re-sent id is told apart from a reused one.
//!
//! CONTRACT: re-sending a stored `batch_id` is a replay. A client that reuses an id for
//! other samples would otherwise lose them without a word, so the store keeps the digest
//! of each batch's content and answers a different content under a stored id with
//! [`StoreError::BatchConflict`](super::StoreError::BatchConflict) (HTTP 409), storing
//! nothing.
//!
//! CONTRACT, per sample: a key stored with the same values is a duplicate (the same pass
//! downlinked twice); with other values it is a conflict ([`StoreError::SampleConflict`],
//! HTTP 409), and the batch stores nothing. [`conflicts`] makes that comparison once the
//! backend knows some keys were there already.

use std::collections::HashMap;
use std::collections::hash_map::Entry;
use std::hash::Hash;

use sha2::{Digest as _, Sha256};

use super::{IngestOutcome, StoreError};
use crate::domain::control_points::ControlPoint;
use crate::domain::{OrbitSample, StarSample};

/// SHA-256 of a batch's samples, in the order sent, after parsing: the same samples
/// written with other JSON spellings (whitespace, number formats, time zones) digest
/// alike, while any changed, added, removed or reordered sample changes it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct BatchDigest([u8; 32]);

/// What a batch's samples contribute to its digest.
pub trait BatchContent {
    /// Tells kinds and frames apart, so that equal numbers meant differently differ.
    const TAG: &'static [u8];
    fn digest_into(&self, hasher: &mut Sha256);
}

impl BatchContent for StarSample {
    const TAG: &'static [u8] = b"alfe star v1";
    fn digest_into(&self, hasher: &mut Sha256) {
        let q = self.q_j2000_from_sensor.quaternion();
        hasher.update([self.sensor.index() as u8, u8::from(self.valid)]);
        hasher.update(self.t.tai_nanos().to_le_bytes());
        for c in [q.w, q.i, q.j, q.k] {
            hasher.update(canonical(c));
        }
    }
}

impl BatchContent for OrbitSample {
    const TAG: &'static [u8] = b"alfe orbit J2000 v1";
    fn digest_into(&self, hasher: &mut Sha256) {
        hasher.update(self.t.tai_nanos().to_le_bytes());
        for c in self.position_m.iter().chain(self.velocity_mps.iter()) {
            hasher.update(canonical(*c));
        }
    }
}

impl BatchContent for ControlPoint {
    const TAG: &'static [u8] = b"alfe control point v1";
    fn digest_into(&self, hasher: &mut Sha256) {
        let id = self.image_id.as_str().as_bytes();
        hasher.update((id.len() as u64).to_le_bytes());
        hasher.update(id);
        hasher.update(self.pair.as_str().as_bytes());
        hasher.update(self.t.tai_nanos().to_le_bytes());
        for c in [
            self.sample,
            self.ground.lat_deg,
            self.ground.lon_deg,
            self.ground.height_m,
            self.sigma_m,
        ] {
            hasher.update(canonical(c));
        }
    }
}

/// `-0.0` and `0.0` are one number in JSON's sense: both digest as `0.0`.
fn canonical(c: f64) -> [u8; 8] {
    (c + 0.0).to_le_bytes()
}

impl BatchDigest {
    /// The digest of `samples` as stored (their own kind's tag).
    pub fn of<S: BatchContent>(samples: &[S]) -> Self {
        Self::tagged(S::TAG, samples)
    }

    /// The digest of `samples` as received under `tag`: for a batch the service converts
    /// before storing (WGS84 orbits), so that a re-send digests alike even when the
    /// conversion it would get has changed since (new Earth orientation parameters).
    pub fn tagged<S: BatchContent>(tag: &[u8], samples: &[S]) -> Self {
        let mut hasher = Sha256::new();
        hasher.update((tag.len() as u64).to_le_bytes());
        hasher.update(tag);
        hasher.update((samples.len() as u64).to_le_bytes());
        for sample in samples {
            sample.digest_into(&mut hasher);
        }
        Self(hasher.finalize().into())
    }

    pub fn as_bytes(&self) -> &[u8; 32] {
        &self.0
    }

    /// From stored bytes; `None` when they are not a digest (a batch stored before
    /// digests were kept has none).
    pub fn from_stored(bytes: &[u8]) -> Option<Self> {
        bytes.try_into().ok().map(Self)
    }
}

/// A batch to store, all or nothing.
#[derive(Debug, Clone, Copy)]
pub struct Batch<'a, S> {
    pub id: &'a str,
    pub digest: BatchDigest,
    pub samples: &'a [S],
}

impl<'a, S: BatchContent> Batch<'a, S> {
    /// A batch stored as received: its digest is that of `samples`.
    pub fn new(id: &'a str, samples: &'a [S]) -> Self {
        Self {
            id,
            digest: BatchDigest::of(samples),
            samples,
        }
    }
}

impl<'a, S> Batch<'a, S> {
    /// A batch whose samples were converted from what was received, `digest` being the
    /// received content's.
    pub fn converted(id: &'a str, digest: BatchDigest, samples: &'a [S]) -> Self {
        Self {
            id,
            digest,
            samples,
        }
    }
}

/// The answer to a replay: nothing stored.
pub(super) const REPLAYED: IngestOutcome = IngestOutcome {
    accepted: 0,
    duplicates: 0,
    replayed: true,
};

/// For a batch whose id is already stored with `stored` as its digest: `Ok` for a replay,
/// the conflict otherwise. An id stored before digests were kept (`None`) cannot be told
/// apart and counts as a replay.
pub(super) fn check_replay<S>(
    batch: &Batch<'_, S>,
    stored: Option<&[u8]>,
) -> Result<(), StoreError> {
    match stored.and_then(BatchDigest::from_stored) {
        Some(stored) if stored != batch.digest => {
            Err(StoreError::BatchConflict(batch.id.to_owned()))
        }
        _ => Ok(()),
    }
}

/// A sample's key in the store, and the values stored under it.
pub trait Keyed {
    type Key<'a>: Eq + Hash
    where
        Self: 'a;
    fn key(&self) -> Self::Key<'_>;
    /// The first field whose value differs from `other`'s (a sample of the same key), if
    /// any. Numbers compare with `==`: equal to the bit, except that `-0.0` and `0.0` are
    /// one number, as in the digest; NaN never passes validation.
    fn differing_field(&self, other: &Self) -> Option<&'static str>;
}

impl Keyed for StarSample {
    type Key<'a> = (crate::domain::Sensor, crate::domain::Instant);
    fn key(&self) -> Self::Key<'_> {
        (self.sensor, self.t)
    }
    fn differing_field(&self, other: &Self) -> Option<&'static str> {
        if self.q_j2000_from_sensor.quaternion().coords
            != other.q_j2000_from_sensor.quaternion().coords
        {
            Some("q_j2000_from_sensor")
        } else if self.valid != other.valid {
            Some("valid")
        } else {
            None
        }
    }
}

impl Keyed for OrbitSample {
    type Key<'a> = crate::domain::Instant;
    fn key(&self) -> Self::Key<'_> {
        self.t
    }
    fn differing_field(&self, other: &Self) -> Option<&'static str> {
        if self.position_m != other.position_m {
            Some("position_m")
        } else if self.velocity_mps != other.velocity_mps {
            Some("velocity_mps")
        } else {
            None
        }
    }
}

impl Keyed for ControlPoint {
    /// `(image_id, t, sample)`, the sample by its bits with `-0.0` as `0.0`.
    type Key<'a> = (&'a str, crate::domain::Instant, u64);
    fn key(&self) -> Self::Key<'_> {
        (
            self.image_id.as_str(),
            self.t,
            (self.sample + 0.0).to_bits(),
        )
    }
    fn differing_field(&self, other: &Self) -> Option<&'static str> {
        [
            ("pair", self.pair == other.pair),
            ("lat_deg", self.ground.lat_deg == other.ground.lat_deg),
            ("lon_deg", self.ground.lon_deg == other.ground.lon_deg),
            ("height_m", self.ground.height_m == other.ground.height_m),
            ("sigma_m", self.sigma_m == other.sigma_m),
        ]
        .into_iter()
        .find_map(|(field, same)| (!same).then_some(field))
    }
}

/// One sample of a batch whose key is held with other values.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SampleConflict {
    /// Its index in the batch as sent.
    pub index: usize,
    /// The first field that differs.
    pub field: &'static str,
    /// Who holds the key: the store (`None`), or an earlier sample of the same batch.
    pub earlier: Option<usize>,
}

/// Every sample of `batch` whose key is in `stored` (rows other batches wrote) or earlier in
/// the batch with other values, in batch order. Backends call it only when the ingest found
/// duplicates, so a batch of new samples never pays for the comparison.
pub(super) fn conflicts<'a, S: Keyed>(batch: &'a [S], stored: &'a [S]) -> Vec<SampleConflict> {
    let mut holders: HashMap<S::Key<'a>, (Option<usize>, &'a S)> =
        stored.iter().map(|s| (s.key(), (None, s))).collect();
    let mut found = Vec::new();
    for (index, sample) in batch.iter().enumerate() {
        match holders.entry(sample.key()) {
            Entry::Occupied(held) => {
                let (earlier, holder) = *held.get();
                if let Some(field) = sample.differing_field(holder) {
                    found.push(SampleConflict {
                        index,
                        field,
                        earlier,
                    });
                }
            }
            Entry::Vacant(free) => {
                free.insert((Some(index), sample));
            }
        }
    }
    found
}

/// `Err(SampleConflict)` when [`conflicts`] finds any.
pub(super) fn refuse_conflicts<S: Keyed>(batch: &[S], stored: &[S]) -> Result<(), StoreError> {
    let found = conflicts(batch, stored);
    if found.is_empty() {
        Ok(())
    } else {
        Err(StoreError::SampleConflict(found))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::{Instant, Sensor};
    use nalgebra::{UnitQuaternion, Vector3};

    fn star(t_s: f64, valid: bool) -> StarSample {
        StarSample {
            sensor: Sensor::Ss2,
            t: Instant::from_tai_nanos(0).plus_seconds(t_s),
            q_j2000_from_sensor: UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3),
            valid,
        }
    }

    #[test]
    fn a_digest_changes_with_any_sample_and_with_order() {
        let batch = [star(0.0, true), star(0.25, true)];
        let base = BatchDigest::of(&batch);
        assert_eq!(base, BatchDigest::of(&batch.clone()));
        assert_ne!(base, BatchDigest::of(&[batch[1], batch[0]]));
        assert_ne!(base, BatchDigest::of(&[batch[0], star(0.25, false)]));
        assert_ne!(base, BatchDigest::of(&batch[..1]));
        let mut signed_zero = batch;
        signed_zero[0].q_j2000_from_sensor =
            UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(1.0, -0.0, 0.0, 0.0));
        let mut zero = batch;
        zero[0].q_j2000_from_sensor = UnitQuaternion::identity();
        assert_eq!(BatchDigest::of(&signed_zero), BatchDigest::of(&zero));
        let mut moved = batch;
        moved[1].t = moved[1].t.plus_seconds(1e-9);
        assert_ne!(base, BatchDigest::of(&moved));
    }

    #[test]
    fn kinds_and_frames_digest_apart() {
        let orbit = [OrbitSample {
            t: Instant::from_tai_nanos(0),
            position_m: Vector3::new(7.0e6, 0.0, 0.0),
            velocity_mps: Vector3::new(0.0, 7.5e3, 0.0),
        }];
        assert_ne!(
            BatchDigest::of(&orbit),
            BatchDigest::tagged(b"alfe orbit WGS84 v1", &orbit)
        );
        assert_ne!(
            BatchDigest::of::<StarSample>(&[]),
            BatchDigest::of::<OrbitSample>(&[])
        );
    }

    #[test]
    fn an_id_stored_without_a_digest_is_a_replay() {
        let samples = [star(0.0, true)];
        let batch = Batch::new("b", &samples);
        let other = BatchDigest::of(&[star(1.0, true)]);
        assert!(check_replay(&batch, None).is_ok());
        assert!(check_replay(&batch, Some(batch.digest.as_bytes())).is_ok());
        assert!(matches!(
            check_replay(&batch, Some(other.as_bytes())),
            Err(StoreError::BatchConflict(id)) if id == "b"
        ));
    }
}
