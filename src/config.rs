//! The configuration file of CONTRACT.md, parsed and validated at the edge.
//!
//! The TOML shape is CONTRACT's; keys beyond it (`[calibration]` tuning, the
//! satellite's altitude) have defaults, so a contract-only file is complete.

use std::fmt;

use nalgebra::UnitQuaternion;
use serde::{Deserialize, Serialize};

use crate::domain::absolute::AbsoluteConfig;
use crate::domain::attitude::PairSolver;
use crate::domain::calibration::{CalibrationParams, ModelFamily};
use crate::domain::installation::Installations;
use crate::domain::lfe::LfeConfig;
use crate::domain::lifecycle::GateLimits;
use crate::domain::versions::VersionPolicy;
use crate::domain::{Error, PerSensor};
use crate::wire::QuaternionDto;

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    pub server: ServerConfig,
    pub database: DatabaseConfig,
    pub auth: AuthConfig,
    pub satellite: SatelliteConfig,
    pub calibration: CalibrationConfig,
    pub compensation: CompensationConfig,
    pub geolocation: GeolocationConfig,
    pub jobs: JobsConfig,
    pub absolute: AbsoluteSection,
    pub gates: GatesConfig,
    pub storage: StorageConfig,
}

/// What the store keeps.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StorageConfig {
    /// Keep the telemetry (star samples and orbit) of this many UTC days before today and
    /// drop older days, hourly; unset keeps everything. Versions, jobs and control points
    /// are never dropped.
    pub retain_days: Option<u32>,
}

/// The quality gates every recalibration runs (`domain::lifecycle`), and what passing means.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GatesConfig {
    /// Versions that pass every gate serve at once; when false they wait as `candidate`
    /// for `POST /v1/admin/models/{id}/activate`.
    pub auto_activate: bool,
    /// The widest arc of u a fit may have no LFE data in, degrees.
    pub max_u_gap_deg: f64,
    /// The largest residual RMS of a fit on any axis, arcsec.
    pub max_residual_rms_arcsec: f64,
    /// The largest change from the active version at the same u on any axis, arcsec.
    pub max_change_arcsec: f64,
    /// RMS ground error on the window's control points with the new versions over that with
    /// the active ones, at most.
    pub max_validation_ratio: f64,
}

impl GatesConfig {
    pub fn limits(&self) -> GateLimits {
        GateLimits {
            max_u_gap_deg: self.max_u_gap_deg,
            max_residual_rms_arcsec: self.max_residual_rms_arcsec,
            max_change_arcsec: self.max_change_arcsec,
            max_validation_ratio: self.max_validation_ratio,
        }
    }
}

impl Default for GatesConfig {
    fn default() -> Self {
        let limits = GateLimits::default();
        Self {
            auto_activate: true,
            max_u_gap_deg: limits.max_u_gap_deg,
            max_residual_rms_arcsec: limits.max_residual_rms_arcsec,
            max_change_arcsec: limits.max_change_arcsec,
            max_validation_ratio: limits.max_validation_ratio,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ServerConfig {
    pub listen: String,
    /// Largest request body, bytes (413 above).
    pub max_body_bytes: usize,
    /// Most samples in one ingest batch (413 above).
    pub max_batch_samples: usize,
    /// Most items in one batch compensation (413 above).
    pub max_compensation_items: usize,
    /// A request taking longer is answered 503.
    pub request_timeout_s: f64,
}

/// How compensation finds what a request leaves out.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CompensationConfig {
    /// Largest distance from `t` to the stored samples a quaternion is interpolated
    /// between (SLERP), seconds; beyond it the request is refused (422).
    pub max_telemetry_gap_s: f64,
    /// Largest orbit-ephemeris step interpolated across, seconds.
    pub max_orbit_gap_s: f64,
    /// How often the in-memory model catalog checks the database for new versions, and the
    /// telemetry cache for other replicas' batches, seconds.
    pub catalog_refresh_s: f64,
    /// Hours of stored telemetry kept in memory for compensation from `pair` + `t`; 0 reads
    /// the database every time.
    pub telemetry_cache_hours: f64,
}

/// How geolocation finds a line's attitude.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GeolocationConfig {
    /// Half-width of the window the star-sensor samples are smoothed over at a line's time
    /// (`domain::smoothing`, standing in for on-board gyro fusion), seconds; 0 interpolates.
    pub attitude_smoothing_s: f64,
}

impl Default for GeolocationConfig {
    fn default() -> Self {
        Self {
            attitude_smoothing_s: 5.0,
        }
    }
}

/// The in-process recalibration worker.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct JobsConfig {
    /// Run a worker in this process.
    pub worker: bool,
    /// A claimed job is this worker's for this long unless renewed, seconds.
    pub lease_s: f64,
    /// Claims before a job is given up as failed.
    pub max_attempts: u32,
    /// How often an idle worker looks for work, seconds.
    pub poll_interval_s: f64,
    /// Queue a recalibration for each complete UTC day of telemetry not yet calibrated.
    pub schedule_daily: bool,
}

/// The absolute correction from ground control points (CONTRACT "Ground control points").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AbsoluteSection {
    /// A job fits on the control points with `t` in `[end − window_days, end)`.
    pub window_days: f64,
    /// Fewer usable points than this and the job fits none (`absolute_skipped` says so).
    pub min_points: usize,
    /// The correction is served where its own 1-σ, as a line-of-sight angle, is within this,
    /// arcsec; unset, a tenth of the camera's pixel (`domain::absolute::default_max_sigma_arcsec`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_sigma_arcsec: Option<f64>,
    /// The fit's own settings (`[absolute.fit]`, see `domain::absolute`).
    pub fit: AbsoluteConfig,
}

impl Default for AbsoluteSection {
    fn default() -> Self {
        Self {
            window_days: 3.0,
            min_points: 200,
            max_sigma_arcsec: None,
            fit: AbsoluteConfig::default(),
        }
    }
}

impl Default for CompensationConfig {
    fn default() -> Self {
        Self {
            max_telemetry_gap_s: 2.0,
            max_orbit_gap_s: 60.0,
            catalog_refresh_s: 5.0,
            telemetry_cache_hours: 24.0,
        }
    }
}

impl Default for JobsConfig {
    fn default() -> Self {
        Self {
            worker: true,
            lease_s: 600.0,
            max_attempts: 3,
            poll_interval_s: 2.0,
            schedule_daily: false,
        }
    }
}

#[derive(Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DatabaseConfig {
    pub url: String,
}

impl DatabaseConfig {
    /// The URL without its password, for logs and messages.
    pub fn redacted_url(&self) -> String {
        let url = &self.url;
        match (url.find("://"), url.rfind('@')) {
            (Some(scheme), Some(at)) if at > scheme => {
                let credentials = &url[scheme + 3..at];
                let user = credentials.split(':').next().unwrap_or("");
                format!("{}{user}:***{}", &url[..scheme + 3], &url[at..])
            }
            _ => url.clone(),
        }
    }
}

// Secrets never print, not even through `{:?}` of the whole configuration.
impl fmt::Debug for DatabaseConfig {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("DatabaseConfig")
            .field("url", &self.redacted_url())
            .finish()
    }
}

/// What a token may do (CONTRACT `[auth]`): scopes nest, read ⊂ ingest ⊂ admin.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Scope {
    /// Every `/v1` route that reads or compensates, and the dashboard.
    Read,
    /// Read, and `POST` of telemetry, orbit and control points.
    Ingest,
    /// Everything, `/v1/admin/*` included.
    Admin,
}

impl Scope {
    pub fn as_str(self) -> &'static str {
        match self {
            Scope::Read => "read",
            Scope::Ingest => "ingest",
            Scope::Admin => "admin",
        }
    }
}

/// A named token of `[[auth.tokens]]`: the file holds the SHA-256 of the token, never the
/// token (`alfe token hash` prints it).
#[derive(Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NamedToken {
    pub name: String,
    pub scope: Scope,
    /// Lowercase hex of the token's SHA-256 (64 digits).
    pub sha256: String,
}

impl fmt::Debug for NamedToken {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("NamedToken")
            .field("name", &self.name)
            .field("scope", &self.scope)
            .finish_non_exhaustive()
    }
}

#[derive(Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AuthConfig {
    pub admin_token: String,
    pub ingest_token: String,
    pub read_token: String,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub tokens: Vec<NamedToken>,
}

impl AuthConfig {
    /// Reads and ingest are open (a local development default) while no read or ingest
    /// token is configured at all; admin routes always need an admin token.
    pub fn reads_open(&self) -> bool {
        self.read_token.is_empty()
            && self.ingest_token.is_empty()
            && self.tokens.iter().all(|t| t.scope == Scope::Admin)
    }
}

impl fmt::Debug for AuthConfig {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let shown = |token: &str| {
            if token.is_empty() {
                "<none>"
            } else {
                "<redacted>"
            }
        };
        f.debug_struct("AuthConfig")
            .field("admin_token", &shown(&self.admin_token))
            .field("ingest_token", &shown(&self.ingest_token))
            .field("read_token", &shown(&self.read_token))
            .field("tokens", &self.tokens)
            .finish()
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SatelliteConfig {
    pub name: String,
    pub inclination_deg: f64,
    /// Mean altitude, m: the height used to map a sub-satellite latitude to u.
    pub altitude_m: f64,
    pub sensors: PerSensor<SensorConfig>,
    pub camera: CameraConfig,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorConfig {
    pub q_body_from_sensor: QuaternionDto,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraConfig {
    pub q_body_from_camera: QuaternionDto,
    pub focal_length_m: f64,
    pub pixel_pitch_m: f64,
    pub samples: u32,
    pub center_sample: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CalibrationConfig {
    /// K, the segments of the piecewise Fourier model.
    pub segments: usize,
    /// J, its harmonics per segment.
    pub harmonics: usize,
    /// The model used for compensation; both are always fitted and reported.
    pub model: ModelFamily,
    /// T_LFE, half-width of the sliding mean, seconds (eq 7).
    pub lfe_half_window_s: f64,
    /// Half-width of the median filter before it, seconds.
    pub median_half_window_s: f64,
    pub solver: PairSolver,
    pub version_policy: VersionPolicy,
}

impl Default for ServerConfig {
    fn default() -> Self {
        Self {
            listen: "127.0.0.1:8080".into(),
            max_body_bytes: 64 << 20,
            max_batch_samples: 100_000,
            max_compensation_items: 100_000,
            request_timeout_s: 60.0,
        }
    }
}

impl Default for DatabaseConfig {
    fn default() -> Self {
        Self {
            url: "sqlite://alfe.db?mode=rwc".into(),
        }
    }
}

const IDENTITY: QuaternionDto = QuaternionDto {
    w: 1.0,
    x: 0.0,
    y: 0.0,
    z: 0.0,
};

impl Default for SensorConfig {
    fn default() -> Self {
        Self {
            q_body_from_sensor: IDENTITY,
        }
    }
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            q_body_from_camera: IDENTITY,
            focal_length_m: 0.7,
            pixel_pitch_m: 2.0e-5,
            samples: 3000,
            center_sample: 1499.5,
        }
    }
}

impl Default for SatelliteConfig {
    fn default() -> Self {
        Self {
            name: "GF-5B".into(),
            inclination_deg: 98.203,
            altitude_m: 705_000.0,
            sensors: PerSensor::default(),
            camera: CameraConfig::default(),
        }
    }
}

impl Default for CalibrationConfig {
    fn default() -> Self {
        let lfe = LfeConfig::default();
        Self {
            segments: 20,
            harmonics: 8,
            model: ModelFamily::default(),
            lfe_half_window_s: lfe.mean_half_window_s,
            median_half_window_s: lfe.median_half_window_s,
            solver: lfe.solver,
            version_policy: VersionPolicy::default(),
        }
    }
}

/// Why a configuration was refused.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot parse the configuration: {0}")]
    Parse(#[from] toml::de::Error),
    #[error("invalid configuration: {key}: {reason}")]
    Invalid { key: String, reason: String },
}

fn invalid(key: &str, reason: impl ToString) -> ConfigError {
    ConfigError::Invalid {
        key: key.to_owned(),
        reason: reason.to_string(),
    }
}

/// The GF-5B-like profile alfe ships (`config/gf5b.toml`): what `serve` runs with
/// when no configuration file is given.
pub const SHIPPED_PROFILE: &str = include_str!("../config/gf5b.toml");

impl Config {
    /// The shipped profile, parsed.
    pub fn shipped() -> Self {
        Self::from_toml(SHIPPED_PROFILE).expect("the shipped profile is valid")
    }

    /// Parse and validate TOML text.
    pub fn from_toml(text: &str) -> Result<Self, ConfigError> {
        let config: Self = toml::from_str(text)?;
        config.validate()?;
        Ok(config)
    }

    /// Apply CONTRACT's environment overrides (`ALFE_DATABASE_URL`, `ALFE_LISTEN`,
    /// `ALFE_ADMIN_TOKEN`, `ALFE_INGEST_TOKEN`, `ALFE_READ_TOKEN`) through `get`, then
    /// validate again.
    pub fn with_overrides(
        mut self,
        get: impl Fn(&str) -> Option<String>,
    ) -> Result<Self, ConfigError> {
        if let Some(v) = get("ALFE_DATABASE_URL") {
            self.database.url = v;
        }
        if let Some(v) = get("ALFE_LISTEN") {
            self.server.listen = v;
        }
        if let Some(v) = get("ALFE_ADMIN_TOKEN") {
            self.auth.admin_token = v;
        }
        if let Some(v) = get("ALFE_INGEST_TOKEN") {
            self.auth.ingest_token = v;
        }
        if let Some(v) = get("ALFE_READ_TOKEN") {
            self.auth.read_token = v;
        }
        self.validate()?;
        Ok(self)
    }

    /// Keys an older configuration may still hold that no longer do anything: each is one
    /// sentence for the log at start. They load (an upgrade never fails on them).
    pub fn warnings(&self) -> Vec<String> {
        let mut warnings = Vec::new();
        if let Some(gap) = self.absolute.fit.coverage_gap_deg {
            warnings.push(format!(
                "absolute.fit.coverage_gap_deg = {gap} is no longer used: the absolute correction \
                 is served where its own σ is within absolute.max_sigma_arcsec"
            ));
        }
        warnings
    }

    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("configuration serialises")
    }

    /// Everything that can be checked without touching the network or disk.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.ground_installations()?;
        self.camera_rotation()?;
        let s = &self.satellite;
        if !(s.inclination_deg.is_finite() && s.inclination_deg > 0.0 && s.inclination_deg < 180.0)
        {
            return Err(invalid("satellite.inclination_deg", "must be in (0, 180)"));
        }
        if !(s.altitude_m.is_finite() && s.altitude_m > 0.0) {
            return Err(invalid("satellite.altitude_m", "must be positive"));
        }
        let c = &s.camera;
        if !(c.focal_length_m > 0.0
            && c.pixel_pitch_m > 0.0
            && c.samples > 0
            && c.center_sample.is_finite())
        {
            return Err(invalid(
                "satellite.camera",
                "focal_length_m, pixel_pitch_m and samples must be positive",
            ));
        }
        let cal = &self.calibration;
        if !(1..=360).contains(&cal.segments) {
            return Err(invalid("calibration.segments", "must be 1 to 360"));
        }
        if cal.harmonics > 64 {
            return Err(invalid("calibration.harmonics", "must be at most 64"));
        }
        self.lfe()
            .validate()
            .map_err(|e| invalid("calibration", e))?;
        let positive = |v: f64| v.is_finite() && v > 0.0;
        if !(positive(self.server.request_timeout_s)
            && self.server.max_body_bytes > 0
            && self.server.max_batch_samples > 0
            && self.server.max_compensation_items > 0)
        {
            return Err(invalid(
                "server",
                "limits and request_timeout_s must be positive",
            ));
        }
        let c = &self.compensation;
        if !(positive(c.max_telemetry_gap_s)
            && positive(c.max_orbit_gap_s)
            && positive(c.catalog_refresh_s)
            && c.telemetry_cache_hours.is_finite()
            && c.telemetry_cache_hours >= 0.0)
        {
            return Err(invalid(
                "compensation",
                "gaps and catalog_refresh_s must be positive, telemetry_cache_hours at least 0",
            ));
        }
        let g = self.geolocation.attitude_smoothing_s;
        if !(g.is_finite() && (0.0..=60.0).contains(&g)) {
            return Err(invalid(
                "geolocation.attitude_smoothing_s",
                "must be within 0 and 60 s",
            ));
        }
        let j = &self.jobs;
        if !(positive(j.lease_s) && positive(j.poll_interval_s) && j.max_attempts > 0) {
            return Err(invalid(
                "jobs",
                "lease_s, poll_interval_s and max_attempts must be positive",
            ));
        }
        let a = &self.absolute;
        if !(positive(a.window_days) && a.window_days <= 31.0 && a.min_points > 0) {
            return Err(invalid(
                "absolute",
                "window_days must be in (0, 31] and min_points positive",
            ));
        }
        let mut names = std::collections::HashSet::new();
        for token in &self.auth.tokens {
            let hex = token.sha256.len() == 64
                && token
                    .sha256
                    .bytes()
                    .all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b));
            if token.name.trim().is_empty() || !names.insert(token.name.as_str()) || !hex {
                return Err(invalid(
                    "auth.tokens",
                    "each token needs a unique, non-empty name and sha256 as 64 lowercase hex \
                     digits (alfe token hash prints it)",
                ));
            }
        }
        if a.max_sigma_arcsec.is_some_and(|v| !positive(v)) {
            return Err(invalid(
                "absolute.max_sigma_arcsec",
                "must be a positive number",
            ));
        }
        a.fit.validate().map_err(|e| invalid("absolute.fit", e))?;
        if self.storage.retain_days == Some(0) {
            return Err(invalid(
                "storage.retain_days",
                "must be at least 1 (leave it out to keep everything)",
            ));
        }
        let l = self.gates.limits();
        if ![
            l.max_u_gap_deg,
            l.max_residual_rms_arcsec,
            l.max_change_arcsec,
            l.max_validation_ratio,
        ]
        .into_iter()
        .all(positive)
        {
            return Err(invalid("gates", "every limit must be a positive number"));
        }
        if self.server.listen.parse::<std::net::SocketAddr>().is_err() {
            return Err(invalid(
                "server.listen",
                "must be an address like 127.0.0.1:8080",
            ));
        }
        Ok(())
    }

    /// The ground-calibrated `R_body_from_sensor` of each sensor.
    pub fn ground_installations(&self) -> Result<Installations, ConfigError> {
        let mut err = None;
        let q = self.satellite.sensors.map(|s, c| {
            UnitQuaternion::try_from(c.q_body_from_sensor).unwrap_or_else(|e: Error| {
                err = Some(invalid(
                    &format!("satellite.sensors.{s}.q_body_from_sensor"),
                    e,
                ));
                UnitQuaternion::identity()
            })
        });
        match err {
            Some(e) => Err(e),
            None => Ok(q.map(|_, q| q.to_rotation_matrix())),
        }
    }

    pub fn camera_rotation(&self) -> Result<UnitQuaternion<f64>, ConfigError> {
        UnitQuaternion::try_from(self.satellite.camera.q_body_from_camera)
            .map_err(|e| invalid("satellite.camera.q_body_from_camera", e))
    }

    /// The core's parameters with the configured K, J and model family.
    pub fn calibration_params(&self) -> CalibrationParams {
        let mut params = CalibrationParams {
            lfe: self.lfe(),
            family: self.calibration.model,
            ..CalibrationParams::default()
        };
        params.fourier.segments = self.calibration.segments;
        params.fourier.harmonics = self.calibration.harmonics;
        params
    }

    pub fn lfe(&self) -> LfeConfig {
        LfeConfig {
            mean_half_window_s: self.calibration.lfe_half_window_s,
            median_half_window_s: self.calibration.median_half_window_s,
            solver: self.calibration.solver,
            ..LfeConfig::default()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const CONTRACT_EXAMPLE: &str = r#"
[server]
listen = "127.0.0.1:8080"
[database]
url = "sqlite://alfe.db?mode=rwc"
[auth]
admin_token = "change-me"
read_token = ""
[satellite]
name = "GF-5B"
inclination_deg = 98.203
[satellite.sensors.ss1]
q_body_from_sensor = { w = 1.0, x = 0.0, y = 0.0, z = 0.0 }
[satellite.sensors.ss2]
q_body_from_sensor = { w = 0.0, x = 1.0, y = 0.0, z = 0.0 }
[satellite.sensors.ss3]
q_body_from_sensor = { w = 0.0, x = 0.0, y = 1.0, z = 0.0 }
[satellite.camera]
q_body_from_camera = { w = 1.0, x = 0.0, y = 0.0, z = 0.0 }
focal_length_m = 0.7
pixel_pitch_m = 2.0e-5
samples = 3000
center_sample = 1499.5
[calibration]
segments = 20
harmonics = 8
"#;

    #[test]
    fn the_contract_example_parses_and_round_trips() {
        let config = Config::from_toml(CONTRACT_EXAMPLE).unwrap();
        assert_eq!(config.auth.admin_token, "change-me");
        assert_eq!(config.calibration.segments, 20);
        assert_eq!(Config::from_toml(&config.to_toml()).unwrap(), config);
    }

    #[test]
    fn the_shipped_profile_is_valid_and_has_distinct_sensors() {
        let config = Config::shipped();
        let ground = config.ground_installations().unwrap();
        assert!(ground.ss2.angle_to(&ground.ss3) > 0.1);
        assert_eq!(config.database.url, "sqlite://alfe.db?mode=rwc");
    }

    #[test]
    fn environment_overrides_the_common_keys() {
        let config = Config::from_toml(CONTRACT_EXAMPLE)
            .unwrap()
            .with_overrides(|key| match key {
                "ALFE_LISTEN" => Some("0.0.0.0:9000".into()),
                "ALFE_ADMIN_TOKEN" => Some("s3cret".into()),
                _ => None,
            })
            .unwrap();
        assert_eq!(config.server.listen, "0.0.0.0:9000");
        assert_eq!(config.auth.admin_token, "s3cret");
        assert_eq!(config.database.url, "sqlite://alfe.db?mode=rwc");
        let bad =
            Config::default().with_overrides(|k| (k == "ALFE_LISTEN").then(|| "nowhere".into()));
        assert!(bad.is_err());
    }

    #[test]
    fn bad_configs_are_refused_with_the_key() {
        let non_unit = CONTRACT_EXAMPLE.replace(
            "[satellite.sensors.ss1]\nq_body_from_sensor = { w = 1.0",
            "[satellite.sensors.ss1]\nq_body_from_sensor = { w = 2.0",
        );
        let err = Config::from_toml(&non_unit).unwrap_err().to_string();
        assert!(
            err.contains("satellite.sensors.ss1.q_body_from_sensor"),
            "{err}"
        );
        let unknown_sensor = CONTRACT_EXAMPLE.replace("sensors.ss1]", "sensors.ss4]");
        assert!(matches!(
            Config::from_toml(&unknown_sensor),
            Err(ConfigError::Parse(_))
        ));
        // CONTRACT writes "ss2, ss3 alike": a missing installation is an error, not identity.
        let missing = CONTRACT_EXAMPLE.replace(
            "[satellite.sensors.ss3]\nq_body_from_sensor = { w = 0.0, x = 0.0, y = 1.0, z = 0.0 }\n",
            "",
        );
        assert_ne!(missing, CONTRACT_EXAMPLE);
        assert!(matches!(
            Config::from_toml(&missing),
            Err(ConfigError::Parse(_))
        ));
        let zero_segments = CONTRACT_EXAMPLE.replace("segments = 20", "segments = 0");
        assert!(
            Config::from_toml(&zero_segments)
                .unwrap_err()
                .to_string()
                .contains("segments")
        );
    }

    #[test]
    fn a_retired_key_still_loads_with_a_warning() {
        // The previous release's coverage rule: accepted, ignored, named at start.
        let old = format!("{CONTRACT_EXAMPLE}\n[absolute.fit]\ncoverage_gap_deg = 3.0\n");
        let config = Config::from_toml(&old).unwrap();
        let warnings = config.warnings();
        assert_eq!(warnings.len(), 1, "{warnings:?}");
        assert!(
            warnings[0].contains("coverage_gap_deg = 3 is no longer used"),
            "{warnings:?}"
        );
        assert!(
            Config::from_toml(CONTRACT_EXAMPLE)
                .unwrap()
                .warnings()
                .is_empty()
        );
        let bad = format!("{CONTRACT_EXAMPLE}\n[absolute]\nmax_sigma_arcsec = -1.0\n");
        assert!(Config::from_toml(&bad).is_err());
    }

    #[test]
    fn debug_output_hides_tokens_and_database_passwords() {
        let mut config = Config::shipped();
        config.auth.admin_token = "admin-s3cret".into();
        config.database.url = "postgres://alfe:db-s3cret@db:5432/alfe".into();
        let shown = format!("{config:?}");
        assert!(!shown.contains("s3cret"), "{shown}");
        assert!(shown.contains("admin_token: \"<redacted>\""), "{shown}");
        assert!(shown.contains("read_token: \"<none>\""), "{shown}");
        assert!(
            shown.contains("postgres://alfe:***@db:5432/alfe"),
            "{shown}"
        );
        assert_eq!(
            DatabaseConfig {
                url: "sqlite://alfe.db?mode=rwc".into()
            }
            .redacted_url(),
            "sqlite://alfe.db?mode=rwc"
        );
    }
}
