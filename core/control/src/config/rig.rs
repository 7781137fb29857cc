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

    /// When `preset` names a preset of Table 5.1 whose values are not the ones given: what
    /// differs, with the preset's values. The values are the rig the controller models; the
    /// name only says where they came from, so a `[rig]` that gives the name alone models
    /// the default rig, not the named one, and says so here.
    pub fn preset_disagreement(&self) -> Option<String> {
        let p = Preset::parse(&self.preset).ok()?;
        let want = Self::from_preset(p);
        let differ = |a: f64, b: f64| (a - b).abs() > 1e-9 * a.abs().max(b.abs());
        let keys: Vec<String> = [
            ("mass_kg", self.mass_kg, want.mass_kg),
            ("k_on_npm", self.k_on_npm, want.k_on_npm),
            ("k_off_npm", self.k_off_npm, want.k_off_npm),
            ("zeta_on", self.zeta_on, want.zeta_on),
            ("zeta_off", self.zeta_off, want.zeta_off),
        ]
        .into_iter()
        .filter(|&(_, have, w)| differ(have, w))
        .map(|(k, have, w)| format!("{k} = {have} (the preset's: {w})"))
        .collect();
        (!keys.is_empty()).then(|| {
            format!(
                "[rig] preset = {:?} but {}: the values are the rig modelled; write the \
                 preset's values (`rigd --print-config` shows what is used) or change the name",
                self.preset,
                keys.join(", ")
            )
        })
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_preset_named_without_its_values_is_told() {
        for p in Preset::ALL {
            assert_eq!(
                RigConfig::from_preset(p).preset_disagreement(),
                None,
                "{p:?}"
            );
        }
        // The name alone: the default values, not the named rig's.
        let named = RigConfig {
            preset: "nylon-18v".into(),
            ..RigConfig::default()
        };
        let w = named.preset_disagreement().expect("told");
        assert!(w.contains("k_on_npm = 936.6 (the preset's: 1073)"), "{w}");
        assert!(!w.contains("mass_kg"), "{w}");
        // A name that is no preset, or none: nothing to compare.
        for name in ["my-rig", ""] {
            let own = RigConfig {
                preset: name.into(),
                k_on_npm: 1000.0,
                ..RigConfig::default()
            };
            assert_eq!(own.preset_disagreement(), None);
        }
    }
}
