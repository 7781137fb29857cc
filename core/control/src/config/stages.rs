//! `[shock]`, `[residual]`, `[delay]` and `[monitor]`: the stages, the laws, the delay
//! handling and the instability monitor.

use rig_model::ResidualForm;
use serde::{Deserialize, Serialize};

use super::ConfigError;
use super::check::{out_of_range, range};

/// Shock stage (3.3).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "arbitrary", derive(arbitrary::Arbitrary))]
#[serde(deny_unknown_fields, default)]
pub struct ShockConfig {
    /// Base acceleration that marks the onset of a shock, m/s².
    pub onset_threshold_mps2: f64,
    /// Extra delay from the detected onset to switching off, `Δt1`, s.
    pub onset_delay_s: f64,
    /// Delay from the detected end of the pulse to switching on, `Δt2`, s.
    pub end_delay_s: f64,
    /// The pulse has ended when the base's velocity and acceleration are both below this
    /// fraction of their maxima during the shock.
    pub end_fraction: f64,
    /// The shock stage ends after this long whatever the base does, s.
    pub max_duration_s: f64,
    /// How the pulse is found: `threshold` (off `Δt1` after the onset, on `Δt2` after the
    /// base is back at rest, 3.3) or `minima` (the thesis's circuit, 6.3.1 and App. F: armed
    /// at the onset threshold, off after the first minimum of the base acceleration, on at
    /// the second).
    pub detect: ShockDetect,
    /// `minima`: the rise above a minimum that confirms it, m/s² (the detector's own noise
    /// margin: some 3 σ of the base channel's noise; 0 for a noiseless signal).
    pub minima_hysteresis_mps2: f64,
}

/// How the shock stage finds its pulse ([`ShockConfig::detect`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "arbitrary", derive(arbitrary::Arbitrary))]
#[serde(rename_all = "kebab-case")]
pub enum ShockDetect {
    #[default]
    Threshold,
    Minima,
}

impl Default for ShockConfig {
    fn default() -> Self {
        Self {
            onset_threshold_mps2: 2.0,
            onset_delay_s: 0.0,
            end_delay_s: 0.0,
            end_fraction: 0.1,
            max_duration_s: 0.25,
            detect: ShockDetect::Threshold,
            minima_hysteresis_mps2: 0.1,
        }
    }
}

impl ShockConfig {
    /// `shock.*`.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let s = self;
        range(
            "shock.onset_threshold_mps2",
            s.onset_threshold_mps2,
            0.01,
            1e4,
            "[0.01, 1e4] m/s²",
        )?;
        range("shock.onset_delay_s", s.onset_delay_s, 0.0, 1.0, "[0, 1] s")?;
        range("shock.end_delay_s", s.end_delay_s, 0.0, 1.0, "[0, 1] s")?;
        range(
            "shock.end_fraction",
            s.end_fraction,
            0.001,
            0.9,
            "[0.001, 0.9]",
        )?;
        range(
            "shock.max_duration_s",
            s.max_duration_s,
            0.001,
            10.0,
            "[0.001, 10] s",
        )?;
        range(
            "shock.minima_hysteresis_mps2",
            s.minima_hysteresis_mps2,
            0.0,
            100.0,
            "[0, 100] m/s²",
        )?;
        Ok(())
    }
}

/// Residual stage (4.3 / 6.3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "arbitrary", derive(arbitrary::Arbitrary))]
#[serde(deny_unknown_fields, default)]
pub struct ResidualConfig {
    /// disp-vel (4.3), accel-vel (6.3), or inverted (E4, for testing the monitor only).
    pub law: ResidualForm,
    /// Hysteresis of the switching function, as a fraction of its amplitude scale.
    pub hysteresis: f64,
    /// Minimum time between two switches, s.
    pub min_dwell_s: f64,
    /// Residual mode: the stage starts when the amplitude exceeds this, m.
    pub start_amplitude_m: f64,
    /// The stage ends when the amplitude stays below this for `stop_hold_s`, m (the rig's
    /// circuit stopped near 0.7 V; below the noise the law would chatter).
    pub stop_amplitude_m: f64,
    pub stop_hold_s: f64,
    /// The stage ends after this long whatever happens, s.
    pub max_duration_s: f64,
    /// The stop amplitude is at least this many standard deviations of the amplitude
    /// estimate's noise, and the start amplitude at least twice the stop amplitude: below
    /// that the law would switch on noise.
    pub noise_stop_factor: f64,
    /// The hysteresis at amplitude `A` is at least this many times the estimate's relative
    /// noise `σ_A/A`, so that noise at the crossings cannot chatter the coils.
    pub noise_hysteresis_factor: f64,
    /// Under a sustained base forcing below the switching crossover (or with no steady
    /// frequency), hold the coils on instead of switching, which would make the rig worse
    /// (docs/forcing.md). Off only to study the unguarded law.
    pub forced_hold: bool,
    /// The law acts under a steady forcing only above the crossover times `1 + this`.
    pub forcing_margin: f64,
}

impl Default for ResidualConfig {
    fn default() -> Self {
        Self {
            law: ResidualForm::DispVel,
            hysteresis: 0.02,
            min_dwell_s: 0.005,
            start_amplitude_m: 50e-6,
            stop_amplitude_m: 10e-6,
            stop_hold_s: 0.05,
            max_duration_s: 10.0,
            noise_stop_factor: 4.0,
            noise_hysteresis_factor: 1.0,
            forced_hold: true,
            forcing_margin: 0.05,
        }
    }
}

impl ResidualConfig {
    /// `residual.*`, the stop amplitude below the start amplitude.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let q = self;
        range("residual.hysteresis", q.hysteresis, 0.0, 0.5, "[0, 0.5]")?;
        range(
            "residual.min_dwell_s",
            q.min_dwell_s,
            0.0,
            0.1,
            "[0, 0.1] s",
        )?;
        range(
            "residual.start_amplitude_m",
            q.start_amplitude_m,
            1e-9,
            0.1,
            "[1e-9, 0.1] m",
        )?;
        range(
            "residual.stop_amplitude_m",
            q.stop_amplitude_m,
            0.0,
            0.1,
            "[0, 0.1] m",
        )?;
        if q.stop_amplitude_m >= q.start_amplitude_m {
            return Err(out_of_range(
                "residual.stop_amplitude_m",
                q.stop_amplitude_m,
                "must be below residual.start_amplitude_m",
            ));
        }
        range(
            "residual.stop_hold_s",
            q.stop_hold_s,
            0.0,
            10.0,
            "[0, 10] s",
        )?;
        range(
            "residual.max_duration_s",
            q.max_duration_s,
            0.01,
            3600.0,
            "[0.01, 3600] s",
        )?;
        range(
            "residual.noise_stop_factor",
            q.noise_stop_factor,
            0.0,
            20.0,
            "[0, 20] (0: no noise floor)",
        )?;
        range(
            "residual.noise_hysteresis_factor",
            q.noise_hysteresis_factor,
            0.0,
            20.0,
            "[0, 20] (0: fixed hysteresis)",
        )?;
        // Below 0.005 the hold has no hysteresis at the band's edges; above 0.1 the band
        // starts past f_on for the nylon rigs and the law would never act under a forcing.
        range(
            "residual.forcing_margin",
            q.forcing_margin,
            0.005,
            0.1,
            "[0.005, 0.1]",
        )?;
        Ok(())
    }
}

/// Delay compensation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "arbitrary", derive(arbitrary::Arbitrary))]
#[serde(rename_all = "kebab-case")]
pub enum Compensation {
    None,
    /// Evaluate the law on the state predicted one actuation delay ahead.
    Predictive,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "arbitrary", derive(arbitrary::Arbitrary))]
#[serde(deny_unknown_fields, default)]
pub struct DelayConfig {
    /// Command → stiffness delay (transport, driver, coil L/R), s.
    pub actuation_delay_s: f64,
    pub compensation: Compensation,
    /// Use the delay measured from the source's coil read-back (COIL_ON) instead of
    /// `actuation_delay_s`, once the measurement is stable (the floor of the last five
    /// switches confirmed by the next; at a start, three switches agreeing).
    pub use_measured: bool,
    /// When the source reports the coil state (COIL_ON), the estimator models the stiffness
    /// that the read-back shows, not the one commanded a configured delay ago.
    pub use_readback: bool,
}

impl Default for DelayConfig {
    fn default() -> Self {
        Self {
            actuation_delay_s: 0.0,
            compensation: Compensation::Predictive,
            use_measured: true,
            use_readback: true,
        }
    }
}

impl DelayConfig {
    /// `delay.*`: the delay within what the delay line holds ([`MAX_DELAY_S`]).
    pub fn validate(&self) -> Result<(), ConfigError> {
        range(
            "delay.actuation_delay_s",
            self.actuation_delay_s,
            0.0,
            MAX_DELAY_S,
            "[0, 0.1] s",
        )?;
        Ok(())
    }
}

/// Longest actuation delay the controller handles (its delay line and prediction tables).
pub const MAX_DELAY_S: f64 = 0.1;

/// The instability monitor (App. D).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "arbitrary", derive(arbitrary::Arbitrary))]
#[serde(deny_unknown_fields, default)]
pub struct MonitorConfig {
    /// Growth of the energy over this many consecutive half cycles latches a fault.
    pub growth_half_cycles: u32,
    /// A half cycle "grows" when its energy exceeds the previous one by this factor.
    pub growth_ratio: f64,
    /// More switches than this per estimated period latch a fault (the law makes 4).
    pub max_switches_per_period: u32,
    /// Estimated displacement beyond this latches a fault (rattle space), m.
    pub max_displacement_m: f64,
    /// An identified natural frequency (either coil state) further than this share from the
    /// configured rig's raises a model-mismatch event (a wire broke, a coil failed, the mass
    /// changed); 0.05 is well above the identification's own error (0.1-1 %).
    pub model_margin: f64,
}

impl Default for MonitorConfig {
    fn default() -> Self {
        Self {
            growth_half_cycles: 3,
            growth_ratio: 1.02,
            max_switches_per_period: 8,
            max_displacement_m: 5e-3,
            model_margin: 0.05,
        }
    }
}

impl MonitorConfig {
    /// `monitor.*`.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let m = self;
        if m.growth_half_cycles == 0 || m.growth_half_cycles > 100 {
            return Err(out_of_range(
                "monitor.growth_half_cycles",
                m.growth_half_cycles,
                "[1, 100]",
            ));
        }
        range("monitor.growth_ratio", m.growth_ratio, 1.0, 10.0, "[1, 10]")?;
        if m.max_switches_per_period < 4 || m.max_switches_per_period > 1000 {
            return Err(out_of_range(
                "monitor.max_switches_per_period",
                m.max_switches_per_period,
                "[4, 1000] (the law itself switches 4 times per period)",
            ));
        }
        range(
            "monitor.max_displacement_m",
            m.max_displacement_m,
            1e-6,
            1.0,
            "[1e-6, 1] m",
        )?;
        range(
            "monitor.model_margin",
            m.model_margin,
            0.005,
            1.0,
            "[0.005, 1]",
        )?;
        Ok(())
    }
}
