//! The parameters an operator may change at run time (`rigctl set KEY=VALUE`): one table.
//!
//! A run-time key is one entry of [`RUNTIME_KEYS`]: its name, how its value is read and
//! written as a number, and for an enumeration the words of its codes. [`Config::get`],
//! [`Config::with`], rigctl's words (`residual.law=accel-vel`) and the fuzz target all read
//! it. The value's range is its section's validation, which [`Config::with`] runs on the whole
//! configuration, so a run-time change is refused exactly as the same value in the file.

use rig_model::ResidualForm;

use super::check::out_of_range;
use super::stages::{Compensation, ShockDetect};
use super::{Config, ConfigError};

/// One run-time parameter.
pub struct RuntimeKey {
    /// `section.field`, as in the TOML.
    pub key: &'static str,
    /// An enumeration's words, in code order (`residual.law`: 0 = disp-vel, 1 = accel-vel,
    /// 2 = inverted); empty for a number.
    pub words: &'static [&'static str],
    get: fn(&Config) -> f64,
    set: fn(&mut Config, f64) -> Result<(), ConfigError>,
}

impl RuntimeKey {
    /// The entry of `key`.
    pub fn find(key: &str) -> Option<&'static RuntimeKey> {
        RUNTIME_KEYS.iter().find(|k| k.key == key)
    }

    /// The code of one of an enumeration's words.
    pub fn code_of(&self, word: &str) -> Option<f64> {
        self.words.iter().position(|w| *w == word).map(|i| i as f64)
    }

    /// The current value, as a number (an enumeration's code).
    pub fn get(&self, c: &Config) -> f64 {
        (self.get)(c)
    }
}

impl std::fmt::Debug for RuntimeKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.key)
    }
}

/// `v` as a whole number (a count, or an enumeration's code).
fn whole(key: &str, v: f64) -> Result<u32, ConfigError> {
    if v.fract() == 0.0 && (0.0..=1e6).contains(&v) {
        Ok(v as u32)
    } else {
        Err(out_of_range(key, v, "must be a whole number"))
    }
}

/// The enumeration's value of code `v`; the refusal lists the codes with their words
/// ("0 (none) or 1 (predictive)").
fn code<T: Copy>(key: &str, v: f64, all: &[T], words: &[&str]) -> Result<T, ConfigError> {
    let i = whole(key, v)? as usize;
    all.get(i).copied().ok_or_else(|| {
        let codes: Vec<String> = words
            .iter()
            .enumerate()
            .map(|(i, w)| format!("{i} ({w})"))
            .collect();
        let allowed = match codes.split_last() {
            Some((last, [])) => last.clone(),
            Some((last, rest)) => format!("{} or {last}", rest.join(", ")),
            None => String::new(),
        };
        out_of_range(key, v, &allowed)
    })
}

/// A real-valued field.
macro_rules! real {
    ($key:literal, $($field:ident).+) => {
        RuntimeKey {
            key: $key,
            words: &[],
            get: |c| c.$($field).+,
            set: |c, v| {
                c.$($field).+ = v;
                Ok(())
            },
        }
    };
}

/// A count.
macro_rules! count {
    ($key:literal, $($field:ident).+) => {
        RuntimeKey {
            key: $key,
            words: &[],
            get: |c| f64::from(c.$($field).+),
            set: |c, v| {
                c.$($field).+ = whole($key, v)?;
                Ok(())
            },
        }
    };
}

/// An enumeration, its values with their words in code order.
macro_rules! words {
    ($key:literal, $($field:ident).+, [$($value:expr => $word:literal),+ $(,)?]) => {
        RuntimeKey {
            key: $key,
            words: &[$($word),+],
            get: |c| {
                let all = [$($value),+];
                all.iter().position(|v| *v == c.$($field).+).unwrap_or(0) as f64
            },
            set: |c, v| {
                c.$($field).+ = code($key, v, &[$($value),+], &[$($word),+])?;
                Ok(())
            },
        }
    };
}

/// Every run-time parameter, in the order `rigctl` lists them.
pub const RUNTIME_KEYS: &[RuntimeKey] = &[
    real!("shock.onset_threshold_mps2", shock.onset_threshold_mps2),
    real!("shock.onset_delay_s", shock.onset_delay_s),
    real!("shock.end_delay_s", shock.end_delay_s),
    real!("shock.end_fraction", shock.end_fraction),
    words!("shock.detect", shock.detect, [
        ShockDetect::Threshold => "threshold",
        ShockDetect::Minima => "minima",
    ]),
    real!("shock.minima_hysteresis_mps2", shock.minima_hysteresis_mps2),
    words!("residual.law", residual.law, [
        ResidualForm::DispVel => "disp-vel",
        ResidualForm::AccelVel => "accel-vel",
        ResidualForm::Inverted => "inverted",
    ]),
    real!("residual.hysteresis", residual.hysteresis),
    real!("residual.min_dwell_s", residual.min_dwell_s),
    real!("residual.start_amplitude_m", residual.start_amplitude_m),
    real!("residual.stop_amplitude_m", residual.stop_amplitude_m),
    real!("delay.actuation_delay_s", delay.actuation_delay_s),
    words!("delay.compensation", delay.compensation, [
        Compensation::None => "none",
        Compensation::Predictive => "predictive",
    ]),
    count!("monitor.growth_half_cycles", monitor.growth_half_cycles),
    real!("monitor.growth_ratio", monitor.growth_ratio),
    count!(
        "monitor.max_switches_per_period",
        monitor.max_switches_per_period
    ),
    real!("monitor.model_margin", monitor.model_margin),
    real!("control.rearm_after_s", control.rearm_after_s),
];

impl Config {
    /// Current value of a run-time parameter (an enumeration's code).
    pub fn get(&self, key: &str) -> Result<f64, ConfigError> {
        let k = RuntimeKey::find(key).ok_or_else(|| ConfigError::UnknownKey(key.into()))?;
        Ok(k.get(self))
    }

    /// A copy with one run-time parameter changed, validated as a whole.
    pub fn with(&self, key: &str, value: f64) -> Result<Config, ConfigError> {
        let k = RuntimeKey::find(key).ok_or_else(|| ConfigError::UnknownKey(key.into()))?;
        let mut c = self.clone();
        (k.set)(&mut c, value)?;
        c.validate()?;
        Ok(c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn runtime_parameters_round_trip_and_validate() {
        let c = Config::default();
        for k in RUNTIME_KEYS {
            let v = c.get(k.key).unwrap();
            assert_eq!(c.with(k.key, v).unwrap(), c, "{}", k.key);
        }
        assert_eq!(
            c.with("residual.law", 1.0).unwrap().residual.law,
            ResidualForm::AccelVel
        );
        assert!(c.with("residual.min_dwell_s", -1.0).is_err());
        assert!(matches!(
            c.with("nope", 1.0),
            Err(ConfigError::UnknownKey(_))
        ));
        // Cross-field checks apply to run-time changes too.
        assert!(c.with("residual.stop_amplitude_m", 1.0).is_err());
    }

    #[test]
    fn codes_and_counts_are_refused_with_their_words() {
        let c = Config::default();
        let e = |k: &str, v: f64| c.with(k, v).unwrap_err().to_string();
        assert_eq!(
            e("residual.law", 7.0),
            "residual.law = 7 is out of range: 0 (disp-vel), 1 (accel-vel) or 2 (inverted)"
        );
        assert_eq!(
            e("delay.compensation", 2.0),
            "delay.compensation = 2 is out of range: 0 (none) or 1 (predictive)"
        );
        assert_eq!(
            e("residual.law", 0.5),
            "residual.law = 0.5 is out of range: must be a whole number"
        );
        assert_eq!(
            e("monitor.growth_half_cycles", 2.5),
            "monitor.growth_half_cycles = 2.5 is out of range: must be a whole number"
        );
        assert_eq!(
            e("monitor.growth_half_cycles", 0.0),
            "monitor.growth_half_cycles = 0 is out of range: [1, 100]"
        );
        let law = RuntimeKey::find("residual.law").unwrap();
        assert_eq!(law.code_of("accel-vel"), Some(1.0));
        assert_eq!(law.code_of("sideways"), None);
        assert!(RuntimeKey::find("rig.mass_kg").is_none());
    }

    #[test]
    fn every_key_is_a_field_of_the_printed_configuration() {
        // A run-time key names a TOML key: `section.field` is in `rigd --print-config`.
        let printed = Config::default().to_toml();
        for k in RUNTIME_KEYS {
            let (section, field) = k.key.split_once('.').unwrap();
            let at = printed
                .find(&format!("[{section}]\n"))
                .unwrap_or_else(|| panic!("no [{section}]"));
            let body = &printed[at..];
            let body = &body[..body[1..].find("\n[").map_or(body.len(), |e| e + 1)];
            assert!(
                body.contains(&format!("\n{field} = ")),
                "{} not in\n{body}",
                k.key
            );
        }
    }
}
