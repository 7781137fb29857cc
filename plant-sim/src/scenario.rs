//! The scenario of a simulator run: rig, pulse, sensors, coil, faults. From a TOML file,
//! overridden by command-line flags; validated before anything starts.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use rig_model::params::CoilParams;
use rig_model::pulse::{self, Pulse, Shape, Tabulated};
use rig_model::sensor::{G, SensorParams};
use rig_model::{Preset, RigParams};
use serde::{Deserialize, Serialize};

/// A fault injected into the run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Fault {
    pub kind: FaultKind,
    /// Simulation time the fault starts, s.
    pub at_s: f64,
    /// How long it lasts, s (simulation time; wall time for `stall`). 0 = one sample.
    #[serde(default)]
    pub duration_s: f64,
    /// The accelerometer channel it takes (sensor faults: nan, saturate, freeze, stuck,
    /// noise). Unset: both channels, but the mass channel only for `nan`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub channel: Option<Channel>,
    /// `noise`: the factor the channel's noise is multiplied by.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub factor: Option<f64>,
}

/// An accelerometer channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Channel {
    Base,
    Mass,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FaultKind {
    /// Samples are not published (their sequence numbers are skipped).
    Drop,
    /// The channel reads NaN (the mass channel unless one is given).
    Nan,
    /// The channel reads its rail in the direction of the true acceleration, flagged
    /// saturated (a conditioner overload).
    Saturate,
    /// The channel holds its last value; only the electronics' own noise (a tenth of the
    /// sensor's) still moves it.
    Freeze,
    /// The channel repeats its last reading exactly (a dead channel, a DAQ repeating a
    /// value).
    Stuck,
    /// The channel's noise is multiplied by the factor `*K` (a loose cable).
    Noise,
    /// The plant stops publishing (wall-clock duration), then carries on.
    Stall,
    /// The simulator exits without a word, as if it crashed (stops at `at_s`).
    Crash,
}

impl FaultKind {
    /// Whether it takes an accelerometer channel.
    pub fn is_sensor(self) -> bool {
        matches!(
            self,
            FaultKind::Nan
                | FaultKind::Saturate
                | FaultKind::Freeze
                | FaultKind::Stuck
                | FaultKind::Noise
        )
    }
}

impl Fault {
    /// Whether it takes `channel`.
    pub fn takes(&self, channel: Channel) -> bool {
        match self.channel {
            Some(c) => c == channel,
            None => self.kind != FaultKind::Nan || channel == Channel::Mass,
        }
    }
}

impl std::str::FromStr for Fault {
    type Err = String;
    /// `KIND[:CHANNEL]@T[+DUR][*K]`, e.g. `stall@0.5+1.0`, `nan@0.3`, `freeze:mass@0.4+0.3`,
    /// `noise:base@0.5+1*5`.
    fn from_str(s: &str) -> Result<Self, String> {
        let (head, rest) = s
            .split_once('@')
            .ok_or_else(|| format!("{s:?}: a fault is KIND[:CHANNEL]@T[+DURATION][*FACTOR]"))?;
        let (kind, channel) = match head.split_once(':') {
            Some((k, c)) => (k, Some(c)),
            None => (head, None),
        };
        let kind = match kind {
            "drop" => FaultKind::Drop,
            "nan" => FaultKind::Nan,
            "saturate" => FaultKind::Saturate,
            "freeze" => FaultKind::Freeze,
            "stuck" => FaultKind::Stuck,
            "noise" => FaultKind::Noise,
            "stall" => FaultKind::Stall,
            "crash" => FaultKind::Crash,
            k => {
                return Err(format!(
                    "{k:?}: fault kinds are drop, nan, saturate, freeze, stuck, noise, stall, crash"
                ));
            }
        };
        let channel = match channel {
            None => None,
            Some("base") => Some(Channel::Base),
            Some("mass") => Some(Channel::Mass),
            Some(c) => return Err(format!("{s:?}: {c:?} is no channel: base or mass")),
        };
        if channel.is_some() && !kind.is_sensor() {
            return Err(format!(
                "{s:?}: only sensor faults (nan, saturate, freeze, stuck, noise) take a channel"
            ));
        }
        let (rest, factor) = match rest.split_once('*') {
            Some((r, k)) => (r, Some(k)),
            None => (rest, None),
        };
        let factor = match (kind, factor) {
            (FaultKind::Noise, Some(k)) => Some(
                k.parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite() && (1.0..=1000.0).contains(v))
                    .ok_or_else(|| format!("{s:?}: {k:?} is no noise factor in [1, 1000]"))?,
            ),
            (FaultKind::Noise, None) => {
                return Err(format!(
                    "{s:?}: a noise fault needs its factor, e.g. noise:base@0.5+1*5"
                ));
            }
            (_, Some(_)) => return Err(format!("{s:?}: only a noise fault takes *FACTOR")),
            (_, None) => None,
        };
        let (at, dur) = match rest.split_once('+') {
            Some((a, d)) => (a, d),
            None => (rest, "0"),
        };
        let num = |t: &str| -> Result<f64, String> {
            t.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite() && *v >= 0.0)
                .ok_or_else(|| format!("{s:?}: {t:?} is not a time >= 0 in s"))
        };
        Ok(Fault {
            kind,
            at_s: num(at)?,
            duration_s: num(dur)?,
            channel,
            factor,
        })
    }
}

/// Contact time of the simulated tap on the mass (`impulse`, `hammer`), s: a steel-tipped
/// hammer on a small mass, short against the rig's 50-80 ms periods.
pub const HAMMER_WIDTH_S: f64 = 0.001;

/// The whole scenario, as in a TOML file. Every field has a default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Scenario {
    /// Rig preset of Table 5.1.
    pub preset: String,
    /// `simple` or `compound`.
    pub model: String,
    /// Compound model: frequency ratio Ω (μ from 4.43).
    pub omega: f64,
    /// Overrides the preset's damping: ζ for both states (fixed ratio each), if set.
    pub zeta: Option<f64>,
    /// `ideal` or `rl`.
    pub coil_model: String,
    /// Actuation (transport + driver) delay before a command reaches the coil, s.
    pub actuation_delay_s: f64,
    /// Pulse: versed-sine, half-sine, rectangular, impulse (a 1 ms tap on the mass, alias
    /// hammer; `tau_s` sets its contact time), ideal-impulse (the mass starts with a velocity
    /// no sample shows, eq. 2.7), decaying-sine, shaker (the thesis's shaker played the
    /// lab's two-pulse drive, 6.2.2: its duration follows from `added_mass_kg`),
    /// shaker-matched (the two-pulse drive matched to a shaker whose half period is τ),
    /// random (broadband, 0-200 Hz, for identification), sine (a dwell at `freq_hz`), sweep
    /// (logarithmic, `from_hz` to `to_hz`), csv:FILE or none. sine, sweep and random last
    /// from the onset to the end of the run.
    pub pulse: String,
    /// Pulse duration τ, s (or give tau_hat).
    pub tau_s: Option<f64>,
    /// Pulse duration over the coils-on natural period, τ/T.
    pub tau_hat: Option<f64>,
    /// versed-sine: peak base displacement ξc, m. impulse: velocity given to the mass, m/s.
    /// random: rms base acceleration, m/s². Others: peak base acceleration, m/s².
    pub amplitude: Option<f64>,
    /// sine: the dwell's frequency, Hz.
    pub freq_hz: Option<f64>,
    /// sweep: start and end frequencies, Hz.
    pub from_hz: Option<f64>,
    pub to_hz: Option<f64>,
    /// sine, sweep: the raised-cosine ramp at each end of the excitation, s.
    pub ramp_s: f64,
    /// When the pulse starts, s.
    pub onset_s: f64,
    /// The pulse repeats every this many seconds from the onset on (0: once). For pulses
    /// after which the base is at rest: versed-sine, impulse (tap), ideal-impulse.
    pub repeat_s: f64,
    /// Length of the run, s.
    pub duration_s: f64,
    /// Sample rate, Hz.
    pub rate_hz: f64,
    /// Coil state before any command arrives (and with no controller): on or off.
    pub initial_coil: String,
    /// Sensor noise, g rms (both channels).
    pub noise_g_rms: f64,
    /// True offset at the ADC input of the mass channel, V (the controller must remove it).
    pub mass_offset_v: f64,
    /// True offset at the ADC input of the base channel, V.
    pub base_offset_v: f64,
    /// The accelerometers' measurement range, g (both channels; unset: the ADC's full scale,
    /// 10.1 g on the base channel, 10.7 g on the mass channel): they clip there, flagged
    /// saturated, like real ones.
    pub full_scale_g: Option<f64>,
    /// The base accelerometer's range, g, in place of `full_scale_g` (a shock lab picks the
    /// table's accelerometer for the shock, the isolated mass's for its smaller response).
    pub base_full_scale_g: Option<f64>,
    /// The mass accelerometer's range, g, in place of `full_scale_g`.
    pub mass_full_scale_g: Option<f64>,
    /// shaker: mass added to the shaker's table, kg (6.2.2: 0, 1 and 2 kg).
    pub added_mass_kg: f64,
    /// shaker: `lab` (the WAV file of 6.2.2: 5 ms pulses, the second 0.77 of the first at
    /// 0.025 s, whatever the load) or `matched` (spacing and ratio that cancel the loaded
    /// shaker's ringing, 6.1).
    pub drive: String,
    /// shaker: the lab drive's spacing, s, in place of 0.025.
    pub drive_spacing_s: Option<f64>,
    /// shaker: the lab drive's second-over-first ratio, in place of 0.77.
    pub drive_ratio: Option<f64>,
    /// shaker: each drive pulse's length, s, in place of 0.005 (both drives).
    pub drive_width_s: Option<f64>,
    /// Seed of the noise.
    pub seed: u64,
    pub faults: Vec<Fault>,
}

impl Default for Scenario {
    fn default() -> Self {
        Self {
            preset: "nylon-12v".into(),
            model: "simple".into(),
            omega: 3.0,
            zeta: None,
            coil_model: "rl".into(),
            actuation_delay_s: 0.0,
            pulse: "versed-sine".into(),
            tau_s: None,
            tau_hat: None,
            amplitude: None,
            freq_hz: None,
            from_hz: None,
            to_hz: None,
            ramp_s: 0.3,
            onset_s: 0.2,
            repeat_s: 0.0,
            duration_s: 2.0,
            rate_hz: 10_000.0,
            initial_coil: "on".into(),
            noise_g_rms: 0.003,
            mass_offset_v: 0.0,
            base_offset_v: 0.0,
            full_scale_g: None,
            base_full_scale_g: None,
            mass_full_scale_g: None,
            added_mass_kg: 0.0,
            drive: "lab".into(),
            drive_spacing_s: None,
            drive_ratio: None,
            drive_width_s: None,
            seed: 1,
            faults: Vec::new(),
        }
    }
}

/// Everything built from a validated scenario.
#[derive(Debug)]
pub struct Built {
    pub rig: RigParams,
    pub preset: Preset,
    pub pulse: Pulse,
    pub pulse_name: String,
    pub tau_s: f64,
    pub initial_level: f64,
    pub mass_sensor: SensorParams,
    pub base_sensor: SensorParams,
    /// The pulse's repetition period, s (`None`: once).
    pub repeat_s: Option<f64>,
}

impl Scenario {
    pub fn from_file(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read scenario file {}", path.display()))?;
        toml::from_str(&text).with_context(|| format!("scenario file {}", path.display()))
    }

    pub fn build(&self) -> Result<Built> {
        let (preset, rig) = self.rig()?;
        self.check_run()?;
        let initial_level = match self.initial_coil.as_str() {
            "on" => 1.0,
            "off" => 0.0,
            c => bail!("initial coil = {c:?} is not valid: use on or off"),
        };
        let (tau_s, needs_tau) = self.tau(rig.period_on())?;
        let pulse = self.pulse(tau_s)?;
        let (mass_sensor, base_sensor) = self.sensors();
        let repeat_s = if self.repeat_s == 0.0 {
            None
        } else {
            rig_model::Plant::new(rig, pulse.clone(), self.onset_s, initial_level)
                .set_repeat(self.repeat_s)
                .map_err(|e| anyhow::anyhow!("repeat = {} s: {e}", self.repeat_s))?;
            Some(self.repeat_s)
        };
        Ok(Built {
            repeat_s,
            rig,
            preset,
            tau_s: if needs_tau { tau_s } else { pulse.duration() },
            pulse,
            pulse_name: self.pulse.clone(),
            initial_level,
            mass_sensor,
            base_sensor,
        })
    }

    /// The rig of the preset with the scenario's damping, coil and model choices.
    fn rig(&self) -> Result<(Preset, RigParams)> {
        let preset = Preset::parse(&self.preset).map_err(|e| anyhow::anyhow!("preset: {e}"))?;
        let mut rig = preset.params();
        if let Some(z) = self.zeta {
            if !(0.0..1.0).contains(&z) {
                bail!("zeta = {z} is out of range: must be in [0, 1)");
            }
            rig.c_on_nspm = rig_model::params::damping_constant(z, rig.k_on_npm, rig.mass_kg);
            rig.c_off_nspm = rig_model::params::damping_constant(z, rig.k_off_npm, rig.mass_kg);
        }
        rig.coil = match self.coil_model.as_str() {
            "rl" => rig.coil,
            "ideal" => CoilParams::Ideal,
            m => bail!("coil_model = {m:?} is not valid: use rl or ideal"),
        };
        match self.model.as_str() {
            "simple" => {}
            "compound" => {
                if !(self.omega > 0.0 && self.omega.is_finite()) {
                    bail!("omega = {} is out of range: must be > 0", self.omega);
                }
                rig = rig.with_compound_omega(self.omega, 0.0);
            }
            m => bail!("model = {m:?} is not valid: use simple or compound"),
        }
        rig.validate().map_err(|e| anyhow::anyhow!("rig: {e}"))?;
        Ok((preset, rig))
    }

    /// The run's own ranges: rate, duration, onset, delay, noise, fault times.
    fn check_run(&self) -> Result<()> {
        if !(self.rate_hz >= 100.0 && self.rate_hz <= 100_000.0) {
            bail!("rate = {} Hz is out of range: 100 to 100000", self.rate_hz);
        }
        if !(self.duration_s > 0.0 && self.duration_s <= 3600.0) {
            bail!(
                "duration = {} s is out of range: (0, 3600]",
                self.duration_s
            );
        }
        if !(self.onset_s >= 0.0 && self.onset_s < self.duration_s) {
            bail!(
                "onset = {} s is out of range: [0, duration = {})",
                self.onset_s,
                self.duration_s
            );
        }
        if !(0.0..=1.0).contains(&self.actuation_delay_s) {
            bail!(
                "actuation delay = {} s is out of range: [0, 1]",
                self.actuation_delay_s
            );
        }
        if !(0.0..=1.0).contains(&self.noise_g_rms) {
            bail!("noise = {} g rms is out of range: [0, 1]", self.noise_g_rms);
        }
        for (what, g) in [
            ("full scale", self.full_scale_g),
            ("base full scale", self.base_full_scale_g),
            ("mass full scale", self.mass_full_scale_g),
        ] {
            if let Some(g) = g
                && !(0.1..=100_000.0).contains(&g)
            {
                bail!("{what} = {g} g is out of range: [0.1, 100000]");
            }
        }
        if let Some(f) = self.faults.iter().find(|f| f.at_s > self.duration_s) {
            bail!(
                "fault {:?} at {} s is after the end of the run ({} s)",
                f.kind,
                f.at_s,
                self.duration_s
            );
        }
        Ok(())
    }

    /// The pulse duration τ, s, and whether the pulse takes one (`t_on`: the coils-on period).
    fn tau(&self, t_on: f64) -> Result<(f64, bool)> {
        let tau_s = match (self.tau_s, self.tau_hat) {
            (Some(_), Some(_)) => bail!("give the pulse duration as tau or tau-hat, not both"),
            (Some(t), None) => t,
            (None, Some(r)) => r * t_on,
            // Default: the thesis's shortest shaker pulse, τ/T = 0.44.
            (None, None) => 0.44 * t_on,
        };
        if self.pulse == "shaker" && (self.tau_s.is_some() || self.tau_hat.is_some()) {
            bail!(
                "pulse = \"shaker\" takes no duration: the shaker's half period sets it \
                 (added_mass_kg); for a pulse of a chosen τ use shaker-matched"
            );
        }
        let needs_tau = !matches!(
            self.pulse.as_str(),
            "impulse"
                | "hammer"
                | "ideal-impulse"
                | "none"
                | "sine"
                | "sweep"
                | "random"
                | "shaker"
        ) && !self.pulse.starts_with("csv:");
        if needs_tau && !(tau_s > 0.0 && tau_s <= 10.0) {
            bail!("pulse duration τ = {tau_s} s is out of range: (0, 10]");
        }
        Ok((tau_s, needs_tau))
    }

    /// The base excitation named by `pulse`, with its amplitude checked.
    fn pulse(&self, tau_s: f64) -> Result<Pulse> {
        let amp = self.amplitude;
        let check_amp = |a: f64, unit: &str, max: f64| -> Result<f64> {
            if a.is_finite() && a.abs() <= max && a != 0.0 {
                Ok(a)
            } else {
                bail!("amplitude = {a} {unit} is out of range: non-zero, |a| <= {max}")
            }
        };
        let shaker_set = self.added_mass_kg != 0.0
            || self.drive != "lab"
            || self.drive_spacing_s.is_some()
            || self.drive_ratio.is_some()
            || self.drive_width_s.is_some();
        if shaker_set && self.pulse != "shaker" {
            bail!(
                "added_mass_kg, drive, drive_spacing_s, drive_ratio and drive_width_s are the \
                 shaker's: they need pulse = \"shaker\" (the pulse is {:?})",
                self.pulse
            );
        }
        Ok(match self.pulse.as_str() {
            "none" => Pulse::None,
            "versed-sine" => Pulse::VersedSine {
                amplitude_m: check_amp(amp.unwrap_or(0.5e-3), "m", 0.05)?,
                tau_s,
            },
            "half-sine" | "rectangular" => Pulse::Acceleration {
                shape: Shape::parse(&self.pulse).expect("listed"),
                amplitude_mps2: check_amp(amp.unwrap_or(10.0), "m/s²", 1000.0)?,
                tau_s,
            },
            "impulse" | "hammer" => Pulse::Hammer {
                velocity_mps: check_amp(amp.unwrap_or(0.05), "m/s", 10.0)?,
                width_s: match self.tau_s {
                    Some(w) if w > 0.0 && w <= 0.02 => w,
                    Some(w) => bail!("tap duration τ = {w} s is out of range: (0, 0.02]"),
                    None => HAMMER_WIDTH_S,
                },
            },
            "ideal-impulse" => Pulse::Impulse {
                velocity_mps: check_amp(amp.unwrap_or(0.05), "m/s", 10.0)?,
            },
            "decaying-sine" => pulse::decaying_sine(
                check_amp(amp.unwrap_or(15.0), "m/s²", 1000.0)?,
                tau_s,
                pulse::SHAKER_ZETA,
            ),
            "random" => pulse::broadband(
                check_amp(amp.unwrap_or(2.0), "m/s² rms", 1000.0)?,
                self.duration_s - self.onset_s,
                200.0,
                self.seed,
            ),
            "sine" | "sweep" => self.sustained(check_amp(amp.unwrap_or(0.6), "m/s²", 1000.0)?)?,
            "shaker" => self.shaker(check_amp(amp.unwrap_or(15.0), "m/s²", 1000.0)?)?,
            "shaker-matched" => pulse::shaker_pulse(
                check_amp(amp.unwrap_or(15.0), "m/s²", 1000.0)?,
                tau_s,
                pulse::SHAKER_ZETA,
            ),
            p if p.starts_with("csv:") => load_csv(&PathBuf::from(&p[4..]), amp.unwrap_or(1.0))?,
            p => bail!(
                "pulse = {p:?} is not valid: use versed-sine, half-sine, rectangular, impulse \
                 (hammer), ideal-impulse, decaying-sine, shaker, shaker-matched, random, sine, \
                 sweep, csv:FILE \
                 or none"
            ),
        })
    }

    /// The thesis's shaker with `added_mass_kg` on its table, played the lab's drive (with
    /// any of its spacing, ratio and width given) or the matched one.
    fn shaker(&self, amplitude_mps2: f64) -> Result<Pulse> {
        let shaker = pulse::Shaker::THESIS.with_added_mass(self.added_mass_kg);
        shaker.validate().map_err(anyhow::Error::msg)?;
        let fixed = self.drive_spacing_s.is_some() || self.drive_ratio.is_some();
        let drive = match self.drive.as_str() {
            "lab" => pulse::ShakerDrive::LAB,
            "matched" if !fixed => pulse::ShakerDrive::matched(&shaker),
            "matched" => bail!(
                "drive = \"matched\" computes its spacing and ratio: give drive_spacing_s and \
                 drive_ratio only with drive = \"lab\""
            ),
            d => bail!("drive = {d:?} is not valid: use lab or matched"),
        };
        let drive = pulse::ShakerDrive {
            width_s: self.drive_width_s.unwrap_or(drive.width_s),
            ratio: self.drive_ratio.unwrap_or(drive.ratio),
            spacing_s: self.drive_spacing_s.unwrap_or(drive.spacing_s),
        };
        drive.validate().map_err(anyhow::Error::msg)?;
        Ok(pulse::shaker_driven(amplitude_mps2, &shaker, &drive))
    }

    /// The sine dwell or the sweep, from the onset to the end of the run.
    fn sustained(&self, amplitude: f64) -> Result<Pulse> {
        let span = self.duration_s - self.onset_s;
        let need = |v: Option<f64>, flag: &str| {
            v.ok_or_else(|| anyhow::anyhow!("pulse = {:?} needs {flag}", self.pulse))
        };
        let freqs = if self.pulse == "sine" {
            vec![need(self.freq_hz, "--freq HZ (freq_hz)")?]
        } else {
            vec![
                need(self.from_hz, "--from HZ (from_hz)")?,
                need(self.to_hz, "--to HZ (to_hz)")?,
            ]
        };
        // Checked before the table is built: it holds 200 points a cycle of the highest
        // frequency, which must also stay well below the sample rate to be sampled at all.
        let bad = |e: String| anyhow::anyhow!("pulse = {:?}: {e}", self.pulse);
        pulse::check_sustained(&freqs, span, self.ramp_s).map_err(bad)?;
        let f_max = freqs.iter().cloned().fold(0.0, f64::max);
        if f_max > self.rate_hz / 10.0 {
            return Err(bad(format!(
                "{f_max} Hz is above a tenth of the {} Hz sample rate",
                self.rate_hz
            )));
        }
        let points = span * 200.0 * f_max;
        if points > 1e8 {
            return Err(bad(format!(
                "{span} s at {f_max} Hz is {points:.1e} table points, more than 1e8: shorten the run"
            )));
        }
        Ok(if self.pulse == "sine" {
            pulse::sine(amplitude, freqs[0], span, self.ramp_s)
        } else {
            pulse::sweep(amplitude, freqs[0], freqs[1], span, self.ramp_s)
        })
    }

    /// The two accelerometers with the scenario's noise and offsets: (mass, base).
    fn sensors(&self) -> (SensorParams, SensorParams) {
        let mut mass_sensor = SensorParams::mass_default();
        let mut base_sensor = SensorParams::base_default();
        for (s, off, range) in [
            (&mut mass_sensor, self.mass_offset_v, self.mass_full_scale_g),
            (&mut base_sensor, self.base_offset_v, self.base_full_scale_g),
        ] {
            s.noise_mps2_rms = self.noise_g_rms * G;
            s.true_offset_v = off;
            s.calibration.full_scale_g = range.or(self.full_scale_g);
        }
        (mass_sensor, base_sensor)
    }
}

/// A recorded base acceleration: CSV with a header and columns `t_s,base_accel_mps2`
/// (uniformly sampled; extra columns are ignored), times from the onset.
fn load_csv(path: &Path, scale: f64) -> Result<Pulse> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read pulse file {}", path.display()))?;
    parse_pulse_csv(&text, &path.display().to_string(), scale)
}

/// The pulse of `--pulse csv:FILE` from the file's text (`name` labels the errors):
/// `t_s,base_accel_mps2` rows, uniformly spaced, an optional header, `#` comments; the
/// accelerations are multiplied by `scale`.
pub fn parse_pulse_csv(text: &str, name: &str, scale: f64) -> Result<Pulse> {
    let mut t = Vec::new();
    let mut a = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut cols = line.split(',');
        let (c0, c1) = (cols.next(), cols.next());
        let (Some(c0), Some(c1)) = (c0, c1) else {
            bail!("{}:{}: need two columns t_s,base_accel_mps2", name, i + 1);
        };
        match (c0.trim().parse::<f64>(), c1.trim().parse::<f64>()) {
            (Ok(x), Ok(y)) if x.is_finite() && y.is_finite() => {
                t.push(x);
                a.push(y * scale);
            }
            _ if t.is_empty() && i == 0 => continue, // header
            _ => bail!("{}:{}: not two numbers: {line:?}", name, i + 1),
        }
    }
    if t.len() < 2 {
        bail!("{}: need at least two samples", name);
    }
    let dt = t[1] - t[0];
    if dt <= 0.0 {
        bail!("{}: times must increase", name);
    }
    for w in t.windows(2) {
        if ((w[1] - w[0]) / dt - 1.0).abs() > 1e-3 {
            bail!(
                "{}: samples must be uniformly spaced (found steps {} and {} s)",
                name,
                dt,
                w[1] - w[0]
            );
        }
    }
    let span = dt * (t.len() - 1) as f64;
    let pulse = Tabulated::from_accel(dt, a, span, true);
    if !(span.is_finite() && pulse.is_finite()) {
        bail!("{name}: the base motion of this pulse overflows (accelerations or times too large)");
    }
    Ok(Pulse::Tabulated(pulse))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The fuzz target pulse_csv's invariant (an accepted pulse is finite) failed on these:
    /// finite but huge values were accepted while the integrated base motion overflowed to
    /// ±inf (and the simulation with it).
    #[test]
    fn a_pulse_csv_whose_motion_overflows_is_refused() {
        for text in [
            "0,1e308\n1e300,1e308\n",
            "0,1e200\n1e200,-1e200\n2e200,1e200\n",
            // Found after: the samples are finite, the slope between them is not (the
            // base motion at t = 0 was ∞·0, a NaN).
            "t_s,base_accel_mps2\n0.000000,-0.01209192757651e308\n0.000100,0.006\n0.000200,0.036\n",
        ] {
            let Err(e) = parse_pulse_csv(text, "big.csv", 1.0) else {
                panic!("accepted");
            };
            assert!(e.to_string().contains("overflows"), "{e}");
        }
        let ok = parse_pulse_csv("t_s,a\n0,1\n0.001,-1\n0.002,0\n", "ok.csv", 1.0).unwrap();
        assert!(ok.peak_accel().is_finite() && ok.peak_accel() > 0.0);
    }

    #[test]
    fn faults_parse() {
        let f: Fault = "stall@0.5+1.0".parse().unwrap();
        assert_eq!(f.kind, FaultKind::Stall);
        assert_eq!((f.at_s, f.duration_s), (0.5, 1.0));
        let f: Fault = "nan@0.3".parse().unwrap();
        assert_eq!(f.duration_s, 0.0);
        assert!("boom@1".parse::<Fault>().is_err());
        assert!("nan".parse::<Fault>().is_err());
        assert!("nan@-1".parse::<Fault>().is_err());
    }

    #[test]
    fn defaults_build_and_bad_values_name_the_key() {
        let b = Scenario::default().build().unwrap();
        assert!((b.tau_s / b.rig.period_on() - 0.44).abs() < 1e-12);
        let s = Scenario {
            rate_hz: 5.0,
            ..Default::default()
        };
        assert!(s.build().unwrap_err().to_string().contains("rate = 5 Hz"));
        let s = Scenario {
            pulse: "square".into(),
            ..Default::default()
        };
        assert!(
            s.build()
                .unwrap_err()
                .to_string()
                .contains("pulse = \"square\"")
        );
        let toml_err = toml::from_str::<Scenario>("presett = \"x\"")
            .unwrap_err()
            .to_string();
        assert!(toml_err.contains("presett"), "{toml_err}");
    }

    #[test]
    fn the_shaker_takes_its_mass_and_drive_and_refuses_what_is_not_its() {
        let shaker = |f: fn(&mut Scenario)| {
            let mut s = Scenario {
                pulse: "shaker".into(),
                ..Scenario::default()
            };
            f(&mut s);
            s.build()
        };
        // The duration follows from the mass: 25 ms unloaded, 30.2 ms with 1 kg.
        let b = shaker(|_| {}).unwrap();
        assert!((b.tau_s - 0.025).abs() < 1e-12, "{}", b.tau_s);
        let b = shaker(|s| s.added_mass_kg = 1.0).unwrap();
        assert!((b.tau_s - 0.0302).abs() < 1e-4, "{}", b.tau_s);
        assert!(shaker(|s| s.drive = "matched".into()).is_ok());
        let err = |r: Result<Built>| match r {
            Ok(_) => panic!("accepted"),
            Err(e) => e.to_string(),
        };
        assert!(err(shaker(|s| s.tau_s = Some(0.03))).contains("shaker-matched"));
        assert!(err(shaker(|s| s.added_mass_kg = -1.0)).contains("out of range"));
        assert!(err(shaker(|s| s.drive = "wav".into())).contains("lab or matched"));
        assert!(err(shaker(|s| s.drive_ratio = Some(3.0))).contains("out of range"));
        assert!(shaker(|s| s.drive_width_s = Some(0.004)).is_ok());
        assert!(err(shaker(|s| s.drive_width_s = Some(0.5))).contains("out of range"));
        let both = shaker(|s| {
            s.drive = "matched".into();
            s.drive_spacing_s = Some(0.03);
        });
        assert!(err(both).contains("only with drive"));
        let other = Scenario {
            added_mass_kg: 1.0,
            ..Scenario::default()
        };
        assert!(err(other.build()).contains("need pulse = \"shaker\""));
    }

    #[test]
    fn scenario_file_round_trips() {
        let s = Scenario {
            faults: vec!["drop@0.4+0.01".parse().unwrap()],
            ..Default::default()
        };
        let text = toml::to_string(&s).unwrap();
        assert_eq!(toml::from_str::<Scenario>(&text).unwrap(), s);
    }
}
