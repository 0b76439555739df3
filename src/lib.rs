//! alfe: removes the attitude low-frequency error (ALFE) of a multi-star-sensor
//! Earth-observation satellite. See README.md for the service around this library.

pub mod app;
pub mod catalog;
pub mod ccsds;
pub mod checkpoints;
pub mod cli;
pub mod config;
pub mod dashboard;
pub mod domain;
pub mod files;
pub mod http;
pub mod jobs;
pub mod report;
pub mod serve;
pub mod service;
pub mod storage;
pub mod wire;
