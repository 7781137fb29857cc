//! Loading a configuration file with the command line's overrides: the one loader of rigd,
//! rig-daq, rigctl (qualify, doctor) and plant-sim's closed-loop studies.

use std::fmt::Display;
use std::path::{Path, PathBuf};

use rig_control::config::{Config, ConfigError, RealtimePolicy, TimingConfig, parse_word};

/// Why a configuration could not be used; the messages name the file or the option.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    #[error("cannot read the configuration file {}", path.display())]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A file that is not TOML or a value out of range, as the parser reported it.
    #[error("{}: {message}", path.display())]
    Invalid { path: PathBuf, message: String },
    /// The whole configuration, after the overrides, refused.
    #[error("configuration: {0}")]
    Refused(ConfigError),
    /// A command-line option whose value is not one of its words.
    #[error("{0}")]
    Option(String),
}

impl From<ConfigError> for LoadError {
    fn from(e: ConfigError) -> Self {
        LoadError::Refused(e)
    }
}

/// The configuration in `path`, parsed (and validated) by `parse`, or `T`'s defaults without
/// a file.
pub fn load<T: Default, E: Display>(
    path: Option<&Path>,
    parse: impl FnOnce(&str) -> Result<T, E>,
) -> Result<T, LoadError> {
    let Some(path) = path else {
        return Ok(T::default());
    };
    let text = std::fs::read_to_string(path).map_err(|source| LoadError::Read {
        path: path.to_owned(),
        source,
    })?;
    parse(&text).map_err(|e| LoadError::Invalid {
        path: path.to_owned(),
        message: e.to_string(),
    })
}

/// rigd's configuration from `path` (its TOML, validated by `Config::from_toml`), or the
/// defaults (valid by construction).
pub fn load_rigd(path: Option<&Path>) -> Result<Config, LoadError> {
    load(path, Config::from_toml)
}

/// The command line's overrides of `[timing]` (`--wait`, `--realtime`, `--cpu`), each `None`
/// when not given.
#[derive(Debug, Clone, Copy, Default)]
pub struct TimingOverrides<'a> {
    pub wait: Option<&'a str>,
    pub realtime: Option<&'a str>,
    pub cpu: Option<u16>,
}

impl TimingOverrides<'_> {
    /// Applies the overrides given; a word that is not allowed is refused by name.
    pub fn apply(&self, timing: &mut TimingConfig) -> Result<(), LoadError> {
        if let Some(w) = self.wait {
            timing.wait = parse_word("timing.wait", w)?;
        }
        if let Some(c) = self.cpu {
            timing.cpu = c.into();
        }
        if let Some(r) = self.realtime {
            timing.realtime = RealtimePolicy::parse(r).ok_or_else(|| {
                LoadError::Option(format!("--realtime {r:?}: use auto, require or off"))
            })?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_file_and_a_bad_value_are_named() {
        let missing = Path::new("/nonexistent/rigd.toml");
        let e = load_rigd(Some(missing)).unwrap_err();
        let text = anyhow_like(&e);
        assert!(
            text.starts_with("cannot read the configuration file /nonexistent/rigd.toml: "),
            "{text}"
        );
        let dir = std::env::temp_dir().join(format!("rig-runtime-load-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let bad = dir.join("bad.toml");
        std::fs::write(&bad, "[rig]\nmass_kg = -1.0\n").unwrap();
        let e = load_rigd(Some(&bad)).unwrap_err().to_string();
        assert!(e.starts_with(&format!("{}: ", bad.display())), "{e}");
        assert!(e.contains("rig.mass_kg"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
        assert_eq!(load_rigd(None).unwrap(), Config::default());
    }

    #[test]
    fn overrides_take_words_and_refuse_others_by_name() {
        let mut t = TimingConfig::default();
        TimingOverrides {
            wait: Some("busy"),
            realtime: Some("off"),
            cpu: Some(1),
        }
        .apply(&mut t)
        .unwrap();
        assert_eq!(
            (t.wait, t.realtime, t.cpu),
            (rig_protocol::WaitMode::Busy, RealtimePolicy::Off, 1)
        );
        let e = TimingOverrides {
            wait: Some("sleepy"),
            ..Default::default()
        }
        .apply(&mut t)
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("timing.wait") && e.contains("busy, event or anticipate"),
            "{e}"
        );
        let e = TimingOverrides {
            realtime: Some("maybe"),
            ..Default::default()
        }
        .apply(&mut t)
        .unwrap_err()
        .to_string();
        assert_eq!(e, "--realtime \"maybe\": use auto, require or off");
    }

    /// The error with its sources, as `anyhow`'s `{:#}` prints it at the binaries' edge.
    fn anyhow_like(e: &LoadError) -> String {
        let mut s = e.to_string();
        let mut src = std::error::Error::source(e);
        while let Some(c) = src {
            s.push_str(&format!(": {c}"));
            src = c.source();
        }
        s
    }
}
