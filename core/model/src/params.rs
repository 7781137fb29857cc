//! Rig parameters and the four presets of Table 5.1.

use serde::{Deserialize, Serialize};

/// Errors in rig parameters.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ParamError {
    #[error("{key} = {value} is out of range: {allowed}")]
    OutOfRange {
        key: &'static str,
        value: f64,
        allowed: &'static str,
    },
    #[error("unknown preset {0:?}: use nylon-12v, nylon-18v, titanium-12v or titanium-18v")]
    UnknownPreset(String),
}

fn check(key: &'static str, value: f64, ok: bool, allowed: &'static str) -> Result<(), ParamError> {
    if ok && value.is_finite() {
        Ok(())
    } else {
        Err(ParamError::OutOfRange {
            key,
            value,
            allowed,
        })
    }
}

/// The four measured rig states of Table 5.1.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Preset {
    Nylon12V,
    Nylon18V,
    Titanium12V,
    Titanium18V,
}

impl Preset {
    pub const ALL: [Preset; 4] = [
        Preset::Nylon12V,
        Preset::Nylon18V,
        Preset::Titanium12V,
        Preset::Titanium18V,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Preset::Nylon12V => "nylon-12v",
            Preset::Nylon18V => "nylon-18v",
            Preset::Titanium12V => "titanium-12v",
            Preset::Titanium18V => "titanium-18v",
        }
    }

    pub fn parse(name: &str) -> Result<Self, ParamError> {
        Self::ALL
            .into_iter()
            .find(|p| p.name() == name)
            .ok_or_else(|| ParamError::UnknownPreset(name.to_owned()))
    }

    /// Table 5.1: (f_off Hz, ζ_off, k_off N/m, f_on Hz, ζ_on, k_on N/m, supply V).
    fn table(self) -> (f64, f64, f64, f64, f64, f64, f64) {
        match self {
            Preset::Nylon12V => (12.75, 0.034, 483.3, 17.75, 0.045, 936.6, 12.0),
            Preset::Nylon18V => (12.75, 0.034, 483.3, 19.00, 0.039, 1073.0, 18.0),
            Preset::Titanium12V => (17.62, 0.064, 922.9, 21.50, 0.072, 1374.0, 12.0),
            Preset::Titanium18V => (17.62, 0.064, 922.9, 22.87, 0.030, 1556.0, 18.0),
        }
    }

    /// Natural frequencies of Table 5.1 (off, on), Hz.
    pub fn frequencies_hz(self) -> (f64, f64) {
        let t = self.table();
        (t.0, t.3)
    }

    /// Damping ratios of Table 5.1 (off, on).
    pub fn damping_ratios(self) -> (f64, f64) {
        let t = self.table();
        (t.1, t.4)
    }

    /// Rig parameters of this preset (ideal coil replaced by the rig's RL coil).
    pub fn params(self) -> RigParams {
        let (_, zeta_off, k_off, _, zeta_on, k_on, supply) = self.table();
        RigParams {
            coil: CoilParams::Rl {
                inductance_h: RIG_COIL_INDUCTANCE_H,
                resistance_ohm: RIG_COIL_RESISTANCE_OHM,
                supply_v: supply,
            },
            ..RigParams::from_damping_ratios(RIG_MASS_KG, k_on, k_off, zeta_on, zeta_off)
        }
    }
}

/// Isolated mass of the rig: magnets and aluminium ring (5.2), kg.
pub const RIG_MASS_KG: f64 = 0.0753;
/// Equivalent inductance of the two electromagnets in parallel (6.5), H.
pub const RIG_COIL_INDUCTANCE_H: f64 = 2.55e-3;
/// Equivalent resistance of the two electromagnets in parallel (6.5), Ω.
pub const RIG_COIL_RESISTANCE_OHM: f64 = 18.82;

/// Viscous damping constant `c = 2 ζ √(k m)` for damping ratio ζ at stiffness k.
pub fn damping_constant(zeta: f64, k: f64, m: f64) -> f64 {
    2.0 * zeta * (k * m).sqrt()
}

/// Stiffness ratio `σ = Δk/k = 1 − k_off/k_on` from the stiffnesses with the coils off and
/// on (3.12).
pub fn sigma_3_12(k_off: f64, k_on: f64) -> f64 {
    1.0 - k_off / k_on
}

/// Stiffness ratio `σ = 1 − (f_off/f_on)²` from the natural frequencies with the coils off
/// and on (5.1), in Hz or rad/s alike.
pub fn sigma_5_1(f_off: f64, f_on: f64) -> f64 {
    let r = f_off / f_on;
    1.0 - r * r
}

/// How the coil drive becomes stiffness.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum CoilParams {
    /// The stiffness changes the instant the (delayed) command is applied.
    Ideal,
    /// RL circuit: `di/dt = (V·level − R i)/L`; the stiffness and damping follow `i/I_on`
    /// linearly, `I_on = V/R` (the magnet force gradient is proportional to the current).
    Rl {
        inductance_h: f64,
        resistance_ohm: f64,
        supply_v: f64,
    },
}

impl CoilParams {
    /// Current time constant `L/R`, s (0 for an ideal coil).
    pub fn time_constant_s(&self) -> f64 {
        match *self {
            CoilParams::Ideal => 0.0,
            CoilParams::Rl {
                inductance_h,
                resistance_ohm,
                ..
            } => inductance_h / resistance_ohm,
        }
    }

    /// Steady current with the coils fully on, A (0 for an ideal coil).
    pub fn on_current_a(&self) -> f64 {
        match *self {
            CoilParams::Ideal => 0.0,
            CoilParams::Rl {
                resistance_ohm,
                supply_v,
                ..
            } => supply_v / resistance_ohm,
        }
    }
}

/// The secondary mass of the compound model (3.4, 4.3).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CompoundParams {
    /// Mass ratio `μ = Δm/m` (3.13).
    pub mu: f64,
    /// Viscous damping of the secondary system (`Δm` on `Δk`), N·s/m. The primary keeps the
    /// rig's damping (3.4.4).
    pub c_secondary_nspm: f64,
}

/// Parameters of the mechanical rig.
///
/// Coils on: stiffness `k` (`k_on`), coils off: `k − Δk` (`k_off`); `σ = Δk/k` (3.12).
/// The damping constant may differ between the two states (Table 5.1 measured different ζ).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RigParams {
    pub mass_kg: f64,
    pub k_on_npm: f64,
    pub k_off_npm: f64,
    pub c_on_nspm: f64,
    pub c_off_nspm: f64,
    pub coil: CoilParams,
    /// `Some` for the compound model: the switchable element is `Δm` on `Δk`.
    pub compound: Option<CompoundParams>,
}

impl RigParams {
    /// A rig from `k`, `σ` and one damping ratio ζ = c/(2√(km)) held as a fixed constant
    /// `c` in both states (the convention of 3.3.4 and 4.2.1), ideal coil.
    pub fn from_sigma(mass_kg: f64, k_on_npm: f64, sigma: f64, zeta: f64) -> Self {
        let c = damping_constant(zeta, k_on_npm, mass_kg);
        Self {
            mass_kg,
            k_on_npm,
            k_off_npm: k_on_npm * (1.0 - sigma),
            c_on_nspm: c,
            c_off_nspm: c,
            coil: CoilParams::Ideal,
            compound: None,
        }
    }

    /// A rig from its two stiffnesses and the damping ratio measured in each (as Table 5.1
    /// gives them), `c = 2ζ√(km)` per state; ideal coil.
    pub fn from_damping_ratios(
        mass_kg: f64,
        k_on_npm: f64,
        k_off_npm: f64,
        zeta_on: f64,
        zeta_off: f64,
    ) -> Self {
        Self {
            mass_kg,
            k_on_npm,
            k_off_npm,
            c_on_nspm: damping_constant(zeta_on, k_on_npm, mass_kg),
            c_off_nspm: damping_constant(zeta_off, k_off_npm, mass_kg),
            coil: CoilParams::Ideal,
            compound: None,
        }
    }

    /// A normalised rig: m = 1 kg, ω_on = 2π rad/s (T_on = 1 s), so times are in units of
    /// the high-stiffness period and τ/T is the pulse duration in seconds.
    pub fn normalised(sigma: f64, zeta: f64) -> Self {
        let w = 2.0 * std::f64::consts::PI;
        Self::from_sigma(1.0, w * w, sigma, zeta)
    }

    /// Stiffness ratio `σ = Δk/k` (3.12).
    pub fn sigma(&self) -> f64 {
        sigma_3_12(self.k_off_npm, self.k_on_npm)
    }

    /// `Δk`, N/m.
    pub fn delta_k(&self) -> f64 {
        self.k_on_npm - self.k_off_npm
    }

    /// ω of the high-stiffness (coils on) state, rad/s (3.6).
    pub fn omega_on(&self) -> f64 {
        (self.k_on_npm / self.mass_kg).sqrt()
    }

    /// ω of the low-stiffness (coils off) state of the simple model, rad/s (3.7).
    pub fn omega_off(&self) -> f64 {
        (self.k_off_npm / self.mass_kg).sqrt()
    }

    /// Natural period of the coils-on state `T_on`, s.
    pub fn period_on(&self) -> f64 {
        2.0 * std::f64::consts::PI / self.omega_on()
    }

    /// Natural period of the coils-off state `T_off`, s.
    pub fn period_off(&self) -> f64 {
        2.0 * std::f64::consts::PI / self.omega_off()
    }

    /// Mean period `T_m = T_on/2 + T_off/2` (4.6, App. D).
    pub fn mean_period(&self) -> f64 {
        0.5 * (self.period_on() + self.period_off())
    }

    /// Damping ratio of the coils-on state, `c_on / (2√(k m))` (4.14).
    pub fn zeta_on(&self) -> f64 {
        self.c_on_nspm / (2.0 * (self.k_on_npm * self.mass_kg).sqrt())
    }

    /// Damping ratio of the coils-off state, `c_off / (2√((k−Δk) m))` (4.15).
    pub fn zeta_off(&self) -> f64 {
        self.c_off_nspm / (2.0 * (self.k_off_npm * self.mass_kg).sqrt())
    }

    /// Natural frequency of the coils-on state, Hz.
    pub fn f_on_hz(&self) -> f64 {
        self.omega_on() / (2.0 * std::f64::consts::PI)
    }

    /// Stiffness and damping of a coil state: `(k, c_on)` on, `(k − Δk, c_off)` off.
    #[inline]
    pub fn k_c(&self, on: bool) -> (f64, f64) {
        if on {
            (self.k_on_npm, self.c_on_nspm)
        } else {
            (self.k_off_npm, self.c_off_nspm)
        }
    }

    /// Stiffness and damping for a coil drive fraction `f` in 0..=1.
    pub fn k_c_at(&self, f: f64) -> (f64, f64) {
        (
            self.k_off_npm + (self.k_on_npm - self.k_off_npm) * f,
            self.c_off_nspm + (self.c_on_nspm - self.c_off_nspm) * f,
        )
    }

    pub fn validate(&self) -> Result<(), ParamError> {
        check(
            "mass_kg",
            self.mass_kg,
            self.mass_kg > 0.0,
            "must be > 0 kg",
        )?;
        check(
            "k_on_npm",
            self.k_on_npm,
            self.k_on_npm > 0.0,
            "must be > 0 N/m",
        )?;
        check(
            "k_off_npm",
            self.k_off_npm,
            self.k_off_npm > 0.0 && self.k_off_npm <= self.k_on_npm,
            "must be > 0 and <= k_on_npm (σ in [0, 1))",
        )?;
        check(
            "c_on_nspm",
            self.c_on_nspm,
            self.c_on_nspm >= 0.0,
            "must be >= 0 N·s/m",
        )?;
        check(
            "c_off_nspm",
            self.c_off_nspm,
            self.c_off_nspm >= 0.0,
            "must be >= 0 N·s/m",
        )?;
        // Overdamped states are allowed by the integrator, but the laws assume oscillation.
        check(
            "zeta_on",
            self.zeta_on(),
            self.zeta_on() < 1.0,
            "damping ratio must be < 1 (the laws need an oscillating rig)",
        )?;
        if let CoilParams::Rl {
            inductance_h,
            resistance_ohm,
            supply_v,
        } = self.coil
        {
            check(
                "coil.inductance_h",
                inductance_h,
                inductance_h > 0.0,
                "must be > 0 H",
            )?;
            check(
                "coil.resistance_ohm",
                resistance_ohm,
                resistance_ohm > 0.0,
                "must be > 0 Ω",
            )?;
            check(
                "coil.supply_v",
                supply_v,
                supply_v > 0.0 && supply_v <= 24.0,
                "must be in (0, 24] V (the electromagnets' rating; 18 V is the thesis's limit for heating)",
            )?;
        }
        if let Some(c) = self.compound {
            check(
                "compound.mu",
                c.mu,
                c.mu > 0.0 && c.mu < 1.0,
                "must be in (0, 1)",
            )?;
            check(
                "compound.c_secondary_nspm",
                c.c_secondary_nspm,
                c.c_secondary_nspm >= 0.0,
                "must be >= 0",
            )?;
            check(
                "sigma",
                self.sigma(),
                self.sigma() > 0.0,
                "the compound model needs Δk > 0",
            )?;
        }
        Ok(())
    }

    /// Compound model: primary natural frequency `ω_p = √((k−Δk)/(m−Δm))` (3.18, 4.26).
    pub fn omega_primary(&self) -> Option<f64> {
        self.compound
            .map(|c| (self.k_off_npm / (self.mass_kg * (1.0 - c.mu))).sqrt())
    }

    /// Compound model: secondary natural frequency `ω_s = √(Δk/Δm)` (3.19, 4.27).
    pub fn omega_secondary(&self) -> Option<f64> {
        self.compound
            .map(|c| (self.delta_k() / (self.mass_kg * c.mu)).sqrt())
    }

    /// Compound model: frequency ratio `Ω = ω_s/ω_p` (3.25, 3.28).
    pub fn omega_ratio(&self) -> Option<f64> {
        Some(self.omega_secondary()? / self.omega_primary()?)
    }

    /// Turns this rig into the compound model with frequency ratio Ω, choosing `μ` by (4.43).
    pub fn with_compound_omega(mut self, omega_ratio: f64, c_secondary_nspm: f64) -> Self {
        self.compound = Some(CompoundParams {
            mu: crate::theory::mu_for_omega(self.sigma(), omega_ratio),
            c_secondary_nspm,
        });
        self
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_reproduce_table_5_1() {
        for p in Preset::ALL {
            let r = p.params();
            let (f_off, f_on) = p.frequencies_hz();
            let (z_off, z_on) = p.damping_ratios();
            let two_pi = 2.0 * std::f64::consts::PI;
            // The table's k and f are rounded independently: agree to 0.1 %.
            assert!((r.omega_on() / two_pi / f_on - 1.0).abs() < 1e-3, "{p:?}");
            assert!((r.omega_off() / two_pi / f_off - 1.0).abs() < 1e-3, "{p:?}");
            assert!((r.zeta_on() - z_on).abs() < 1e-12);
            assert!((r.zeta_off() - z_off).abs() < 1e-12);
            r.validate().unwrap();
        }
        // σ of Table 5.1 for nylon agrees with (5.1) on its frequencies. For titanium the
        // table prints 0.314 and 0.415, but its own frequencies and stiffnesses give 0.328 and
        // 0.407 by (5.1) or by Δk/k; the presets follow the measured k (and f), so σ does too.
        let sigmas = [0.484, 0.550, 0.328, 0.407];
        for (p, s) in Preset::ALL.into_iter().zip(sigmas) {
            let (f_off, f_on) = p.frequencies_hz();
            assert!((p.params().sigma() - s).abs() < 1.5e-3, "{p:?}");
            assert!((sigma_5_1(f_off, f_on) - s).abs() < 1.5e-3, "{p:?} (5.1)");
        }
        assert_eq!(Preset::parse("titanium-18v"), Ok(Preset::Titanium18V));
        assert!(Preset::parse("steel").is_err());
    }

    #[test]
    fn a_rig_from_damping_ratios_has_them_back() {
        let r = RigParams::from_damping_ratios(0.0753, 936.6, 483.3, 0.045, 0.034);
        assert!((r.zeta_on() - 0.045).abs() < 1e-12 && (r.zeta_off() - 0.034).abs() < 1e-12);
        assert_eq!(r.k_c(true), (936.6, r.c_on_nspm));
        assert_eq!(r.k_c(false), (483.3, r.c_off_nspm));
        assert!((r.f_on_hz() - 17.75).abs() < 0.02, "Table 5.1");
        assert_eq!(r.coil, CoilParams::Ideal);
    }

    #[test]
    fn rl_coil_constants() {
        let c = Preset::Nylon12V.params().coil;
        assert!((c.time_constant_s() - 1.355e-4).abs() < 1e-6);
        assert!((c.on_current_a() - 0.6376).abs() < 1e-3);
    }

    #[test]
    fn validation_names_the_key() {
        let mut r = Preset::Nylon12V.params();
        r.k_off_npm = 2000.0;
        let e = r.validate().unwrap_err().to_string();
        assert!(e.contains("k_off_npm = 2000"), "{e}");
    }

    #[test]
    fn compound_frequency_ratio_round_trips() {
        let r = RigParams::normalised(0.5, 0.0).with_compound_omega(3.0, 0.0);
        assert!((r.compound.unwrap().mu - 0.1).abs() < 1e-12); // table 3.1
        assert!((r.omega_ratio().unwrap() - 3.0).abs() < 1e-12);
    }
}
