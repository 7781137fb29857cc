//! The physics of the switchable-stiffness rig, as pure code.
//!
//! - [`params`]: rig parameters and the Table 5.1 presets;
//! - [`pulse`]: base excitations (versed sine 3.2, half sine, rectangular, impulse, decaying
//!   sinusoid 6.2.1, two-impulse shaker pulse 6.2.2, recorded data);
//! - [`propagator`] and [`engine`]: exact piecewise-linear simulation of the simple and
//!   compound models with ideal or RL coils, switch and impact instants located inside steps;
//! - [`sensor`]: accelerometer, conditioner and ADC model;
//! - [`laws`]: the switching laws (3.3, 4.3, 6.3, E4), one implementation for every user;
//! - [`theory`]: the thesis's closed forms;
//! - [`closed_form`]: the shock stage of the simple model solved exactly between switches;
//! - [`studies`]: the model studies behind `plant-sim sweep`;
//! - [`memo`]: the process-wide table those studies' results are kept in.

pub mod closed_form;
pub mod engine;
pub mod laws;
pub mod memo;
pub mod params;
pub mod propagator;
pub mod pulse;
pub mod sensor;
pub mod studies;
pub mod theory;

pub use engine::{Observation, Plant, PlantStats, Schedule, Watch};
pub use laws::ResidualForm;
pub use params::{CoilParams, CompoundParams, ParamError, Preset, RigParams};
pub use pulse::{BaseMotion, Pulse, Shape};
