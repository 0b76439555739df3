//! A batch as the store receives it: its client-chosen id, its samples, and a digest of
//! its content, so that a re-sent id is told apart from a reused one.
//!
//! CONTRACT: re-sending a stored `batch_id` is a replay. A client that reuses an id for
//! other samples would otherwise lose them without a word, so the store keeps the digest
//! of each batch's content and answers a different content under a stored id with
//! [`StoreError::BatchConflict`](super::StoreError::BatchConflict) (HTTP 409), storing
//! nothing.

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
