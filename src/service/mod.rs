//! The service layer: what the application does, in terms of the domain, over an
//! [`App`](crate::app::App). It owns loading from storage, resolving what a request
//! leaves out and choosing versions; its failures are typed enums. Only `http` turns
//! them into field names and status codes, and `jobs` and the dashboard call here too.

pub mod absolute;
pub mod calibration;
pub mod compensation;
pub mod control_points;
pub mod dashboard;
pub mod export;
pub mod geolocation;
pub mod lifecycle;
pub mod telemetry;
pub mod versions;
