//! The controller pipeline of rigd, as pure code driven by sample time only.
//!
//! intake → condition → estimate → stage machine → law → delay handling → monitor →
//! command → report, one call per sample, no allocation, no locks, no I/O. The pipeline
//! returns the controller's own results ([`outcome`]); [`publish`] makes the `rig_protocol`
//! payloads of them with the timing of the process that runs it.

pub mod condition;
pub mod config;
pub mod decayfit;
pub mod delay;
pub mod estimator;
pub mod forcing;
pub mod health;
pub mod identify;
pub mod intake;
pub mod law;
pub mod minima;
pub mod monitor;
pub mod outcome;
pub mod pipeline;
pub mod publish;
pub mod residual;
pub mod snapshot;
pub mod stages;
pub mod thermal;

pub use config::{Config, ConfigError};
pub use intake::SampleIn;
pub use outcome::{Command, Counters, Event, Identified, Outcome, Report, Status, Thermal};
pub use pipeline::{Pipeline, PipelineState, STALL_TEXT, delay_limit_s};
pub use stages::{Operator, Refusal};
