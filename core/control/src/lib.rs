//! The controller pipeline of rigd, as pure code driven by sample time only.
//!
//! condition → estimate → stage machine → law → delay handling → monitor → command →
//! telemetry, one call per sample, no allocation, no locks, no I/O.

pub mod config;
pub mod estimator;

pub use config::{Config, ConfigError};
pub mod monitor;
pub mod pipeline;
pub mod residual;

pub use pipeline::{Operator, Outcome, Pipeline, Refusal, SampleIn, delay_limit_s};
