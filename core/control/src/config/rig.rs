//! `[rig]`: the rig as the controller models it.

use rig_model::{Preset, RigParams};
use serde::{Deserialize, Serialize};

use super::ConfigError;
use super::check::{out_of_range, range};

/// The rig as the controller models it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "arbitrary", derive(arbitrary::Arbitrary))]
#[serde(deny_unknown_fields, default)]
pub struct RigConfig {
    /// Preset the values below came from (informative).
    pub preset: String,
    pub mass_kg: f64,
    /// Stiffness with the coils on, `k`, N/m.
    pub k_on_npm: f64,
    /// Stiffness with the coils off, `k − Δk`, N/m.
    pub k_off_npm: f64,
    /// Damping ratio with the coils on.
    pub zeta_on: f64,
    /// Damping ratio with the coils off.
    pub zeta_off: f64,
}

impl RigConfig {
    pub fn from_preset(p: Preset) -> Self {
        let r = p.params();
        let (zeta_off, zeta_on) = p.damping_ratios();
        Self {
            preset: p.name().into(),
            mass_kg: r.mass_kg,
            k_on_npm: r.k_on_npm,
            k_off_npm: r.k_off_npm,
            zeta_on,
            zeta_off,
        }
    }

    /// The rig as rig-model describes it: σ, the periods, `(k, c)` per state come from
    /// there. An ideal coil: the controller models the stiffness that acts (read-back or
    /// delay line), not the coil current.
    pub fn params(&self) -> RigParams {
        RigParams::from_damping_ratios(
            self.mass_kg,
            self.k_on_npm,
            self.k_off_npm,
            self.zeta_on,
            self.zeta_off,
        )
    }

    /// `σ = Δk/k` (3.12), [`RigParams::sigma`].
    pub fn sigma(&self) -> f64 {
        self.params().sigma()
    }

    /// Mean period `T_m = T_on/2 + T_off/2` (4.6, App. D), [`RigParams::mean_period`], s.
    pub fn mean_period(&self) -> f64 {
        self.params().mean_period()
    }
}

impl Default for RigConfig {
    fn default() -> Self {
        Self::from_preset(Preset::Nylon12V)
    }
}

impl RigConfig {
    /// `rig.*`: positive mass and stiffnesses, `k_off ≤ k_on` (σ in [0, 1)), damping below 0.7.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let r = self;
        range("rig.mass_kg", r.mass_kg, 1e-4, 1e3, "[0.0001, 1000] kg")?;
        range("rig.k_on_npm", r.k_on_npm, 1e-3, 1e9, "[0.001, 1e9] N/m")?;
        if !(r.k_off_npm > 0.0 && r.k_off_npm <= r.k_on_npm) {
            return Err(out_of_range(
                "rig.k_off_npm",
                r.k_off_npm,
                "must be > 0 and <= rig.k_on_npm (σ in [0, 1))",
            ));
        }
        range("rig.zeta_on", r.zeta_on, 0.0, 0.7, "[0, 0.7]")?;
        range("rig.zeta_off", r.zeta_off, 0.0, 0.7, "[0, 0.7]")?;
        Ok(())
    }
}
