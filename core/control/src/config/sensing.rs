//! `[conditioning]` and `[estimator]`: what is done to the samples before the laws see
//! them.

use serde::{Deserialize, Serialize};

use super::ConfigError;
use super::check::{finite, out_of_range, range};

/// Conditioning of the samples.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "arbitrary", derive(arbitrary::Arbitrary))]
#[serde(deny_unknown_fields, default)]
pub struct ConditioningConfig {
    /// Measure the sensor offsets over the first samples while the rig is at rest.
    pub auto_zero: bool,
    /// Length of that measurement, s.
    pub zero_window_s: f64,
    /// Offsets to remove when auto_zero is off (or before it finished), m/s².
    pub base_offset_mps2: f64,
    pub mass_offset_mps2: f64,
    /// Samples beyond this magnitude are implausible and rejected, m/s².
    pub max_abs_accel_mps2: f64,
    /// This many invalid samples (NaN, saturated, implausible) in a row latch a fault.
    pub max_invalid_run: u32,
}

impl Default for ConditioningConfig {
    fn default() -> Self {
        Self {
            auto_zero: true,
            zero_window_s: 0.05,
            base_offset_mps2: 0.0,
            mass_offset_mps2: 0.0,
            max_abs_accel_mps2: 500.0,
            max_invalid_run: 20,
        }
    }
}

impl ConditioningConfig {
    /// `conditioning.*`.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let c = self;
        range(
            "conditioning.zero_window_s",
            c.zero_window_s,
            0.001,
            10.0,
            "[0.001, 10] s",
        )?;
        range(
            "conditioning.max_abs_accel_mps2",
            c.max_abs_accel_mps2,
            1.0,
            1e5,
            "[1, 1e5] m/s²",
        )?;
        finite("conditioning.base_offset_mps2", c.base_offset_mps2)?;
        finite("conditioning.mass_offset_mps2", c.mass_offset_mps2)?;
        if c.max_invalid_run == 0 || c.max_invalid_run > 100_000 {
            return Err(out_of_range(
                "conditioning.max_invalid_run",
                c.max_invalid_run,
                "[1, 100000] samples",
            ));
        }
        Ok(())
    }
}

/// How the mass's absolute displacement and velocity are estimated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "arbitrary", derive(arbitrary::Arbitrary))]
#[serde(rename_all = "kebab-case")]
pub enum EstimatorKind {
    /// Kalman filter on the rig model with the known piecewise stiffness (default).
    Observer,
    /// Two leaky (high-passed) integrators, like the rig's analogue circuit.
    Integrator,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "arbitrary", derive(arbitrary::Arbitrary))]
#[serde(deny_unknown_fields, default)]
pub struct EstimatorConfig {
    pub kind: EstimatorKind,
    /// Corner frequency of the leaky integrators (integrator kind, and the base's
    /// displacement in both kinds), Hz.
    pub highpass_hz: f64,
    /// Accelerometer noise assumed by the observer, m/s² rms.
    pub accel_noise_mps2: f64,
    /// Unmodelled force per unit mass assumed by the observer, m/s² rms.
    pub model_noise_mps2: f64,
    /// Measure the sensors' noise during the auto-zero window and retune the observer, the
    /// hysteresis and the start/stop amplitudes to it (else `accel_noise_mps2` is used).
    pub adapt_noise: bool,
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        Self {
            kind: EstimatorKind::Observer,
            highpass_hz: 0.5,
            accel_noise_mps2: 0.03,
            model_noise_mps2: 0.3,
            adapt_noise: true,
        }
    }
}

impl EstimatorConfig {
    /// `estimator.*`.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let e = self;
        range(
            "estimator.highpass_hz",
            e.highpass_hz,
            0.01,
            5.0,
            "[0.01, 5] Hz (well below the rig's 12-23 Hz)",
        )?;
        range(
            "estimator.accel_noise_mps2",
            e.accel_noise_mps2,
            1e-6,
            100.0,
            "[1e-6, 100] m/s²",
        )?;
        range(
            "estimator.model_noise_mps2",
            e.model_noise_mps2,
            1e-6,
            1000.0,
            "[1e-6, 1000] m/s²",
        )?;
        Ok(())
    }
}
