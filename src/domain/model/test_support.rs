//! Synthetic LFE data for the model tests: a seeded generator and "truths".

use std::f64::consts::PI;

use crate::domain::rotation::YawRollPitch;

/// SplitMix64 with Box–Muller normals: deterministic and dependency-free.
pub(crate) struct TestRng(u64);

impl TestRng {
    pub(crate) fn new(seed: u64) -> Self {
        Self(seed)
    }

    pub(crate) fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `[0, 1)`.
    pub(crate) fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Standard normal.
    pub(crate) fn normal(&mut self) -> f64 {
        let u1 = 1.0 - self.uniform();
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (2.0 * PI * u2).cos()
    }
}

/// `samples` positions spread evenly over `orbits` consecutive orbits: the
/// argument of latitude (deg) and the orbit number of each.
pub(crate) fn orbit_track(samples: usize, orbits: f64) -> (Vec<f64>, Vec<u32>) {
    (0..samples)
        .map(|i| {
            let phase = (i as f64 + 0.5) / samples as f64 * orbits;
            let orbit = phase.floor();
            (((phase - orbit) * 360.0).min(359.999_999_999), orbit as u32)
        })
        .unzip()
}

/// Eclipse entry and exit (deg of u) of the synthetic thermal truth.
pub(crate) const ECLIPSE_ENTRY_DEG: f64 = 200.0;
pub(crate) const ECLIPSE_EXIT_DEG: f64 = 320.0;
/// Thermal time constant of the synthetic truth, in degrees of u.
pub(crate) const THERMAL_LAG_DEG: f64 = 15.0;

/// Periodic steady state of a first-order lag `τ·dT/du = S(u) − T` driven by a
/// square wave S: 1 in sunlight, 0 in eclipse. Continuous, with slope kinks at the
/// eclipse entry and exit.
pub(crate) fn thermal_state(u_deg: f64) -> f64 {
    let eclipse = ECLIPSE_EXIT_DEG - ECLIPSE_ENTRY_DEG;
    let sunlit = 360.0 - eclipse;
    let decay_in_eclipse = (-eclipse / THERMAL_LAG_DEG).exp();
    let decay_in_sun = (-sunlit / THERMAL_LAG_DEG).exp();
    let at_entry = (1.0 - decay_in_sun) / (1.0 - decay_in_eclipse * decay_in_sun);
    let at_exit = at_entry * decay_in_eclipse;
    let u = u_deg.rem_euclid(360.0);
    if (ECLIPSE_ENTRY_DEG..ECLIPSE_EXIT_DEG).contains(&u) {
        at_entry * (-(u - ECLIPSE_ENTRY_DEG) / THERMAL_LAG_DEG).exp()
    } else {
        let since_exit = (u - ECLIPSE_EXIT_DEG).rem_euclid(360.0);
        1.0 - (1.0 - at_exit) * (-since_exit / THERMAL_LAG_DEG).exp()
    }
}

/// A non-Fourier LFE truth (arcsec): a few orbital harmonics plus the response of
/// a thermal lag to the eclipse square wave.
pub(crate) fn thermal_truth(u_deg: f64) -> YawRollPitch {
    let u = u_deg.to_radians();
    let thermal = thermal_state(u_deg);
    YawRollPitch {
        yaw: 6.0 * (u + 0.3).cos()
            + 2.5 * (2.0 * u).sin()
            + 0.8 * (3.0 * u - 1.0).cos()
            + 8.0 * thermal,
        roll: -4.0 * u.sin() + 1.5 * (2.0 * u + 0.5).cos() + 0.5 * (4.0 * u).sin() - 5.0 * thermal,
        pitch: 10.0 * (u - 0.7).cos()
            + 3.0 * (2.0 * u + 1.0).sin()
            + 1.2 * (5.0 * u).cos()
            + 12.0 * thermal,
    }
}

/// A smooth truth: two harmonics only.
pub(crate) fn smooth_truth(u_deg: f64) -> YawRollPitch {
    let u = u_deg.to_radians();
    YawRollPitch {
        yaw: 5.0 * (u + 0.2).cos() + 1.0 * (2.0 * u).sin(),
        roll: -3.0 * u.sin(),
        pitch: 8.0 * (u - 0.5).cos() + 2.0 * (2.0 * u).cos(),
    }
}

/// A wiggly truth: harmonics up to 14 per orbit with slowly decaying amplitudes.
pub(crate) fn wiggly_truth(u_deg: f64) -> YawRollPitch {
    let u = u_deg.to_radians();
    let mut value = smooth_truth(u_deg);
    for j in 3..=14 {
        let jf = f64::from(j);
        let amplitude = 6.0 / jf;
        value.yaw += amplitude * (jf * u + 0.1 * jf).cos();
        value.roll += 0.5 * amplitude * (jf * u - 0.3 * jf).sin();
        value.pitch += amplitude * (jf * u + 0.7).sin();
    }
    value
}

/// `truth` at every u plus white noise of `sigma` arcsec on each angle.
pub(crate) fn noisy_samples(
    u_deg: &[f64],
    truth: impl Fn(f64) -> YawRollPitch,
    sigma: f64,
    seed: u64,
) -> Vec<YawRollPitch> {
    let mut rng = TestRng::new(seed);
    u_deg
        .iter()
        .map(|&u| {
            let clean = truth(u);
            YawRollPitch {
                yaw: clean.yaw + sigma * rng.normal(),
                roll: clean.roll + sigma * rng.normal(),
                pitch: clean.pitch + sigma * rng.normal(),
            }
        })
        .collect()
}

/// RMS over u of `model − truth` per angle, on a fine grid of `points` positions.
pub(crate) fn rms_against(
    model: impl Fn(f64) -> YawRollPitch,
    truth: impl Fn(f64) -> YawRollPitch,
    points: usize,
) -> [f64; 3] {
    let mut squared = [0.0; 3];
    for i in 0..points {
        let u = (i as f64 + 0.5) * 360.0 / points as f64;
        let (m, t) = (model(u).to_array(), truth(u).to_array());
        for a in 0..3 {
            squared[a] += (m[a] - t[a]).powi(2);
        }
    }
    squared.map(|s| (s / points as f64).sqrt())
}

/// The largest of the three per-angle values.
pub(crate) fn largest(values: [f64; 3]) -> f64 {
    values.into_iter().fold(0.0, f64::max)
}
