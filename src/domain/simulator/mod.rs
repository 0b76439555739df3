//! A deterministic, seeded GF-5B-like satellite: the truth the method is proven against.
//!
//! It flies a circular sun-synchronous orbit (705 km, 98.203°, descending node 10:30),
//! points body +Z to nadir with yaw steering and a slow wander, and carries three star
//! sensors whose true installations differ from the ground-measured ones by a launch shift
//! and whose pointing drifts thermo-elastically (the ALFE). It emits what the service would
//! ingest (4 Hz star-sensor quaternions with noise, outliers, blinding and gaps; 1 Hz orbit
//! states) together with the truth needed to grade it.
//!
//! # Frames
//! The *true* body frame is the one the attitude control flies. The service cannot know it:
//! it defines the body frame through the ground installations of ss2/ss3 (METHOD step 7),
//! the *realised* frame, `R_realised_from_true = T_ground·T_trueᵀ` with `T = triad(zb2, zb3)`.
//! Every truth this module hands out (`q_j2000_from_body`, installations, camera) is in the
//! realised frame, because that is the frame the service's answers can be compared in.
//!
//! # Determinism
//! Everything is a function of the configuration and the epoch alone: the static draws
//! (installations, wander, thermal coefficients) come from the seed, and the per-epoch,
//! per-orbit and per-gap draws come from counter-based ChaCha streams keyed by the epoch's
//! TAI nanoseconds, the orbit number and the 12 h block number. Two runs therefore agree
//! wherever they overlap on the same sample grid; only the thermal lag state depends on the
//! run's start, through a warm-up of 8τ whose residual memory is e⁻⁸ ≈ 3e-4 of a swing.

mod events;
mod ground;
mod imaging;
mod lfe_truth;
mod orbit;
mod thermal;

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::domain::rotation::{ARCSEC, boresight};
use crate::domain::{Error, Instant, OrbitSample, PerSensor, Sensor, StarSample};

pub use events::{BlindWindow, Gap};
pub use ground::{LightEffects, PushBroomOptics};
pub use imaging::{ImagingPlan, SimulatedControlPoint, SimulatedImage};
pub use orbit::{
    CircularOrbit, EARTH_RADIUS_M, EARTH_ROTATION_RAD_S, J2, MU_EARTH_M3_S2, OrbitPoint, is_sunlit,
    mean_sun_right_ascension_rad, sun_direction_j2000,
};
pub use thermal::{LAG_TIME_CONSTANT_S, PEAK_ARCSEC as THERMAL_PEAK_ARCSEC};

/// Angle of every star-sensor boresight from body −Z (the zenith), degrees.
pub const BORESIGHT_OFF_ZENITH_DEG: f64 = 40.0;
/// Azimuth of each boresight around body +Z, from +X towards +Y, degrees.
pub const BORESIGHT_AZIMUTH_DEG: PerSensor<f64> = PerSensor {
    ss1: 180.0,
    ss2: 60.0,
    ss3: -60.0,
};
/// Roll of each sensor about its boresight (fixed, arbitrary), degrees.
const SENSOR_ROLL_DEG: PerSensor<f64> = PerSensor {
    ss1: 15.0,
    ss2: -30.0,
    ss3: 75.0,
};
/// Range of the launch shift of each installation, arcsec.
pub const LAUNCH_SHIFT_ARCSEC: (f64, f64) = (100.0, 700.0);
/// Range of the extra error of an outlier sample, arcsec.
pub const OUTLIER_ARCSEC: (f64, f64) = (30.0, 100.0);
/// Range of the error added to an invalid sample, degrees: garbage nobody may use.
pub const INVALID_ERROR_DEG: (f64, f64) = (2.0, 8.0);
/// Range of the total wander amplitude about each body axis, arcsec (at `wander_scale` 1).
pub const WANDER_ARCSEC: (f64, f64) = (15.0, 45.0);
/// Range of the wander periods, s.
const WANDER_PERIOD_S: (f64, f64) = (600.0, 7200.0);
/// How a wander axis' amplitude is split over its three sinusoids.
const WANDER_WEIGHTS: [f64; 3] = [0.5, 0.3, 0.2];
/// Warm-up of the thermal lag before a run, in time constants.
const LAG_WARM_UP_TAU: f64 = 8.0;

/// What to simulate. `Default` is the GF-5B-like profile with seed 7.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimulatorConfig {
    pub seed: u64,
    /// u = 0 (ascending node) here; the descending node is at `ltdn_hours` then.
    pub reference_epoch: Instant,
    /// Above the equatorial radius: a = 6 378 137 m + altitude.
    pub altitude_m: f64,
    pub inclination_deg: f64,
    /// Local mean solar time of the descending node, hours.
    pub ltdn_hours: f64,
    /// Star-sensor rate; the period is rounded to whole nanoseconds.
    pub sample_rate_hz: f64,
    pub orbit_step_s: f64,
    /// Telemetry gaps (no data at all) of 90–180 s once per 12 h.
    pub gaps: bool,
    /// ss2/ss3 blinding windows (samples flagged invalid, with wrong quaternions).
    pub outages: bool,
    /// Measurement noise and outliers; off gives thermal-only, noise-free telemetry.
    pub noise: bool,
    /// Per-sample probability of an outlier of 30–100″ about a random axis.
    pub outlier_probability: f64,
    /// σ about each of the sensor's X and Y axes (boresight direction error), arcsec.
    pub boresight_sigma_arcsec: PerSensor<f64>,
    /// σ about the boresight (sensor Z), arcsec.
    pub roll_sigma_arcsec: PerSensor<f64>,
    /// Multiplies the thermo-elastic error (1: the profile; 0: none).
    pub thermal_scale: f64,
    /// Multiplies each sensor-frame axis (X, Y, Z) of each sensor's thermal error, on top
    /// of `thermal_scale` (all 1: the profile). Zeros but one put the whole error on one
    /// axis of one sensor, to see where the LFE lands.
    pub thermal_axis_scale: PerSensor<[f64; 3]>,
    /// Multiplies the attitude wander (1: 15–45″ per axis; 0: none).
    pub wander_scale: f64,
}

impl Default for SimulatorConfig {
    fn default() -> Self {
        Self {
            seed: 7,
            reference_epoch: Instant::from_utc(2022, 1, 1, 0, 0, 0, 0).expect("valid date"),
            altitude_m: 705_000.0,
            inclination_deg: 98.203,
            ltdn_hours: 10.5,
            sample_rate_hz: 4.0,
            orbit_step_s: 1.0,
            gaps: true,
            outages: true,
            noise: true,
            outlier_probability: 2e-4,
            boresight_sigma_arcsec: PerSensor {
                ss1: 2.0,
                ss2: 1.5,
                ss3: 1.5,
            },
            roll_sigma_arcsec: PerSensor {
                ss1: 15.0,
                ss2: 12.0,
                ss3: 12.0,
            },
            thermal_scale: 1.0,
            thermal_axis_scale: PerSensor::from_fn(|_| [1.0; 3]),
            wander_scale: 1.0,
        }
    }
}

impl SimulatorConfig {
    /// Refuse values that make no orbit or no sampling.
    pub fn validate(&self) -> Result<(), Error> {
        let check = |ok: bool, what: String| {
            if ok {
                Ok(())
            } else {
                Err(Error::InvalidParameter(what))
            }
        };
        let finite_in = |v: f64, lo: f64, hi: f64| v.is_finite() && v >= lo && v <= hi;
        check(
            finite_in(self.altitude_m, 150e3, 50_000e3),
            format!(
                "altitude_m {} must lie in [150 km, 50 000 km]",
                self.altitude_m
            ),
        )?;
        check(
            self.inclination_deg.is_finite()
                && self.inclination_deg > 0.0
                && self.inclination_deg < 180.0,
            format!(
                "inclination_deg {} must lie in (0, 180): an equatorial orbit has no ascending node",
                self.inclination_deg
            ),
        )?;
        check(
            self.ltdn_hours.is_finite() && (0.0..24.0).contains(&self.ltdn_hours),
            format!("ltdn_hours {} must lie in [0, 24)", self.ltdn_hours),
        )?;
        check(
            finite_in(self.sample_rate_hz, 1e-3, 1000.0),
            format!(
                "sample_rate_hz {} must lie in [0.001, 1000]",
                self.sample_rate_hz
            ),
        )?;
        check(
            finite_in(self.orbit_step_s, 1e-3, 3600.0),
            format!(
                "orbit_step_s {} must lie in [0.001, 3600]",
                self.orbit_step_s
            ),
        )?;
        check(
            finite_in(self.outlier_probability, 0.0, 1.0),
            format!(
                "outlier_probability {} must lie in [0, 1]",
                self.outlier_probability
            ),
        )?;
        for s in Sensor::ALL {
            for (name, v) in [
                (
                    "boresight_sigma_arcsec",
                    *self.boresight_sigma_arcsec.get(s),
                ),
                ("roll_sigma_arcsec", *self.roll_sigma_arcsec.get(s)),
            ] {
                check(
                    finite_in(v, 0.0, 3600.0),
                    format!("{name}.{s} {v} must lie in [0, 3600]"),
                )?;
            }
        }
        for s in Sensor::ALL {
            for (axis, v) in ["x", "y", "z"].iter().zip(self.thermal_axis_scale.get(s)) {
                check(
                    finite_in(*v, 0.0, 100.0),
                    format!("thermal_axis_scale.{s}.{axis} {v} must lie in [0, 100]"),
                )?;
            }
        }
        for (name, v) in [
            ("thermal_scale", self.thermal_scale),
            ("wander_scale", self.wander_scale),
        ] {
            check(
                finite_in(v, 0.0, 100.0),
                format!("{name} {v} must lie in [0, 100]"),
            )?;
        }
        Ok(())
    }
}

/// The truth at one star-sensor epoch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpochTruth {
    pub t: Instant,
    pub arg_lat_deg: f64,
    /// The body attitude in the realised frame (the frame the ground ss2/ss3 define).
    pub q_j2000_from_body: UnitQuaternion<f64>,
    /// The thermo-elastic rotation vector θ of each sensor, sensor frame, radians.
    pub thermal_rad: PerSensor<Vector3<f64>>,
    pub sunlit: bool,
    /// The validity flag each sensor reports (its samples exist only when `!in_gap`).
    pub valid: PerSensor<bool>,
    /// No telemetry at all at this epoch.
    pub in_gap: bool,
}

impl EpochTruth {
    /// All three sensors deliver valid samples here.
    pub fn all_valid(&self) -> bool {
        !self.in_gap && self.valid.ss1 && self.valid.ss2 && self.valid.ss3
    }
}

/// What one run produced: the telemetry to ingest and the truth to grade against.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SimulatedSpan {
    /// Ordered by time, then ss1, ss2, ss3; none inside gaps.
    pub star_samples: Vec<StarSample>,
    /// J2000 states every `orbit_step_s`; none inside gaps.
    pub orbit_samples: Vec<OrbitSample>,
    /// One entry per star-sensor epoch, gap epochs included.
    pub truth: Vec<EpochTruth>,
}

impl SimulatedSpan {
    /// A sensor glitch: from `from` on, `sensor`'s samples turned by the rotation vector
    /// `turn_arcsec` in its own frame (a mount that slipped, a star catalogue switch), the
    /// truth unchanged. The service cannot tell such a step from the LFE, so no smooth model
    /// of u explains the window: what the residual gate is for.
    pub fn turn_sensor_from(&mut self, sensor: Sensor, from: Instant, turn_arcsec: Vector3<f64>) {
        let turn = exp_rotation(&(turn_arcsec * ARCSEC));
        for sample in self
            .star_samples
            .iter_mut()
            .filter(|s| s.sensor == sensor && s.t >= from)
        {
            sample.q_j2000_from_sensor *= turn;
        }
    }
}

/// Slow sinusoidal attitude wander about the three body axes.
#[derive(Debug, Clone, PartialEq)]
struct Wander {
    /// `[axis][term] = (amplitude rad, angular rate rad/s, phase rad)`.
    terms: [[(f64, f64, f64); 3]; 3],
}

impl Wander {
    fn random(rng: &mut ChaCha8Rng, scale: f64) -> Self {
        let mut terms = [[(0.0, 0.0, 0.0); 3]; 3];
        for axis in terms.iter_mut() {
            let total = rng.random_range(WANDER_ARCSEC.0..WANDER_ARCSEC.1) * ARCSEC * scale;
            for (term, weight) in axis.iter_mut().zip(WANDER_WEIGHTS) {
                // Log-uniform periods: as many slow terms as fast ones.
                let log_period = rng.random_range(WANDER_PERIOD_S.0.ln()..WANDER_PERIOD_S.1.ln());
                let phase = rng.random_range(0.0..std::f64::consts::TAU);
                *term = (
                    total * weight,
                    std::f64::consts::TAU / log_period.exp(),
                    phase,
                );
            }
        }
        Self { terms }
    }

    /// The wander rotation vector (body frame, rad) at `dt_s` after the reference epoch.
    fn at(&self, dt_s: f64) -> Vector3<f64> {
        Vector3::from_fn(|axis, _| {
            self.terms[axis]
                .iter()
                .map(|&(amplitude, rate, phase)| amplitude * (rate * dt_s + phase).sin())
                .sum()
        })
    }
}

/// The simulated satellite.
#[derive(Debug, Clone)]
pub struct Simulator {
    config: SimulatorConfig,
    orbit: CircularOrbit,
    sample_period_ns: i64,
    orbit_step_ns: i64,
    q_ground_body_from_sensor: PerSensor<UnitQuaternion<f64>>,
    /// `q_truebody_from_sensor`: the installations as flown, in the true body frame.
    q_true_from_sensor: PerSensor<UnitQuaternion<f64>>,
    q_realised_from_true: UnitQuaternion<f64>,
    q_true_from_camera: UnitQuaternion<f64>,
    wander: Wander,
    thermal: thermal::ThermalModel,
    noise_key: u64,
    blind_key: u64,
    gap_key: u64,
    /// Drawn after every other static draw, so adding it changed none of them.
    image_key: u64,
}

/// Body-frame triad of eq (2): `f1 = a`, `f2 = unit(a × b)`, `f3 = f1 × f2`, as columns.
fn triad(a: &Vector3<f64>, b: &Vector3<f64>) -> Matrix3<f64> {
    let f1 = a.normalize();
    let f2 = a.cross(b).normalize();
    Matrix3::from_columns(&[f1, f2, f1.cross(&f2)])
}

/// A unit vector uniformly distributed on the sphere.
fn random_unit(rng: &mut ChaCha8Rng) -> Vector3<f64> {
    loop {
        let v = Vector3::from_fn(|_, _| rng.sample::<f64, _>(StandardNormal));
        let n = v.norm();
        if n > 1e-6 {
            return v / n;
        }
    }
}

/// `Exp(θ)`: the rotation with rotation vector θ (rad).
fn exp_rotation(theta: &Vector3<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::from_scaled_axis(*theta)
}

/// The design installation: boresight 40° from body −Z at `azimuth_deg`, then `roll_deg`
/// about the boresight. `R_z(az)·R_y(−40°)·R_x(180°)·R_z(roll)`: R_x(180°) turns the
/// sensor's +Z to zenith, R_y(−40°) tilts it towards +X, R_z(az) swings it round.
fn design_installation(azimuth_deg: f64, roll_deg: f64) -> UnitQuaternion<f64> {
    let about = |axis: nalgebra::Unit<Vector3<f64>>, deg: f64| {
        UnitQuaternion::from_axis_angle(&axis, deg.to_radians())
    };
    about(Vector3::z_axis(), azimuth_deg)
        * about(Vector3::y_axis(), -BORESIGHT_OFF_ZENITH_DEG)
        * about(Vector3::x_axis(), 180.0)
        * about(Vector3::z_axis(), roll_deg)
}

fn boresight_of(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    boresight(&q.to_rotation_matrix())
}

impl Simulator {
    /// Build the satellite from `config`, refusing nonsense with [`Error::InvalidParameter`].
    pub fn new(config: SimulatorConfig) -> Result<Self, Error> {
        config.validate()?;
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
        // Static draws, in a fixed order: keys first so adding draws later keeps them.
        let noise_key: u64 = rng.random();
        let blind_key: u64 = rng.random();
        let gap_key: u64 = rng.random();
        let q_ground_body_from_sensor = PerSensor::from_fn(|s| {
            design_installation(*BORESIGHT_AZIMUTH_DEG.get(s), *SENSOR_ROLL_DEG.get(s))
        });
        // The launch shift: the flown mount is the ground one turned by 100–700″.
        let q_true_from_sensor = q_ground_body_from_sensor.map(|_, q_ground| {
            let axis = random_unit(&mut rng);
            let angle = rng.random_range(LAUNCH_SHIFT_ARCSEC.0..LAUNCH_SHIFT_ARCSEC.1) * ARCSEC;
            exp_rotation(&(axis * angle)) * q_ground
        });
        let wander = Wander::random(&mut rng, config.wander_scale);
        let orbit = CircularOrbit::new(
            config.reference_epoch,
            EARTH_RADIUS_M + config.altitude_m,
            config.inclination_deg.to_radians(),
            config.ltdn_hours,
        );
        let mut thermal = thermal::ThermalModel::random(&mut rng, &orbit, config.thermal_scale);
        thermal.scale_axes(&Sensor::ALL.map(|s| *config.thermal_axis_scale.get(s)));
        let image_key: u64 = rng.random();

        let t_ground = triad(
            &boresight_of(&q_ground_body_from_sensor.ss2),
            &boresight_of(&q_ground_body_from_sensor.ss3),
        );
        let t_true = triad(
            &boresight_of(&q_true_from_sensor.ss2),
            &boresight_of(&q_true_from_sensor.ss3),
        );
        let q_realised_from_true = UnitQuaternion::from_rotation_matrix(
            &Rotation3::from_matrix_unchecked(t_ground * t_true.transpose()),
        );
        Ok(Self {
            sample_period_ns: ((1e9 / config.sample_rate_hz).round() as i64).max(1),
            orbit_step_ns: ((config.orbit_step_s * 1e9).round() as i64).max(1),
            orbit,
            q_ground_body_from_sensor,
            q_true_from_sensor,
            q_realised_from_true,
            // Camera +X (the sample axis) along true body +Y: right of the ground track.
            q_true_from_camera: UnitQuaternion::from_axis_angle(
                &Vector3::z_axis(),
                std::f64::consts::FRAC_PI_2,
            ),
            wander,
            thermal,
            noise_key,
            blind_key,
            gap_key,
            image_key,
            config,
        })
    }

    pub fn config(&self) -> &SimulatorConfig {
        &self.config
    }

    pub fn orbit(&self) -> &CircularOrbit {
        &self.orbit
    }

    /// The ground-measured `q_body_from_sensor`, as the service's config file carries them.
    pub fn ground_installations(&self) -> PerSensor<UnitQuaternion<f64>> {
        self.q_ground_body_from_sensor
    }

    /// The flown installations `q_body_from_sensor` in the realised frame, thermal-free.
    pub fn true_installations(&self) -> PerSensor<UnitQuaternion<f64>> {
        self.q_true_from_sensor
            .map(|_, q| self.q_realised_from_true * q)
    }

    /// The flown installations in the true body frame (the attitude-control frame).
    pub fn true_body_installations(&self) -> PerSensor<UnitQuaternion<f64>> {
        self.q_true_from_sensor
    }

    /// `q_realised_from_true`: how far the ground ss2/ss3 put the service's body frame
    /// from the one the satellite flies.
    pub fn q_realised_from_true(&self) -> UnitQuaternion<f64> {
        self.q_realised_from_true
    }

    /// The camera mounting in the realised frame (what reference-mode geometric
    /// calibration would give the operator; camera +X is the sample axis, to the right).
    pub fn q_body_from_camera(&self) -> UnitQuaternion<f64> {
        self.q_realised_from_true * self.q_true_from_camera
    }

    /// J2000 position (m) and velocity (m/s).
    pub fn orbit_state(&self, t: Instant) -> (Vector3<f64>, Vector3<f64>) {
        self.orbit.state(t)
    }

    /// Argument of latitude in [0, 360), degrees.
    pub fn arg_lat_deg(&self, t: Instant) -> f64 {
        self.orbit.point(t).arg_lat_rad.to_degrees()
    }

    pub fn inclination_deg(&self) -> f64 {
        self.config.inclination_deg
    }

    /// The attitude the satellite flies, `q_j2000_from_truebody`: yaw-steered nadir
    /// pointing with the wander.
    pub fn q_j2000_from_true_body(&self, t: Instant) -> UnitQuaternion<f64> {
        self.attitude_at(&self.orbit.point(t), t)
    }

    fn attitude_at(&self, p: &OrbitPoint, t: Instant) -> UnitQuaternion<f64> {
        let dt = t.seconds_since(self.config.reference_epoch);
        self.orbit.q_j2000_from_steered(p) * exp_rotation(&self.wander.at(dt))
    }

    fn sunlit_at(&self, p: &OrbitPoint, t: Instant) -> bool {
        is_sunlit(&p.position_m, &sun_direction_j2000(t))
    }

    /// The blinding windows of ss2 and ss3 on orbit `orbit_number` (empty when outages
    /// are off).
    pub fn blind_windows(&self, orbit_number: i64) -> [Option<BlindWindow>; 2] {
        if self.config.outages {
            events::blind_windows(self.blind_key, orbit_number)
        } else {
            [None, None]
        }
    }

    /// The telemetry gap of the 12 h block `block` after the reference epoch (`None`
    /// when gaps are off).
    pub fn gap_of_block(&self, block: i64) -> Option<Gap> {
        self.config
            .gaps
            .then(|| self.gap_schedule().gap_of_block(block))
    }

    fn gap_schedule(&self) -> events::GapSchedule {
        events::GapSchedule::new(self.gap_key, self.config.reference_epoch.tai_nanos())
    }

    /// The lag state at `start`, after integrating it over 8τ on the run's sample grid.
    fn warmed_up_lag(&self, start: Instant) -> thermal::ThermalLag {
        let step_s = self.sample_period_ns as f64 * 1e-9;
        let mut lag = thermal::ThermalLag::new(step_s);
        let steps = (LAG_WARM_UP_TAU * LAG_TIME_CONSTANT_S / step_s).ceil() as i64;
        for k in (1..=steps).rev() {
            let t = Instant::from_tai_nanos(start.tai_nanos() - k * self.sample_period_ns);
            lag.step(self.sunlit_at(&self.orbit.point(t), t));
        }
        lag
    }

    /// Simulate `[start, start + duration_s)`: star-sensor epochs at `start + k/rate`,
    /// orbit samples at `start + k·orbit_step_s`. A non-positive duration gives nothing.
    pub fn run(&self, start: Instant, duration_s: f64) -> SimulatedSpan {
        let mut span = SimulatedSpan::default();
        if !(duration_s.is_finite() && duration_s > 0.0) {
            return span;
        }
        let duration_ns = (duration_s * 1e9).round() as i64;
        let start_ns = start.tai_nanos();
        let epochs = (duration_ns + self.sample_period_ns - 1) / self.sample_period_ns;
        span.truth.reserve(epochs as usize);
        span.star_samples.reserve(3 * epochs as usize);

        let mut lag = self.warmed_up_lag(start);
        let mut gaps = self.gap_schedule();
        let mut blind_cache: Option<(i64, [Option<BlindWindow>; 2])> = None;
        let mut noise_rng = ChaCha8Rng::seed_from_u64(self.noise_key);
        for k in 0..epochs {
            let t = Instant::from_tai_nanos(start_ns + k * self.sample_period_ns);
            let p = self.orbit.point(t);
            let q_j2000_from_true = self.attitude_at(&p, t);
            let sunlit = self.sunlit_at(&p, t);
            let inputs =
                thermal::ThermalInputs::new(p.arg_lat_rad, t.days_since_j2000_tt(), lag.state());
            let thermal_rad = PerSensor::from_fn(|s| self.thermal.evaluate(s.index(), &inputs));
            lag.step(sunlit);

            let orbit_number = p.orbit_number();
            let windows = match blind_cache {
                Some((n, w)) if n == orbit_number => w,
                _ => {
                    let w = self.blind_windows(orbit_number);
                    blind_cache = Some((orbit_number, w));
                    w
                }
            };
            let blinded = |w: Option<BlindWindow>| w.is_some_and(|w| w.contains(p.arg_lat_rad));
            let valid = PerSensor {
                ss1: true,
                ss2: !blinded(windows[0]),
                ss3: !blinded(windows[1]),
            };
            let truth = EpochTruth {
                t,
                arg_lat_deg: p.arg_lat_rad.to_degrees(),
                q_j2000_from_body: q_j2000_from_true * self.q_realised_from_true.inverse(),
                thermal_rad,
                sunlit,
                valid,
                in_gap: self.config.gaps && gaps.contains(t.tai_nanos()),
            };
            if !truth.in_gap {
                self.emit_star_samples(
                    &mut noise_rng,
                    &truth,
                    &q_j2000_from_true,
                    &mut span.star_samples,
                );
            }
            span.truth.push(truth);
        }

        let orbit_steps = (duration_ns + self.orbit_step_ns - 1) / self.orbit_step_ns;
        span.orbit_samples.reserve(orbit_steps as usize);
        for k in 0..orbit_steps {
            let t = Instant::from_tai_nanos(start_ns + k * self.orbit_step_ns);
            if self.config.gaps && gaps.contains(t.tai_nanos()) {
                continue;
            }
            let (position_m, velocity_mps) = self.orbit.state(t);
            span.orbit_samples.push(OrbitSample {
                t,
                position_m,
                velocity_mps,
            });
        }
        span
    }

    /// The three samples of one epoch. The noise stream is keyed by the epoch's TAI
    /// nanoseconds; all three sensors' noise is drawn before any invalid-sample garbage,
    /// so switching outages on or off leaves the valid samples' noise unchanged.
    fn emit_star_samples(
        &self,
        rng: &mut ChaCha8Rng,
        truth: &EpochTruth,
        q_j2000_from_true: &UnitQuaternion<f64>,
        out: &mut Vec<StarSample>,
    ) {
        rng.set_stream(truth.t.tai_nanos() as u64);
        rng.set_word_pos(0);
        let mut q = Sensor::ALL.map(|s| {
            q_j2000_from_true
                * self.q_true_from_sensor.get(s)
                * exp_rotation(truth.thermal_rad.get(s))
        });
        if self.config.noise {
            for (s, q) in Sensor::ALL.into_iter().zip(q.iter_mut()) {
                let sigma_xy = self.config.boresight_sigma_arcsec.get(s) * ARCSEC;
                let sigma_z = self.config.roll_sigma_arcsec.get(s) * ARCSEC;
                let mut n = Vector3::new(
                    sigma_xy * rng.sample::<f64, _>(StandardNormal),
                    sigma_xy * rng.sample::<f64, _>(StandardNormal),
                    sigma_z * rng.sample::<f64, _>(StandardNormal),
                );
                if rng.random_bool(self.config.outlier_probability) {
                    let size = rng.random_range(OUTLIER_ARCSEC.0..OUTLIER_ARCSEC.1) * ARCSEC;
                    n += random_unit(rng) * size;
                }
                *q *= exp_rotation(&n);
            }
        }
        for (s, q) in Sensor::ALL.into_iter().zip(q.iter_mut()) {
            if !truth.valid.get(s) {
                let size = rng
                    .random_range(INVALID_ERROR_DEG.0..INVALID_ERROR_DEG.1)
                    .to_radians();
                *q *= exp_rotation(&(random_unit(rng) * size));
            }
        }
        out.extend(
            Sensor::ALL
                .into_iter()
                .zip(q)
                .map(|(sensor, q)| StarSample {
                    sensor,
                    t: truth.t,
                    q_j2000_from_sensor: q,
                    valid: *truth.valid.get(sensor),
                }),
        );
    }

    /// What sensor `sensor` measures at `truth` without noise (thermal error included):
    /// `q_j2000_from_body · q_body_from_sensor · Exp(θ)`, realised frame throughout.
    pub fn noise_free_q_j2000_from_sensor(
        &self,
        truth: &EpochTruth,
        sensor: Sensor,
    ) -> UnitQuaternion<f64> {
        truth.q_j2000_from_body
            * self.q_realised_from_true
            * self.q_true_from_sensor.get(sensor)
            * exp_rotation(truth.thermal_rad.get(sensor))
    }

    /// What an on-orbit installation calibration over `truth`'s epochs should recover.
    ///
    /// A calibration averages each sensor's pointing, so it absorbs the span's mean thermal
    /// offset `θ̄_i` (over the epochs where all three sensors are valid, as the calibration
    /// uses): `M_i = R_true_from_sensor_i · Exp(θ̄_i)`. It also re-anchors the body frame on
    /// the ss2/ss3 boresights *with* their mean offsets: `C = T_ground · T_meanᵀ` with
    /// `T_mean = triad(M_2·ẑ, M_3·ẑ)`, so the answer `C · M_i` is in the frame the calibration
    /// realises. This differs from [`Self::true_installations`] by the (sub-arcsec to few
    /// arcsec) mean thermal offsets; it equals it when there are none. With no all-valid
    /// epoch the mean offsets are taken as zero.
    pub fn expected_installations(&self, truth: &[EpochTruth]) -> PerSensor<UnitQuaternion<f64>> {
        let mut sum = PerSensor::<Vector3<f64>>::default();
        let mut count = 0usize;
        for e in truth.iter().filter(|e| e.all_valid()) {
            for s in Sensor::ALL {
                *sum.get_mut(s) += e.thermal_rad.get(s);
            }
            count += 1;
        }
        let mean = sum.map(|_, v| v / count.max(1) as f64);
        let m = PerSensor::from_fn(|s| self.q_true_from_sensor.get(s) * exp_rotation(mean.get(s)));
        let t_ground = triad(
            &boresight_of(&self.q_ground_body_from_sensor.ss2),
            &boresight_of(&self.q_ground_body_from_sensor.ss3),
        );
        let t_mean = triad(&boresight_of(&m.ss2), &boresight_of(&m.ss3));
        let c = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
            t_ground * t_mean.transpose(),
        ));
        m.map(|_, q| c * q)
    }
}

#[cfg(test)]
mod tests;
