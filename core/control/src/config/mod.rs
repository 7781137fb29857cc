//! rigd's configuration: TOML, defaults from the nylon 12 V preset, every value validated
//! with an error that names the key, the value and the allowed range.
//!
//! One section type per concern, each validated next to its fields ([`rig`], [`sensing`],
//! [`stages`], [`operation`], [`timing`]; the calibrations are rig-model's
//! [`Calibration`]); the parameters an operator may change at run time are the one table of
//! [`runtime_keys`].

mod check;
pub mod operation;
pub mod rig;
pub mod runtime_keys;
pub mod sensing;
pub mod stages;
pub mod timing;

use rig_model::sensor::Calibration;
use serde::{Deserialize, Serialize};

pub use check::{Word, parse_word};
pub use operation::{CoilConfig, ControlConfig, SafetyConfig};
pub use rig::RigConfig;
pub use rig_protocol::WaitMode;
pub use runtime_keys::{RUNTIME_KEYS, RuntimeKey};
pub use sensing::{ConditioningConfig, EstimatorConfig, EstimatorKind};
pub use stages::{
    Compensation, DelayConfig, MAX_DELAY_S, MonitorConfig, ResidualConfig, ShockConfig, ShockDetect,
};
pub use timing::{RealtimePolicy, TimingConfig};

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ConfigError {
    #[error("{key} = {value} is out of range: {allowed}")]
    OutOfRange {
        key: String,
        value: String,
        allowed: String,
    },
    #[error("{0}")]
    Parse(String),
    #[error("unknown parameter {0:?} (see `rigd --print-config` for the keys)")]
    UnknownKey(String),
}

/// The whole configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "arbitrary", derive(arbitrary::Arbitrary))]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    pub rig: RigConfig,
    /// Calibration of the mass channel (used by rig-daq to convert counts).
    pub calibration_mass: Calibration,
    /// Calibration of the base channel.
    pub calibration_base: Calibration,
    pub conditioning: ConditioningConfig,
    pub estimator: EstimatorConfig,
    pub shock: ShockConfig,
    pub residual: ResidualConfig,
    pub delay: DelayConfig,
    pub monitor: MonitorConfig,
    pub safety: SafetyConfig,
    pub control: ControlConfig,
    pub timing: TimingConfig,
    pub coil: CoilConfig,
}

impl Default for Config {
    fn default() -> Self {
        Self {
            rig: RigConfig::default(),
            calibration_mass: Calibration::mass_default(),
            calibration_base: Calibration::base_default(),
            conditioning: ConditioningConfig::default(),
            estimator: EstimatorConfig::default(),
            shock: ShockConfig::default(),
            residual: ResidualConfig::default(),
            delay: DelayConfig::default(),
            monitor: MonitorConfig::default(),
            safety: SafetyConfig::default(),
            control: ControlConfig::default(),
            timing: TimingConfig::default(),
            coil: CoilConfig::default(),
        }
    }
}

impl Config {
    /// Parses and validates a TOML configuration (missing keys take their defaults).
    pub fn from_toml(text: &str) -> Result<Self, ConfigError> {
        let cfg: Config = toml::from_str(text).map_err(|e| ConfigError::Parse(e.to_string()))?;
        cfg.validate()?;
        Ok(cfg)
    }

    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("the configuration always serialises")
    }

    /// Checks every value, section by section in the file's order; the error names the key,
    /// the value and the allowed range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.rig.validate()?;
        validate_calibrations(&self.calibration_mass, &self.calibration_base)?;
        self.conditioning.validate()?;
        self.estimator.validate()?;
        self.shock.validate()?;
        self.residual.validate()?;
        self.delay.validate()?;
        self.monitor.validate()?;
        self.safety.validate()?;
        self.control.validate()?;
        self.timing.validate()?;
        self.coil.validate()
    }
}

/// `[calibration_mass]` and `[calibration_base]`, in the file's order, by rig-model's checks
/// ([`Calibration::validate`]); rigd and rig-daq refuse them alike.
pub fn validate_calibrations(mass: &Calibration, base: &Calibration) -> Result<(), ConfigError> {
    mass.validate("calibration_mass")
        .map_err(ConfigError::Parse)?;
    base.validate("calibration_base")
        .map_err(ConfigError::Parse)
}

/// Whether a key shapes what a running pipeline decides. The keys that act only at start
/// (`control.start_armed`, `control.mode`: the state carries the mode and arming in force)
/// or on the process around the pipeline (`timing.*` but the rate) do not: a snapshot made
/// under other values of them carries on unchanged.
pub fn shapes_decisions(key: &str) -> bool {
    let start_only = matches!(key, "control.start_armed" | "control.mode");
    let process = key.starts_with("timing.") && key != "timing.rate_hz";
    !(start_only || process)
}

/// A configuration text's values, flattened: (`section.key`, the value as TOML writes it),
/// in key order. rigctl shows a recorded configuration by them; rigd and the replay compare
/// two by [`value_changes`].
pub fn flat_values(text: &str) -> Result<Vec<(String, String)>, toml::de::Error> {
    fn flatten(prefix: &str, t: &toml::Table, out: &mut Vec<(String, String)>) {
        for (k, v) in t {
            let key = if prefix.is_empty() {
                k.clone()
            } else {
                format!("{prefix}.{k}")
            };
            match v {
                toml::Value::Table(t) => flatten(&key, t, out),
                v => out.push((key, v.to_string())),
            }
        }
    }
    let table: toml::Table = text.parse()?;
    let mut out = Vec::new();
    flatten("", &table, &mut out);
    Ok(out)
}

/// What differs from one configuration text to another: (key, before, after) in key order,
/// a key missing on one side as None (an unreadable text has no values).
pub fn value_changes(before: &str, after: &str) -> Vec<(String, Option<String>, Option<String>)> {
    let map = |t: &str| -> std::collections::BTreeMap<String, String> {
        flat_values(t).unwrap_or_default().into_iter().collect()
    };
    let (a, b) = (map(before), map(after));
    let keys: std::collections::BTreeSet<&String> = a.keys().chain(b.keys()).collect();
    keys.into_iter()
        .filter(|k| a.get(*k) != b.get(*k))
        .map(|k| (k.clone(), a.get(k).cloned(), b.get(k).cloned()))
        .collect()
}

/// The dotted keys whose values differ between two configuration texts (missing on one
/// side counts), in key order; an unreadable text is named first.
pub fn differing_keys(a: &str, b: &str) -> Vec<String> {
    let unreadable = [a, b].iter().any(|t| flat_values(t).is_err());
    let keys = value_changes(a, b).into_iter().map(|(k, _, _)| k);
    unreadable
        .then(|| "(unreadable configuration)".to_string())
        .into_iter()
        .chain(keys)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn differing_keys_name_each_changed_dotted_key_and_only_those() {
        let a = Config::default();
        let mut b = a.clone();
        b.residual.hysteresis *= 2.0;
        b.control.start_armed = !b.control.start_armed;
        let keys = differing_keys(&a.to_toml(), &b.to_toml());
        assert_eq!(keys, ["control.start_armed", "residual.hysteresis"]);
        assert!(differing_keys(&a.to_toml(), &a.to_toml()).is_empty());
        assert!(!shapes_decisions("control.start_armed") && !shapes_decisions("timing.cpu"));
        assert!(shapes_decisions("timing.rate_hz") && shapes_decisions("residual.hysteresis"));
        // A key only one side has counts.
        assert_eq!(differing_keys("[x]\na = 1\n", ""), ["x.a"]);
    }
    use rig_protocol::{CoilState, Mode};

    #[test]
    fn defaults_are_nylon_12v_and_valid() {
        let c = Config::default();
        c.validate().unwrap();
        assert_eq!(c.rig.preset, "nylon-12v");
        assert!((c.rig.sigma() - 0.484).abs() < 1e-3);
        assert_eq!(c.control.mode, Mode::Combined);
        // The printed configuration parses back to the same thing.
        assert_eq!(Config::from_toml(&c.to_toml()).unwrap(), c);
    }

    #[test]
    fn bad_values_name_the_key_value_and_range() {
        let e = Config::from_toml("[residual]\nmin_dwell_s = 5.0\n")
            .unwrap_err()
            .to_string();
        assert_eq!(e, "residual.min_dwell_s = 5 is out of range: [0, 0.1] s");
        let e = Config::from_toml("[rig]\nk_off_npm = 2000.0\n")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("rig.k_off_npm = 2000"), "{e}");
        let e = Config::from_toml("[safety]\nsafe_coil = \"maybe\"\n")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("safety.safe_coil") && e.contains("on or off"),
            "{e}"
        );
        // Unknown keys are refused by name.
        let e = Config::from_toml("[residual]\nhysterisis = 0.1\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("hysterisis"), "{e}");
        let e = Config::from_toml("[timing]\nwait = \"sleep\"\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("timing.wait"), "{e}");
        let e = Config::from_toml("[control]\nmode = \"sideways\"\n")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("control.mode = \"sideways\" is out of range: combined, shock"),
            "{e}"
        );
    }

    #[test]
    fn coil_settings_are_validated_by_name() {
        let e = |text: &str| Config::from_toml(text).unwrap_err().to_string();
        assert_eq!(
            e("[coil]\nwarn_temperature_c = 110.0\n"),
            "coil.max_temperature_c = 105 is out of range: must be above coil.warn_temperature_c"
        );
        assert_eq!(
            e("[coil]\nambient_c = 95.0\n"),
            "coil.ambient_c = 95 is out of range: [-40, 60] °C"
        );
        assert_eq!(
            e("[coil]\nambient_c = 50.0\nwarn_temperature_c = 45.0\n"),
            "coil.warn_temperature_c = 45 is out of range: must be above coil.ambient_c"
        );
        assert!(e("[coil]\nsupply_v = 30.0\n").starts_with("coil.supply_v = 30"));
        assert!(e("[coil]\nresistance_ohm = 0.0\n").starts_with("coil.resistance_ohm = 0"));
        assert!(
            e("[coil]\nthermal_time_constant_s = 0.0\n")
                .starts_with("coil.thermal_time_constant_s = 0")
        );
        assert!(
            e("[coil]\nthermal_resistance_k_per_w = -1.0\n")
                .starts_with("coil.thermal_resistance_k_per_w = -1")
        );
        assert!(e("[coil]\nmax_temperature_c = 250.0\n").contains("class H"));
        assert!(e("[coil]\nsupply = 12.0\n").contains("supply"));
        let c =
            Config::from_toml("[coil]\nsupply_v = 18.0\nthermal_time_constant_s = 2.0\n").unwrap();
        assert_eq!(
            (c.coil.supply_v, c.coil.thermal_time_constant_s),
            (18.0, 2.0)
        );
        assert_eq!(c.coil.resistance_ohm, 18.82);
        assert!(
            Config::default()
                .to_toml()
                .contains("[coil]\nsupply_v = 12.0")
        );
    }

    #[test]
    fn word_settings_are_typed_and_written_as_before() {
        let text = "[safety]\nsafe_coil = \"on\"\nidle_coil = \"off\"\n\
                    [control]\nmode = \"passive-off\"\n[timing]\nwait = \"busy\"\n";
        let c = Config::from_toml(text).unwrap();
        assert_eq!(
            (c.safety.safe_coil, c.safety.idle_coil),
            (CoilState::On, CoilState::Off)
        );
        assert_eq!(c.control.mode, Mode::PassiveOff);
        assert_eq!(c.timing.wait, WaitMode::Busy);
        let printed = Config::default().to_toml();
        for line in [
            "safe_coil = \"off\"",
            "idle_coil = \"on\"",
            "mode = \"combined\"",
            "wait = \"anticipate\"",
        ] {
            assert!(printed.contains(line), "{line} in\n{printed}");
        }
        assert_eq!(
            parse_word::<WaitMode>("timing.wait", "event"),
            Ok(WaitMode::Event)
        );
        assert_eq!(
            parse_word::<WaitMode>("timing.wait", "sleep")
                .unwrap_err()
                .to_string(),
            "timing.wait = \"sleep\" is out of range: busy, event or anticipate"
        );
    }

    #[test]
    fn the_rig_is_rig_models() {
        let r = RigConfig::default();
        let p = r.params();
        assert_eq!(
            (p.k_on_npm, p.k_off_npm, p.mass_kg),
            (r.k_on_npm, r.k_off_npm, r.mass_kg)
        );
        assert!(
            (p.zeta_on() - r.zeta_on).abs() < 1e-12 && (p.zeta_off() - r.zeta_off).abs() < 1e-12
        );
        assert_eq!(r.sigma(), p.sigma());
        assert_eq!(r.mean_period(), p.mean_period());
    }
}
