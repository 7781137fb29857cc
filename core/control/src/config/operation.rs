//! `[safety]`, `[control]` and `[coil]`: the safe and idle coil states, the operating mode,
//! the coils and their thermal guard.

use rig_protocol::{CoilState, Mode};
use serde::{Deserialize, Serialize};

use super::ConfigError;
use super::check::word;
use super::check::{above, out_of_range, range};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "arbitrary", derive(arbitrary::Arbitrary))]
#[serde(deny_unknown_fields, default)]
pub struct SafetyConfig {
    /// Coil state commanded on faults, timeouts and shutdown: off (de-energised) or on.
    #[serde(serialize_with = "word::write", deserialize_with = "word::safe_coil")]
    pub safe_coil: CoilState,
    /// Coil state while idle, armed and settled: on (the rig's design stiffness) or off.
    #[serde(serialize_with = "word::write", deserialize_with = "word::idle_coil")]
    pub idle_coil: CoilState,
    /// Samples stopping for this long command the safe state, ms (wall clock).
    pub sample_timeout_ms: u64,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        Self {
            safe_coil: CoilState::Off,
            idle_coil: CoilState::On,
            sample_timeout_ms: 50,
        }
    }
}

impl SafetyConfig {
    /// `safety.*`.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.sample_timeout_ms == 0 || self.sample_timeout_ms > 60_000 {
            return Err(out_of_range(
                "safety.sample_timeout_ms",
                self.sample_timeout_ms,
                "[1, 60000] ms",
            ));
        }
        Ok(())
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "arbitrary", derive(arbitrary::Arbitrary))]
#[serde(deny_unknown_fields, default)]
pub struct ControlConfig {
    /// combined (default), shock, residual, passive-on, passive-off.
    #[serde(serialize_with = "word::write", deserialize_with = "word::mode")]
    pub mode: Mode,
    /// Arm at start (otherwise wait for `rigctl arm`).
    pub start_armed: bool,
    /// After a settled shock, arm again once the rig has been quiet this long, s.
    pub rearm_after_s: f64,
}

impl Default for ControlConfig {
    fn default() -> Self {
        Self {
            mode: Mode::Combined,
            start_armed: false,
            rearm_after_s: 0.5,
        }
    }
}

impl ControlConfig {
    /// `control.*`.
    pub fn validate(&self) -> Result<(), ConfigError> {
        range(
            "control.rearm_after_s",
            self.rearm_after_s,
            0.0,
            3600.0,
            "[0, 3600] s",
        )?;
        Ok(())
    }
}

/// The coils and their thermal guard ([`crate::thermal`]).
///
/// Defaults: the thesis's rig at 12 V (nylon-12v, the default preset; set 18 for the 18 V
/// presets). `resistance_ohm` is one coil's: rig-model's 18.82 Ω (6.5) is the two in
/// parallel, so taken per coil the model assumes twice the power a coil really takes (7.7
/// W at 12 V, 17 W at 18 V, V²/18.82 Ω): it errs hot. `R_th` 6 K/W and `τ` 300 s
/// (a heat capacity of 50 J/K, some 120 g of copper and iron) are a small bobbin in still
/// air on an aluminium frame; held on, the winding settles at 71 °C at 12 V and would
/// reach 128 °C at 18 V. The limits are for class B (130 °C) insulation with a 25 K
/// allowance for the hot spot above the mean winding temperature the model gives: maximum
/// 105 °C, warning 90 °C.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "arbitrary", derive(arbitrary::Arbitrary))]
#[serde(deny_unknown_fields, default)]
pub struct CoilConfig {
    /// Supply voltage at level 1, V.
    pub supply_v: f64,
    /// Resistance of one coil, Ω.
    pub resistance_ohm: f64,
    /// Thermal resistance winding to ambient, K/W.
    pub thermal_resistance_k_per_w: f64,
    /// Thermal time constant `R_th·C` of a winding, s.
    pub thermal_time_constant_s: f64,
    /// Ambient temperature (and the windings' at start), °C.
    pub ambient_c: f64,
    /// Above this the coils are de-energised and a `thermal` fault latches, °C.
    pub max_temperature_c: f64,
    /// Above this an alarm is raised, and `rigctl reset` of the thermal fault waits for
    /// the windings to cool below it, °C.
    pub warn_temperature_c: f64,
}

impl Default for CoilConfig {
    fn default() -> Self {
        Self {
            supply_v: 12.0,
            resistance_ohm: rig_model::params::RIG_COIL_RESISTANCE_OHM,
            thermal_resistance_k_per_w: 6.0,
            thermal_time_constant_s: 300.0,
            ambient_c: 25.0,
            max_temperature_c: 105.0,
            warn_temperature_c: 90.0,
        }
    }
}

impl CoilConfig {
    /// `coil.*`: the limits in order, ambient < warning < maximum.
    pub fn validate(&self) -> Result<(), ConfigError> {
        range("coil.supply_v", self.supply_v, 0.1, 24.0, "[0.1, 24] V")?;
        let r = self.resistance_ohm;
        range("coil.resistance_ohm", r, 0.1, 1e4, "[0.1, 1e4] Ω")?;
        range(
            "coil.thermal_resistance_k_per_w",
            self.thermal_resistance_k_per_w,
            0.01,
            1000.0,
            "[0.01, 1000] K/W",
        )?;
        range(
            "coil.thermal_time_constant_s",
            self.thermal_time_constant_s,
            0.1,
            1e5,
            "[0.1, 1e5] s",
        )?;
        range(
            "coil.ambient_c",
            self.ambient_c,
            -40.0,
            60.0,
            "[-40, 60] °C",
        )?;
        range(
            "coil.warn_temperature_c",
            self.warn_temperature_c,
            -40.0,
            200.0,
            "[-40, 200] °C",
        )?;
        let warn = ("coil.warn_temperature_c", self.warn_temperature_c);
        above(warn, ("coil.ambient_c", self.ambient_c))?;
        range(
            "coil.max_temperature_c",
            self.max_temperature_c,
            0.0,
            200.0,
            "[0, 200] °C (class H insulation is 180 °C)",
        )?;
        above(("coil.max_temperature_c", self.max_temperature_c), warn)
    }
}
