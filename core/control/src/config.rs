//! rigd's configuration: TOML, defaults from the nylon 12 V preset, every value validated
//! with an error that names the key, the value and the allowed range.

use rig_model::sensor::Calibration;
use rig_model::{Preset, ResidualForm, RigParams};
pub use rig_protocol::WaitMode;
use rig_protocol::{CoilState, Mode};
use serde::{Deserialize, Serialize};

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

fn out_of_range(key: &str, value: impl ToString, allowed: &str) -> ConfigError {
    ConfigError::OutOfRange {
        key: key.into(),
        value: value.to_string(),
        allowed: allowed.into(),
    }
}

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

/// Conditioning of the samples.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "arbitrary", derive(arbitrary::Arbitrary))]
#[serde(deny_unknown_fields, default)]
pub struct ConditioningConfig {
    /// Measure the sensor offsets over the first samples while the rig is at rest.
    pub auto_zero: bool,
    /// Length of that measurement, s.
    pub zero_window_s: f64,
    /// Offsets to remove when auto_zero is off (or before it finished), m/s².
    pub base_offset_mps2: f64,
    pub mass_offset_mps2: f64,
    /// Samples beyond this magnitude are implausible and rejected, m/s².
    pub max_abs_accel_mps2: f64,
    /// This many invalid samples (NaN, saturated, implausible) in a row latch a fault.
    pub max_invalid_run: u32,
}

impl Default for ConditioningConfig {
    fn default() -> Self {
        Self {
            auto_zero: true,
            zero_window_s: 0.05,
            base_offset_mps2: 0.0,
            mass_offset_mps2: 0.0,
            max_abs_accel_mps2: 500.0,
            max_invalid_run: 20,
        }
    }
}

/// How the mass's absolute displacement and velocity are estimated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "arbitrary", derive(arbitrary::Arbitrary))]
#[serde(rename_all = "kebab-case")]
pub enum EstimatorKind {
    /// Kalman filter on the rig model with the known piecewise stiffness (default).
    Observer,
    /// Two leaky (high-passed) integrators, like the rig's analogue circuit.
    Integrator,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "arbitrary", derive(arbitrary::Arbitrary))]
#[serde(deny_unknown_fields, default)]
pub struct EstimatorConfig {
    pub kind: EstimatorKind,
    /// Corner frequency of the leaky integrators (integrator kind, and the base's
    /// displacement in both kinds), Hz.
    pub highpass_hz: f64,
    /// Accelerometer noise assumed by the observer, m/s² rms.
    pub accel_noise_mps2: f64,
    /// Unmodelled force per unit mass assumed by the observer, m/s² rms.
    pub model_noise_mps2: f64,
    /// Measure the sensors' noise during the auto-zero window and retune the observer, the
    /// hysteresis and the start/stop amplitudes to it (else `accel_noise_mps2` is used).
    pub adapt_noise: bool,
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        Self {
            kind: EstimatorKind::Observer,
            highpass_hz: 0.5,
            accel_noise_mps2: 0.03,
            model_noise_mps2: 0.3,
            adapt_noise: true,
        }
    }
}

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
}

impl Default for ShockConfig {
    fn default() -> Self {
        Self {
            onset_threshold_mps2: 2.0,
            onset_delay_s: 0.0,
            end_delay_s: 0.0,
            end_fraction: 0.1,
            max_duration_s: 0.25,
        }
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
    /// `actuation_delay_s`, once the measurement is stable (three switches agreeing).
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
    fn validate(&self) -> Result<(), ConfigError> {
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

/// Whether the control thread asks for its real-time options.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "arbitrary", derive(arbitrary::Arbitrary))]
#[serde(rename_all = "kebab-case")]
pub enum RealtimePolicy {
    /// Ask; where the system refuses, run on with normal scheduling and say so in the log
    /// and in `rigctl status` (the default: a PC without privileges still runs).
    Auto,
    /// Ask, and refuse to start when anything asked for is refused (a rig's control PC).
    Require,
    /// Ask for nothing (normal scheduling, memory not locked).
    Off,
}

/// Real-time options of the control thread.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "arbitrary", derive(arbitrary::Arbitrary))]
#[serde(deny_unknown_fields, default)]
pub struct TimingConfig {
    /// Expected sample rate, Hz (for buffers and the status; control uses sample time).
    pub rate_hz: f64,
    /// How the control thread waits for samples: busy (spin) or event (sleep on a wake-up).
    #[serde(serialize_with = "word::write", deserialize_with = "word::wait")]
    pub wait: WaitMode,
    /// CPU to pin the control thread to (-1: no pinning).
    pub cpu: i32,
    /// SCHED_FIFO priority of the control thread (0: normal scheduling). Not taken with
    /// busy-polling while the kernel throttles real-time threads (it would stop the loop
    /// 50 ms every second): the RT log line says so and how to change it.
    pub fifo_priority: i32,
    /// Lock the process's memory (mlockall) so page faults cannot stall the loop.
    pub mlockall: bool,
    /// auto (default), require or off: see [`RealtimePolicy`].
    pub realtime: RealtimePolicy,
}

impl Default for TimingConfig {
    fn default() -> Self {
        Self {
            rate_hz: 10_000.0,
            wait: WaitMode::Event,
            cpu: -1,
            // Event wake-up under SCHED_FIFO: p99 ~25 µs against ~0.4 ms without (README).
            fifo_priority: 50,
            mlockall: true,
            realtime: RealtimePolicy::Auto,
        }
    }
}

impl RealtimePolicy {
    /// `auto`, `require` or `off` (the TOML and command-line spelling).
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "auto" => Some(Self::Auto),
            "require" => Some(Self::Require),
            "off" => Some(Self::Off),
            _ => None,
        }
    }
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

    /// Checks every value; the error names the key, the value and the allowed range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let r = &self.rig;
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
        self.calibration_mass
            .validate("calibration_mass")
            .map_err(ConfigError::Parse)?;
        self.calibration_base
            .validate("calibration_base")
            .map_err(ConfigError::Parse)?;
        let c = &self.conditioning;
        range(
            "conditioning.zero_window_s",
            c.zero_window_s,
            0.001,
            10.0,
            "[0.001, 10] s",
        )?;
        range(
            "conditioning.max_abs_accel_mps2",
            c.max_abs_accel_mps2,
            1.0,
            1e5,
            "[1, 1e5] m/s²",
        )?;
        finite("conditioning.base_offset_mps2", c.base_offset_mps2)?;
        finite("conditioning.mass_offset_mps2", c.mass_offset_mps2)?;
        if c.max_invalid_run == 0 || c.max_invalid_run > 100_000 {
            return Err(out_of_range(
                "conditioning.max_invalid_run",
                c.max_invalid_run,
                "[1, 100000] samples",
            ));
        }
        let e = &self.estimator;
        range(
            "estimator.highpass_hz",
            e.highpass_hz,
            0.01,
            5.0,
            "[0.01, 5] Hz (well below the rig's 12-23 Hz)",
        )?;
        range(
            "estimator.accel_noise_mps2",
            e.accel_noise_mps2,
            1e-6,
            100.0,
            "[1e-6, 100] m/s²",
        )?;
        range(
            "estimator.model_noise_mps2",
            e.model_noise_mps2,
            1e-6,
            1000.0,
            "[1e-6, 1000] m/s²",
        )?;
        let s = &self.shock;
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
        let q = &self.residual;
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
        range(
            "delay.actuation_delay_s",
            self.delay.actuation_delay_s,
            0.0,
            MAX_DELAY_S,
            "[0, 0.1] s",
        )?;
        let m = &self.monitor;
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
        if self.safety.sample_timeout_ms == 0 || self.safety.sample_timeout_ms > 60_000 {
            return Err(out_of_range(
                "safety.sample_timeout_ms",
                self.safety.sample_timeout_ms,
                "[1, 60000] ms",
            ));
        }
        range(
            "control.rearm_after_s",
            self.control.rearm_after_s,
            0.0,
            3600.0,
            "[0, 3600] s",
        )?;
        let t = &self.timing;
        range(
            "timing.rate_hz",
            t.rate_hz,
            100.0,
            100_000.0,
            "[100, 100000] Hz",
        )?;
        if t.cpu < -1 || t.cpu > 1023 {
            return Err(out_of_range(
                "timing.cpu",
                t.cpu,
                "-1 (no pinning) or a CPU number",
            ));
        }
        if !(0..=99).contains(&t.fifo_priority) {
            return Err(out_of_range(
                "timing.fifo_priority",
                t.fifo_priority,
                "[0, 99] (0 = normal scheduling)",
            ));
        }
        self.coil.validate()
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
    WaitMode => "busy or event",
}

/// The setting `key` from its word (a command-line override, or the TOML through
/// [`word`]); the refusal names the key, the value and the words allowed.
pub fn parse_word<T: Word>(key: &str, text: &str) -> Result<T, ConfigError> {
    T::from_word(text).ok_or_else(|| out_of_range(key, format!("{text:?}"), T::ALLOWED))
}

/// serde adapters of the [`Word`] settings, one per key so that a refusal names it.
mod word {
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

/// Longest actuation delay the controller handles (its delay line and prediction tables).
pub const MAX_DELAY_S: f64 = 0.1;

fn finite(key: &str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(out_of_range(key, v, "must be finite"))
    }
}

/// The setting `(key, v)` must be above the setting `(key_lo, lo)`.
fn above((key, v): (&str, f64), (key_lo, lo): (&str, f64)) -> Result<(), ConfigError> {
    if v > lo {
        Ok(())
    } else {
        Err(out_of_range(key, v, &format!("must be above {key_lo}")))
    }
}

fn range(key: &str, v: f64, lo: f64, hi: f64, allowed: &str) -> Result<(), ConfigError> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(())
    } else {
        Err(out_of_range(key, v, allowed))
    }
}

/// Parameters an operator may change at run time (`rigctl set KEY=VALUE`), with their
/// current values. Enumerations take their codes: residual.law 0 = disp-vel, 1 = accel-vel,
/// 2 = inverted; delay.compensation 0 = none, 1 = predictive.
pub const RUNTIME_KEYS: &[&str] = &[
    "shock.onset_threshold_mps2",
    "shock.onset_delay_s",
    "shock.end_delay_s",
    "shock.end_fraction",
    "residual.law",
    "residual.hysteresis",
    "residual.min_dwell_s",
    "residual.start_amplitude_m",
    "residual.stop_amplitude_m",
    "delay.actuation_delay_s",
    "delay.compensation",
    "monitor.growth_half_cycles",
    "monitor.growth_ratio",
    "monitor.max_switches_per_period",
    "monitor.model_margin",
    "control.rearm_after_s",
];

impl Config {
    /// Current value of a run-time parameter.
    pub fn get(&self, key: &str) -> Result<f64, ConfigError> {
        Ok(match key {
            "shock.onset_threshold_mps2" => self.shock.onset_threshold_mps2,
            "shock.onset_delay_s" => self.shock.onset_delay_s,
            "shock.end_delay_s" => self.shock.end_delay_s,
            "shock.end_fraction" => self.shock.end_fraction,
            "residual.law" => match self.residual.law {
                ResidualForm::DispVel => 0.0,
                ResidualForm::AccelVel => 1.0,
                ResidualForm::Inverted => 2.0,
            },
            "residual.hysteresis" => self.residual.hysteresis,
            "residual.min_dwell_s" => self.residual.min_dwell_s,
            "residual.start_amplitude_m" => self.residual.start_amplitude_m,
            "residual.stop_amplitude_m" => self.residual.stop_amplitude_m,
            "delay.actuation_delay_s" => self.delay.actuation_delay_s,
            "delay.compensation" => match self.delay.compensation {
                Compensation::None => 0.0,
                Compensation::Predictive => 1.0,
            },
            "monitor.growth_half_cycles" => self.monitor.growth_half_cycles as f64,
            "monitor.growth_ratio" => self.monitor.growth_ratio,
            "monitor.max_switches_per_period" => self.monitor.max_switches_per_period as f64,
            "monitor.model_margin" => self.monitor.model_margin,
            "control.rearm_after_s" => self.control.rearm_after_s,
            _ => return Err(ConfigError::UnknownKey(key.into())),
        })
    }

    /// A copy with one run-time parameter changed, validated as a whole.
    pub fn with(&self, key: &str, value: f64) -> Result<Config, ConfigError> {
        let mut c = self.clone();
        let int = |v: f64| -> Result<u32, ConfigError> {
            if v.fract() == 0.0 && (0.0..=1e6).contains(&v) {
                Ok(v as u32)
            } else {
                Err(out_of_range(key, v, "must be a whole number"))
            }
        };
        match key {
            "shock.onset_threshold_mps2" => c.shock.onset_threshold_mps2 = value,
            "shock.onset_delay_s" => c.shock.onset_delay_s = value,
            "shock.end_delay_s" => c.shock.end_delay_s = value,
            "shock.end_fraction" => c.shock.end_fraction = value,
            "residual.law" => {
                c.residual.law = match int(value)? {
                    0 => ResidualForm::DispVel,
                    1 => ResidualForm::AccelVel,
                    2 => ResidualForm::Inverted,
                    _ => {
                        return Err(out_of_range(
                            key,
                            value,
                            "0 (disp-vel), 1 (accel-vel) or 2 (inverted)",
                        ));
                    }
                }
            }
            "residual.hysteresis" => c.residual.hysteresis = value,
            "residual.min_dwell_s" => c.residual.min_dwell_s = value,
            "residual.start_amplitude_m" => c.residual.start_amplitude_m = value,
            "residual.stop_amplitude_m" => c.residual.stop_amplitude_m = value,
            "delay.actuation_delay_s" => c.delay.actuation_delay_s = value,
            "delay.compensation" => {
                c.delay.compensation = match int(value)? {
                    0 => Compensation::None,
                    1 => Compensation::Predictive,
                    _ => return Err(out_of_range(key, value, "0 (none) or 1 (predictive)")),
                }
            }
            "monitor.growth_half_cycles" => c.monitor.growth_half_cycles = int(value)?,
            "monitor.growth_ratio" => c.monitor.growth_ratio = value,
            "monitor.max_switches_per_period" => c.monitor.max_switches_per_period = int(value)?,
            "monitor.model_margin" => c.monitor.model_margin = value,
            "control.rearm_after_s" => c.control.rearm_after_s = value,
            _ => return Err(ConfigError::UnknownKey(key.into())),
        }
        c.validate()?;
        Ok(c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
            "wait = \"event\"",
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
            "timing.wait = \"sleep\" is out of range: busy or event"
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

    #[test]
    fn runtime_parameters_round_trip_and_validate() {
        let c = Config::default();
        for key in RUNTIME_KEYS {
            let v = c.get(key).unwrap();
            assert_eq!(c.with(key, v).unwrap(), c, "{key}");
        }
        assert_eq!(
            c.with("residual.law", 1.0).unwrap().residual.law,
            ResidualForm::AccelVel
        );
        assert!(c.with("residual.law", 7.0).is_err());
        assert!(c.with("residual.min_dwell_s", -1.0).is_err());
        assert!(matches!(
            c.with("nope", 1.0),
            Err(ConfigError::UnknownKey(_))
        ));
        // Cross-field checks apply to run-time changes too.
        assert!(c.with("residual.stop_amplitude_m", 1.0).is_err());
    }
}
