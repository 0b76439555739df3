//! The integration tests, one binary (one link instead of eleven): each module is one
//! area, run against the real service over loopback HTTP, real SQLite and PostgreSQL
//! databases, real Chromium and the independent oracles. `tests/faults.rs` stays apart:
//! it times recoveries of whole service processes and must not share the cores.
//!
//! `cargo test --test it MODULE` runs one area, e.g. `cargo test --test it storage_contract`.

#[path = "../common/mod.rs"]
mod common;

mod absolute_http;
mod ccsds_interop;
mod cli;
mod container;
mod control_points_http;
mod core_acceptance;
mod dashboard;
mod evidence_gates;
mod export_http;
mod frames_erfa;
mod geolocation_http;
mod http_api;
mod http_e2e;
mod job_start;
mod lifecycle_http;
mod storage_contract;
