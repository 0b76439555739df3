//! Simulated images and their ground control points (issue 13).
//!
//! An optical satellite images on its sunlit pass, here the descending one: a few images
//! per pass at latitudes spread over a band (jittered per pass, so that over days the
//! images cover the band's whole arc of u), each in whatever attitude mode is active —
//! ss2 + ss3 unless one of them is blinded over the image. Production lines match each
//! image against reference imagery; each match is a control point whose ground position
//! is the simulator's own ray trace of the true pixel ([`Simulator::true_ground_point`])
//! moved by three errors of the match, as real ones have:
//! - the reference imagery's own offset, shared by every point of an image;
//! - per-point matching noise;
//! - a few gross mismatches (a wrong feature matched), tens to a hundred and fifty metres.

use rand::RngExt;
use rand_distr::StandardNormal;

use super::events::keyed_rng;
use super::{PushBroomOptics, Simulator};
use crate::domain::control_points::{ControlPoint, ImageId};
use crate::domain::geolocation::Geodetic;
use crate::domain::orbit::{WGS84_A_M, WGS84_E2};
use crate::domain::{Error, Instant, Pair};

/// Margin kept from a telemetry gap, s (the service interpolates attitude and orbit over
/// tens of seconds around an image line).
const GAP_MARGIN_S: f64 = 120.0;

/// What images to take and how good their control points are.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ImagingPlan {
    /// Images a pass over `lat_band_deg`, one in each of as many equal sub-bands, at a
    /// latitude jittered per pass (ignored when `chip_lat_deg` is given).
    pub images_per_pass: usize,
    /// The band of (geocentric) latitude the image centres spread over, degrees.
    pub lat_band_deg: (f64, f64),
    /// A fixed library of reference chips: when not empty, every pass images exactly these
    /// latitudes (degrees), so control points come from the same arcs of u every day and
    /// none from between them.
    pub chip_lat_deg: Vec<f64>,
    pub image_duration_s: f64,
    pub points_per_image: usize,
    /// Detector samples (points fall on `0..samples`).
    pub samples: u32,
    /// σ of the matching noise per horizontal axis, m.
    pub point_noise_m: f64,
    /// σ of the reference imagery's per-image offset per horizontal axis, m.
    pub image_offset_m: f64,
    /// Share of points that are gross mismatches.
    pub gross_fraction: f64,
    /// Size range of a gross mismatch, m.
    pub gross_m: (f64, f64),
    /// The `sigma_m` the points are sent with.
    pub sigma_m: f64,
}

impl Default for ImagingPlan {
    fn default() -> Self {
        Self {
            images_per_pass: 6,
            lat_band_deg: (-50.0, 60.0),
            chip_lat_deg: Vec::new(),
            image_duration_s: 10.0,
            points_per_image: 40,
            samples: 3000,
            point_noise_m: 5.0,
            image_offset_m: 5.0,
            gross_fraction: 0.03,
            gross_m: (30.0, 150.0),
            sigma_m: 5.0,
        }
    }
}

/// One simulated image: `[start, start + duration_s)` in one attitude mode.
#[derive(Debug, Clone, PartialEq)]
pub struct SimulatedImage {
    pub id: ImageId,
    pub pair: Pair,
    pub start: Instant,
    pub duration_s: f64,
    pub orbit_number: i64,
}

/// A control point with what the simulator knows about it.
#[derive(Debug, Clone, PartialEq)]
pub struct SimulatedControlPoint {
    /// What a production line would send.
    pub point: ControlPoint,
    /// The pixel's true ground position (its ray trace), before the match errors.
    pub truth: Geodetic,
    /// Whether the match is a gross mismatch.
    pub gross: bool,
}

impl ImagingPlan {
    /// A chip library like an operator's: nine chips 12° of latitude (10–12° of u) apart
    /// from 48° S to 58° N, none between 12° S and 12° N (24° of u without a point).
    pub fn chip_library() -> Self {
        Self {
            chip_lat_deg: vec![-48.0, -36.0, -24.0, -12.0, 12.0, 24.0, 36.0, 48.0, 58.0],
            ..Self::default()
        }
    }
}

impl Simulator {
    /// The images whose start lies in `[start, end)`, in time order.
    pub fn images(&self, start: Instant, end: Instant, plan: &ImagingPlan) -> Vec<SimulatedImage> {
        let period_s = self.orbit.nodal_period_s();
        let epoch = self.config.reference_epoch;
        let first = (start.seconds_since(epoch) / period_s).floor() as i64 - 1;
        let last = (end.seconds_since(epoch) / period_s).ceil() as i64;
        let sin_i = self.config.inclination_deg.to_radians().sin();
        let mut gaps = self.gap_schedule();
        let mut images = Vec::new();
        for orbit_number in first..=last {
            let mut rng = keyed_rng(self.image_key, orbit_number as u64);
            let (lo, hi) = plan.lat_band_deg;
            let step = (hi - lo) / plan.images_per_pass.max(1) as f64;
            let latitudes: Vec<f64> = if plan.chip_lat_deg.is_empty() {
                (0..plan.images_per_pass)
                    .map(|k| lo + step * (k as f64 + rng.random_range(0.0..1.0)))
                    .collect()
            } else {
                plan.chip_lat_deg.clone()
            };
            for (k, lat) in latitudes.into_iter().enumerate() {
                // Descending half: u = 180° − asin(sin φ / sin i).
                let u_deg = 180.0
                    - (lat.to_radians().sin() / sin_i)
                        .clamp(-1.0, 1.0)
                        .asin()
                        .to_degrees();
                let centre = epoch.plus_seconds((orbit_number as f64 + u_deg / 360.0) * period_s);
                let image_start = centre.plus_seconds(-0.5 * plan.image_duration_s);
                if image_start < start || image_start >= end {
                    continue;
                }
                let image_end = image_start.plus_seconds(plan.image_duration_s);
                let near_gap = [-GAP_MARGIN_S, 0.0, plan.image_duration_s + GAP_MARGIN_S]
                    .iter()
                    .any(|&dt| {
                        self.config.gaps && gaps.contains(image_start.plus_seconds(dt).tai_nanos())
                    });
                let sunlit = self.sunlit_at(&self.orbit.point(centre), centre);
                if near_gap || !sunlit {
                    continue;
                }
                let Some(pair) = self.active_mode(image_start, image_end) else {
                    continue;
                };
                let id = ImageId::try_from(format!("SIM-{orbit_number:05}-{k}"))
                    .expect("a printable image id");
                images.push(SimulatedImage {
                    id,
                    pair,
                    start: image_start,
                    duration_s: plan.image_duration_s,
                    orbit_number,
                });
            }
        }
        images.sort_by_key(|image| image.start);
        images
    }

    /// The sensors valid over all of `[start, end]` (blinding is per orbit by u).
    pub fn valid_over(&self, start: Instant, end: Instant) -> [bool; 3] {
        let valid_at = |t: Instant| {
            let p = self.orbit.point(t);
            let windows = self.blind_windows(p.orbit_number());
            let blinded =
                |w: Option<super::BlindWindow>| w.is_some_and(|w| w.contains(p.arg_lat_rad));
            [true, !blinded(windows[0]), !blinded(windows[1])]
        };
        let (a, b) = (valid_at(start), valid_at(end));
        [a[0] && b[0], a[1] && b[1], a[2] && b[2]]
    }

    /// The mode an image over `[start, end]` is taken in: the reference mode when ss2 and
    /// ss3 are valid throughout, else the pair of ss1 with the one that is.
    fn active_mode(&self, start: Instant, end: Instant) -> Option<Pair> {
        let valid = self.valid_over(start, end);
        let ok = |pair: Pair| {
            let (a, b) = pair.sensors();
            valid[a.index()] && valid[b.index()]
        };
        [Pair::Ss23, Pair::Ss12, Pair::Ss13]
            .into_iter()
            .find(|&p| ok(p))
    }

    /// `plan.points_per_image` control points of `image` (see the module docs).
    pub fn control_points(
        &self,
        image: &SimulatedImage,
        plan: &ImagingPlan,
        optics: &PushBroomOptics,
    ) -> Result<Vec<SimulatedControlPoint>, Error> {
        let mut rng = keyed_rng(
            self.image_key ^ 0x9e37_79b9_7f4a_7c15,
            image.start.tai_nanos() as u64,
        );
        let normal = |rng: &mut rand_chacha::ChaCha8Rng| rng.sample::<f64, _>(StandardNormal);
        let offset = (
            plan.image_offset_m * normal(&mut rng),
            plan.image_offset_m * normal(&mut rng),
        );
        let mut points = Vec::with_capacity(plan.points_per_image);
        for _ in 0..plan.points_per_image {
            // Line times on the 1 ms grid, samples to a quarter pixel: what matchers give.
            let dt_ms = rng.random_range(0..(plan.image_duration_s * 1000.0) as i64);
            let t = image.start.plus_seconds(dt_ms as f64 * 1e-3);
            // Quarter pixels from the first detector to the last, `samples − 1`.
            let sample = f64::from(rng.random_range(0..=(plan.samples - 1) * 4)) * 0.25;
            let height_m = rng.random_range(0.0..2000.0_f64).round();
            let truth = self.true_ground_point(t, sample, height_m, optics)?;
            let mut east = offset.0 + plan.point_noise_m * normal(&mut rng);
            let mut north = offset.1 + plan.point_noise_m * normal(&mut rng);
            let gross = rng.random_bool(plan.gross_fraction);
            if gross {
                let size = rng.random_range(plan.gross_m.0..plan.gross_m.1);
                let (s, c) = rng.random_range(0.0..std::f64::consts::TAU).sin_cos();
                east += size * c;
                north += size * s;
            }
            let ground = displaced(&truth, east, north);
            let point = ControlPoint::new(
                image.id.clone(),
                image.pair,
                t,
                sample,
                ground,
                plan.sigma_m,
            )?;
            points.push(SimulatedControlPoint {
                point,
                truth,
                gross,
            });
        }
        Ok(points)
    }
}

/// `g` moved `east_m` and `north_m` along the ellipsoid (radii of curvature at g).
fn displaced(g: &Geodetic, east_m: f64, north_m: f64) -> Geodetic {
    let (sin_lat, cos_lat) = g.lat_deg.to_radians().sin_cos();
    let w = 1.0 - WGS84_E2 * sin_lat * sin_lat;
    let prime_vertical = WGS84_A_M / w.sqrt();
    let meridian = WGS84_A_M * (1.0 - WGS84_E2) / (w * w.sqrt());
    Geodetic {
        lat_deg: g.lat_deg + (north_m / (meridian + g.height_m)).to_degrees(),
        lon_deg: g.lon_deg + (east_m / ((prime_vertical + g.height_m) * cos_lat)).to_degrees(),
        height_m: g.height_m,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::Sensor;
    use crate::domain::geolocation::ecef_from_geodetic;
    use crate::domain::simulator::SimulatorConfig;

    const OPTICS: PushBroomOptics = PushBroomOptics {
        focal_length_m: 0.7,
        pixel_pitch_m: 2.0e-5,
        center_sample: 1499.5,
    };

    #[test]
    fn images_fall_on_sunlit_descending_passes_in_an_active_mode() {
        let sim = Simulator::new(SimulatorConfig::default()).unwrap();
        let start = sim.config().reference_epoch;
        let plan = ImagingPlan::default();
        let images = sim.images(start, start.plus_seconds(86_400.0), &plan);
        let orbits = 86_400.0 / sim.orbit().nodal_period_s();
        println!("{} images in {orbits:.2} orbits", images.len());
        // A few are lost to telemetry gaps and to blinding of both ss2 and ss3.
        assert!(
            images.len() as f64 > 0.8 * orbits * plan.images_per_pass as f64,
            "{} images in {orbits:.1} orbits",
            images.len()
        );
        let mut modes = std::collections::HashSet::new();
        for image in &images {
            let u = sim.arg_lat_deg(image.start);
            assert!(
                (90.0..270.0).contains(&u),
                "{} at u = {u}",
                image.id.as_str()
            );
            let valid = sim.valid_over(image.start, image.start.plus_seconds(image.duration_s));
            let (a, b) = image.pair.sensors();
            assert!(valid[a.index()] && valid[b.index()], "{image:?}");
            if image.pair != Pair::Ss23 {
                assert!(!(valid[Sensor::Ss2.index()] && valid[Sensor::Ss3.index()]));
            }
            modes.insert(image.pair);
        }
        // ss3's blinding window sits on the descending pass (u ≈ 220°): some images there
        // are taken in ss1 + ss2.
        assert!(
            modes.contains(&Pair::Ss23) && modes.contains(&Pair::Ss12),
            "{modes:?}"
        );
    }

    #[test]
    fn control_points_carry_the_planned_errors_around_the_traced_truth() {
        let sim = Simulator::new(SimulatorConfig::default()).unwrap();
        let start = sim.config().reference_epoch;
        let plan = ImagingPlan::default();
        let images = sim.images(start, start.plus_seconds(2.0 * 86_400.0), &plan);
        let (mut gross, mut total) = (0usize, 0usize);
        let mut offsets = Vec::new();
        let mut within = Vec::new();
        for image in images.iter().take(60) {
            let points = sim.control_points(image, &plan, &OPTICS).unwrap();
            let errors: Vec<nalgebra::Vector3<f64>> = points
                .iter()
                .map(|p| ecef_from_geodetic(&p.point.ground) - ecef_from_geodetic(&p.truth))
                .collect();
            let good: Vec<_> = points
                .iter()
                .zip(&errors)
                .filter(|(p, _)| !p.gross)
                .map(|(_, e)| *e)
                .collect();
            let mean = good.iter().sum::<nalgebra::Vector3<f64>>() / good.len() as f64;
            offsets.push(mean.norm());
            within.extend(good.iter().map(|e| (e - mean).norm()));
            for (p, e) in points.iter().zip(&errors) {
                total += 1;
                if p.gross {
                    gross += 1;
                    assert!((25.0..170.0).contains(&e.norm()), "gross {e}");
                }
                assert_eq!(p.point.pair, image.pair);
                assert!(p.point.t >= image.start);
            }
        }
        let rms = |v: &[f64]| (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt();
        // 2-D RMS of N(0, 5 m) per axis is 7.07 m, for the offsets and for the noise.
        let (offset_rms, noise_rms) = (rms(&offsets), rms(&within));
        println!("offset RMS {offset_rms:.2} m, noise RMS {noise_rms:.2} m, gross {gross}/{total}");
        assert!((5.5..8.5).contains(&offset_rms), "{offset_rms}");
        assert!((6.5..7.6).contains(&noise_rms), "{noise_rms}");
        let share = gross as f64 / total as f64;
        assert!((0.02..0.04).contains(&share), "{share}");
    }
}
