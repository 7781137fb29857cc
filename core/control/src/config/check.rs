//! The checks every section's validation is written with, and the settings written as one
//! word.

use rig_protocol::{CoilState, Mode, WaitMode};

use super::ConfigError;

pub(crate) fn out_of_range(key: &str, value: impl ToString, allowed: &str) -> ConfigError {
    ConfigError::OutOfRange {
        key: key.into(),
        value: value.to_string(),
        allowed: allowed.into(),
    }
}

/// A setting written in the TOML as one lower-case word (`safety.safe_coil = "off"`): typed
/// in memory, the same text in the file and in `rigd --print-config`.
pub trait Word: Sized + Copy {
    /// The words, for a refusal ("on or off").
    const ALLOWED: &'static str;
    fn word(self) -> &'static str;
    fn from_word(text: &str) -> Option<Self>;
}

/// The words are the types' own names (`as_str`, `parse`).
macro_rules! word {
    ($($t:ty => $allowed:literal),+ $(,)?) => {$(
        impl Word for $t {
            const ALLOWED: &'static str = $allowed;
            fn word(self) -> &'static str {
                self.as_str()
            }
            fn from_word(text: &str) -> Option<Self> {
                Self::parse(text)
            }
        }
    )+};
}

word! {
    CoilState => "on or off",
    Mode => "combined, shock, residual, passive-on or passive-off",
    WaitMode => "busy, event or anticipate",
}

/// The setting `key` from its word (a command-line override, or the TOML through
/// [`word`]); the refusal names the key, the value and the words allowed.
pub fn parse_word<T: Word>(key: &str, text: &str) -> Result<T, ConfigError> {
    T::from_word(text).ok_or_else(|| out_of_range(key, format!("{text:?}"), T::ALLOWED))
}

/// serde adapters of the [`Word`] settings, one per key so that a refusal names it.
pub(crate) mod word {
    use serde::de::Error;
    use serde::{Deserialize, Deserializer, Serializer};

    use super::{Mode, WaitMode, Word, parse_word};
    use rig_protocol::CoilState;

    pub fn write<S: Serializer, T: Word>(v: &T, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(v.word())
    }

    fn read<'de, D: Deserializer<'de>, T: Word>(d: D, key: &str) -> Result<T, D::Error> {
        let text = String::deserialize(d)?;
        parse_word(key, &text).map_err(D::Error::custom)
    }

    pub fn safe_coil<'de, D: Deserializer<'de>>(d: D) -> Result<CoilState, D::Error> {
        read(d, "safety.safe_coil")
    }

    pub fn idle_coil<'de, D: Deserializer<'de>>(d: D) -> Result<CoilState, D::Error> {
        read(d, "safety.idle_coil")
    }

    pub fn mode<'de, D: Deserializer<'de>>(d: D) -> Result<Mode, D::Error> {
        read(d, "control.mode")
    }

    pub fn wait<'de, D: Deserializer<'de>>(d: D) -> Result<WaitMode, D::Error> {
        read(d, "timing.wait")
    }
}

pub(crate) fn finite(key: &str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(out_of_range(key, v, "must be finite"))
    }
}

/// The setting `(key, v)` must be above the setting `(key_lo, lo)`.
pub(crate) fn above((key, v): (&str, f64), (key_lo, lo): (&str, f64)) -> Result<(), ConfigError> {
    if v > lo {
        Ok(())
    } else {
        Err(out_of_range(key, v, &format!("must be above {key_lo}")))
    }
}

pub(crate) fn range(key: &str, v: f64, lo: f64, hi: f64, allowed: &str) -> Result<(), ConfigError> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(())
    } else {
        Err(out_of_range(key, v, allowed))
    }
}
