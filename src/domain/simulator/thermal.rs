//! Thermo-elastic pointing error of each star sensor: the ALFE the method removes.
//!
//! Deliberately *not* a piecewise Fourier series in u (the shape the service fits), so a
//! fit that looks perfect is not perfect by construction. Three physical-looking parts:
//! - orbit harmonics in u (orders 1–3) whose amplitudes breathe with the season, as the
//!   bracket's heat input per orbit follows the Sun's elevation over the orbit plane;
//! - a first-order thermal lag (time constant τ) driven by eclipse entry and exit, whose
//!   position in u slides with the season and whose shape is exponential, not sinusoidal;
//! - a slow annual drift of the mean pointing.

use nalgebra::Vector3;
use rand::RngExt;
use rand_chacha::ChaCha8Rng;

use super::orbit::{CircularOrbit, is_sunlit, sun_direction_j2000};
use crate::domain::rotation::ARCSEC;

/// Time constant of the first-order thermal lag, s.
pub const LAG_TIME_CONSTANT_S: f64 = 1200.0;

/// The lag input's long-run mean (≈ sunlit fraction of the orbit), subtracted so the lag
/// term adds swing rather than a constant offset.
const LAG_REFERENCE: f64 = 0.62;

/// Days per tropical year: the period of the seasonal terms.
const TROPICAL_YEAR_DAYS: f64 = 365.242_2;

/// Range of each sensor's peak |θ| per axis over the first orbit after the reference
/// epoch, arcsec: ss1 sits on the worst bracket, ss2/ss3 are the good pair.
pub const PEAK_ARCSEC: [(f64, f64); 3] = [(12.0, 15.0), (1.5, 2.0), (1.5, 2.0)];

/// Nominal orbit-harmonic amplitudes for orders 1, 2, 3 before normalisation, arcsec.
const HARMONIC_ARCSEC: [f64; 3] = [6.0, 2.4, 0.9];

/// One harmonic `A·(1 + m·sin(Y + ψ))·sin(n·u + φ)`, expanded so evaluating it needs no
/// trigonometry: `(1 + m_s·sin Y + m_c·cos Y)·(a_s·sin nu + a_c·cos nu)`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Harmonic {
    a_sin: f64,
    a_cos: f64,
    m_sin: f64,
    m_cos: f64,
}

/// The thermal coefficients of one sensor axis.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct AxisThermal {
    harmonics: [Harmonic; 3],
    /// Gain of the lag state, rad per unit of (x − LAG_REFERENCE).
    lag_rad: f64,
    /// Annual drift `s_sin·sin Y + s_cos·cos Y`, rad.
    season_sin: f64,
    season_cos: f64,
}

impl AxisThermal {
    /// Multiply the axis' error by `factor` (the seasonal depths are ratios and stay).
    fn scale(&mut self, factor: f64) {
        for h in &mut self.harmonics {
            h.a_sin *= factor;
            h.a_cos *= factor;
        }
        self.lag_rad *= factor;
        self.season_sin *= factor;
        self.season_cos *= factor;
    }
}

/// Slowly varying inputs shared by every sensor at one epoch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThermalInputs {
    /// `(sin n·u, cos n·u)` for n = 1, 2, 3.
    pub harmonics: [(f64, f64); 3],
    /// `(sin Y, cos Y)` of the seasonal angle Y = 2π·d/year.
    pub season: (f64, f64),
    /// State of the eclipse-driven lag, in [0, 1].
    pub lag_state: f64,
}

impl ThermalInputs {
    /// Inputs at argument of latitude `u` (rad), `days` since J2000 and a lag state.
    pub fn new(arg_lat_rad: f64, days_since_j2000: f64, lag_state: f64) -> Self {
        let (s1, c1) = arg_lat_rad.sin_cos();
        // Angle addition instead of two more sin_cos calls.
        let (s2, c2) = (2.0 * s1 * c1, c1 * c1 - s1 * s1);
        let (s3, c3) = (s2 * c1 + c2 * s1, c2 * c1 - s2 * s1);
        Self {
            harmonics: [(s1, c1), (s2, c2), (s3, c3)],
            season: (std::f64::consts::TAU * days_since_j2000 / TROPICAL_YEAR_DAYS).sin_cos(),
            lag_state,
        }
    }
}

/// The thermo-elastic model of all three sensors.
#[derive(Debug, Clone, PartialEq)]
pub struct ThermalModel {
    axes: [[AxisThermal; 3]; 3],
}

impl ThermalModel {
    /// Draw the coefficients (phases, ±15 % amplitude spread, seasonal depths) from `rng`,
    /// then scale each sensor axis so that its peak |θ| over the first orbit of `orbit`
    /// is a draw from [`PEAK_ARCSEC`] times `scale` (0 switches the error off).
    ///
    /// Normalising on a simulated orbit, rather than on the coefficients, is what makes
    /// the stated magnitudes hold whatever the random phases: the peak of a sum of
    /// sinusoids and a lag depends on how their phases line up.
    pub fn random(rng: &mut ChaCha8Rng, orbit: &CircularOrbit, scale: f64) -> Self {
        let mut model = Self::random_shape(rng);
        let peaks = model.first_orbit_peaks(orbit);
        for (sensor, sensor_axes) in model.axes.iter_mut().enumerate() {
            for (axis, peak) in sensor_axes.iter_mut().zip(peaks[sensor]) {
                let (lo, hi) = PEAK_ARCSEC[sensor];
                let target = rng.random_range(lo..hi) * ARCSEC * scale;
                axis.scale(if peak > 0.0 { target / peak } else { 0.0 });
            }
        }
        model
    }

    /// Multiply each sensor's (index 0, 1, 2) thermal error per sensor-frame axis.
    pub fn scale_axes(&mut self, factors: &[[f64; 3]; 3]) {
        for (sensor_axes, sensor_factors) in self.axes.iter_mut().zip(factors) {
            for (axis, factor) in sensor_axes.iter_mut().zip(sensor_factors) {
                axis.scale(*factor);
            }
        }
    }

    /// Coefficients of the right shape and roughly the right size.
    fn random_shape(rng: &mut ChaCha8Rng) -> Self {
        let mut axes = [[AxisThermal::default(); 3]; 3];
        for sensor_axes in axes.iter_mut() {
            for axis in sensor_axes.iter_mut() {
                for (order, h) in axis.harmonics.iter_mut().enumerate() {
                    let amplitude = HARMONIC_ARCSEC[order] * ARCSEC * rng.random_range(0.85..1.15);
                    let phase = rng.random_range(0.0..std::f64::consts::TAU);
                    let depth = rng.random_range(0.2..0.45);
                    let season_phase = rng.random_range(0.0..std::f64::consts::TAU);
                    *h = Harmonic {
                        a_sin: amplitude * phase.cos(),
                        a_cos: amplitude * phase.sin(),
                        m_sin: depth * season_phase.cos(),
                        m_cos: depth * season_phase.sin(),
                    };
                }
                let lag_sign = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
                axis.lag_rad = lag_sign * rng.random_range(4.0..6.0) * ARCSEC;
                let drift = rng.random_range(2.5..4.0) * ARCSEC;
                let drift_phase = rng.random_range(0.0..std::f64::consts::TAU);
                axis.season_sin = drift * drift_phase.cos();
                axis.season_cos = drift * drift_phase.sin();
            }
        }
        Self { axes }
    }

    /// Peak |θ| of each sensor axis over the first nodal period after the orbit's reference
    /// epoch, sampled at 1 s with the lag warmed up over 8τ.
    fn first_orbit_peaks(&self, orbit: &CircularOrbit) -> [[f64; 3]; 3] {
        const STEP_S: f64 = 1.0;
        let mut lag = ThermalLag::new(STEP_S);
        let warm_up = (8.0 * LAG_TIME_CONSTANT_S / STEP_S) as i64;
        let steps = (orbit.nodal_period_s() / STEP_S).ceil() as i64;
        let mut peaks = [[0.0f64; 3]; 3];
        for k in -warm_up..steps {
            let t = orbit.reference_epoch().plus_seconds(k as f64 * STEP_S);
            let p = orbit.point(t);
            if k >= 0 {
                let inputs =
                    ThermalInputs::new(p.arg_lat_rad, t.days_since_j2000_tt(), lag.state());
                for (sensor, peak) in peaks.iter_mut().enumerate() {
                    let theta = self.evaluate(sensor, &inputs);
                    for (axis, peak) in peak.iter_mut().enumerate() {
                        *peak = peak.max(theta[axis].abs());
                    }
                }
            }
            lag.step(is_sunlit(&p.position_m, &sun_direction_j2000(t)));
        }
        peaks
    }

    /// The rotation vector θ (sensor frame, rad) of `sensor_index` (0, 1, 2) at `inputs`.
    pub fn evaluate(&self, sensor_index: usize, inputs: &ThermalInputs) -> Vector3<f64> {
        let (sy, cy) = inputs.season;
        let lag = inputs.lag_state - LAG_REFERENCE;
        let axis_value = |a: &AxisThermal| {
            let mut v = a.lag_rad * lag + a.season_sin * sy + a.season_cos * cy;
            for (h, &(sn, cn)) in a.harmonics.iter().zip(&inputs.harmonics) {
                v += (1.0 + h.m_sin * sy + h.m_cos * cy) * (h.a_sin * sn + h.a_cos * cn);
            }
            v
        };
        let a = &self.axes[sensor_index];
        Vector3::new(axis_value(&a[0]), axis_value(&a[1]), axis_value(&a[2]))
    }
}

/// The first-order lag `τ·ẋ = s − x`, integrated exactly with the input held over a step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThermalLag {
    state: f64,
    decay_per_step: f64,
}

impl ThermalLag {
    /// A lag stepped by `step_s`, starting from its long-run mean.
    pub fn new(step_s: f64) -> Self {
        Self {
            state: LAG_REFERENCE,
            decay_per_step: (-step_s / LAG_TIME_CONSTANT_S).exp(),
        }
    }

    pub fn state(&self) -> f64 {
        self.state
    }

    /// Advance one step with input 1 (sunlit) or 0 (shadow) held over it.
    pub fn step(&mut self, sunlit: bool) {
        let input = if sunlit { 1.0 } else { 0.0 };
        self.state = input + (self.state - input) * self.decay_per_step;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn lag_is_exact_for_a_constant_input() {
        let mut lag = ThermalLag::new(0.25);
        let start = lag.state();
        for _ in 0..4800 {
            lag.step(true);
        }
        // 1200 s = one time constant.
        let expected = 1.0 + (start - 1.0) * (-1.0f64).exp();
        assert!((lag.state() - expected).abs() < 1e-12);
    }

    #[test]
    fn harmonic_recurrence_matches_sin_cos() {
        let inputs = ThermalInputs::new(1.234, 800.0, 0.5);
        for (n, &(s, c)) in inputs.harmonics.iter().enumerate() {
            let (se, ce) = ((n + 1) as f64 * 1.234).sin_cos();
            assert!((s - se).abs() < 1e-14 && (c - ce).abs() < 1e-14);
        }
    }

    fn orbit() -> CircularOrbit {
        CircularOrbit::new(
            "2022-01-01T00:00:00Z".parse().unwrap(),
            7_083_137.0,
            98.203f64.to_radians(),
            10.5,
        )
    }

    #[test]
    fn first_orbit_peaks_are_the_drawn_targets() {
        for seed in 0..5 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let model = ThermalModel::random(&mut rng, &orbit(), 1.0);
            let peaks = model.first_orbit_peaks(&orbit());
            for (sensor, peak) in peaks.iter().enumerate() {
                for p in peak {
                    let (lo, hi) = PEAK_ARCSEC[sensor];
                    assert!(
                        (lo - 1e-9..=hi + 1e-9).contains(&(p / ARCSEC)),
                        "{}",
                        p / ARCSEC
                    );
                }
            }
        }
    }

    #[test]
    fn scale_zero_switches_it_off() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let model = ThermalModel::random(&mut rng, &orbit(), 0.0);
        let v = model.evaluate(0, &ThermalInputs::new(0.3, 8000.0, 0.9));
        assert_eq!(v, Vector3::zeros());
    }
}
