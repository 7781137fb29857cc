//! rig-daq's configuration: the part of rigd's TOML file that rig-daq uses.
//!
//! rig-daq reads the same file as rigd (one file per rig), but only its own keys: the two
//! calibrations that turn the board's counts into m/s², the real-time options of its
//! forwarding loop (`[timing]`) and the safe coil state (`safety.safe_coil`) it sends when
//! rigd's commands stop and on exit. rigd's other sections are ignored; the keys read are
//! checked by rigd's own rules, so a value is refused with the same message by both.

use rig_control::config::{Config, ConfigError, SafetyConfig, TimingConfig, validate_calibrations};
use rig_model::sensor::Calibration;
use rig_protocol::CoilState;
use serde::Deserialize;

/// Why a configuration was refused.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum DaqConfigError {
    /// A key out of range, or a file that is not TOML (rigd's messages).
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(
        "calibration_mass.adc_bits and calibration_base.adc_bits differ: one ADC serves both \
         channels"
    )]
    AdcBitsDiffer,
}

/// What rig-daq reads from the rig's configuration file (missing keys take rigd's defaults).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default)]
pub struct DaqConfig {
    /// Calibration of the mass channel: sensitivity, conditioner gain, ADC (5.3, 6.3.1).
    pub calibration_mass: Calibration,
    /// Calibration of the base channel.
    pub calibration_base: Calibration,
    /// Real-time options of the forwarding loop (rigd's `[timing]`; rig-daq never spins).
    pub timing: TimingConfig,
    /// `safety.safe_coil` is what rig-daq uses (read through [`DaqConfig::safe_coil`]).
    pub safety: SafetyConfig,
}

impl Default for DaqConfig {
    fn default() -> Self {
        let c = Config::default();
        Self {
            calibration_mass: c.calibration_mass,
            calibration_base: c.calibration_base,
            timing: c.timing,
            safety: c.safety,
        }
    }
}

impl DaqConfig {
    /// Parses and validates rig-daq's keys of a configuration file; other sections are
    /// ignored.
    pub fn from_toml(text: &str) -> Result<Self, DaqConfigError> {
        let cfg: DaqConfig = toml::from_str(text).map_err(|e| ConfigError::Parse(e.to_string()))?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Checks the keys rig-daq reads with rigd's ranges and messages, and that both channels
    /// describe the one ADC.
    pub fn validate(&self) -> Result<(), DaqConfigError> {
        // rigd's own checks of these sections, in rigd's order.
        validate_calibrations(&self.calibration_mass, &self.calibration_base)?;
        self.safety.validate()?;
        self.timing.validate()?;
        if self.calibration_mass.adc_bits != self.calibration_base.adc_bits {
            return Err(DaqConfigError::AdcBitsDiffer);
        }
        Ok(())
    }

    /// The coil state the board gets when rigd's commands stop and when rig-daq exits.
    pub fn safe_coil(&self) -> CoilState {
        self.safety.safe_coil
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rig_control::config::RealtimePolicy;

    #[test]
    fn rigd_s_whole_file_is_read_and_its_sections_ignored() {
        let mut rigd = Config::default();
        rigd.safety.safe_coil = CoilState::On;
        rigd.timing.realtime = RealtimePolicy::Off;
        rigd.calibration_mass.gain = 50.0;
        rigd.residual.hysteresis = 0.2;
        let daq = DaqConfig::from_toml(&rigd.to_toml()).unwrap();
        assert_eq!(daq.safe_coil(), CoilState::On);
        assert_eq!(daq.timing.realtime, RealtimePolicy::Off);
        assert_eq!(daq.calibration_mass.gain, 50.0);
        assert_eq!(daq.calibration_base, rigd.calibration_base);
    }

    #[test]
    fn missing_keys_take_rigd_s_defaults() {
        let daq = DaqConfig::from_toml("[control]\nmode = \"shock\"\n").unwrap();
        assert_eq!(daq, DaqConfig::default());
        assert_eq!(daq.safe_coil(), CoilState::Off);
    }

    #[test]
    fn rig_daq_s_keys_are_refused_with_rigd_s_messages() {
        let text = "[calibration_mass]\nsensitivity_mv_per_g = 9.36\ngain = -1.0\n";
        let daq = DaqConfig::from_toml(text).unwrap_err().to_string();
        let rigd = Config::from_toml(text).unwrap_err().to_string();
        assert_eq!(daq, rigd);
        assert!(daq.starts_with("calibration_mass.gain"), "{daq}");

        let text = "[safety]\nsafe_coil = \"maybe\"\n";
        let daq = DaqConfig::from_toml(text).unwrap_err().to_string();
        assert_eq!(daq, Config::from_toml(text).unwrap_err().to_string());
        assert!(daq.contains("safety.safe_coil"), "{daq}");

        let text = "[timing]\nfifo_priority = 100\n";
        let daq = DaqConfig::from_toml(text).unwrap_err().to_string();
        assert!(daq.contains("timing.fifo_priority"), "{daq}");
    }

    #[test]
    fn one_adc_serves_both_channels() {
        let text = "[calibration_base]\nsensitivity_mv_per_g = 9.9\nadc_bits = 12\n";
        assert_eq!(
            DaqConfig::from_toml(text).unwrap_err(),
            DaqConfigError::AdcBitsDiffer
        );
    }
}
