//! The pure core: the paper's method, its conventions and a simulator to prove it.
//!
//! Nothing in here does IO, spawns tasks or touches a database; the service
//! layers call into it with validated values and get plain data back. Independent
//! pieces of one computation may run side by side on scoped threads ([`parallel`]).

pub mod absolute;
pub mod attitude;
pub mod calibration;
pub mod compensation;
pub mod control_points;
pub mod eop;
pub mod evaluation;
pub mod frames;
pub mod geolocation;
pub mod installation;
pub mod lanes;
pub mod lfe;
pub mod lifecycle;
pub mod model;
pub mod orbit;
pub mod parallel;
pub mod rotation;
pub mod sensor;
pub mod simulator;
pub mod smoothing;
pub mod telemetry;
pub mod time;
pub mod versions;

pub use rotation::YawRollPitch;
pub use sensor::{Pair, PerModelPair, PerPair, PerSensor, Sensor};
pub use telemetry::{OrbitSample, StarSample};
pub use time::Instant;

/// Everything the core can refuse, typed so the edges can map it to 4xx answers.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Error {
    #[error("quaternion has a non-finite component")]
    NonFiniteQuaternion,
    #[error("quaternion norm {norm} is not within 1e-3 of 1")]
    NonUnitQuaternion { norm: f64 },
    #[error("non-finite value in {0}")]
    NonFinite(&'static str),
    #[error("unknown {what} {name:?}")]
    UnknownName { what: &'static str, name: String },
    #[error("invalid parameter: {0}")]
    InvalidParameter(String),
    #[error("not enough data: {0}")]
    InsufficientData(String),
    #[error("degenerate geometry: {0}")]
    Degenerate(&'static str),
    #[error("{0}")]
    OutOfRange(String),
    #[error("line {line}: {reason}")]
    Parse { line: usize, reason: String },
}
