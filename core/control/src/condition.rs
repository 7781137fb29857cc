//! Conditioning of the samples (docs/architecture.md, *The pipeline*): NaN, saturated and
//! implausible samples never reach the law, the accelerometers' offsets and noise are
//! measured over the first samples at rest (auto-zero), and the thresholds follow the
//! measured noise.

use rig_protocol::FaultCode;

use crate::config::{ConditioningConfig, Config};
use crate::estimator::Noise;
use crate::intake::SampleIn;
use crate::monitor::Trip;

/// Windows the auto-zero waits for a moving mass to come to rest before it gives up and
/// keeps the configured offsets (40 × the 50 ms window: 2 s, far longer than the ring-down
/// of a controlled shock).
const MAX_ZERO_RETRIES: u32 = 40;
/// A mass whose spread exceeds this many times its white noise is moving: white noise
/// alone gives a ratio of 1 ± 0.1 over a window of 100 samples.
const MOVING_RATIO: f64 = 2.0;

/// Sums of the auto-zero window.
#[derive(Debug, Clone, Copy, Default, serde::Serialize, serde::Deserialize)]
struct Zeroing {
    n: u64,
    sum_base: f64,
    sum_mass: f64,
    sum_sq_base: f64,
    sum_sq_mass: f64,
    /// Σ|Δ| of successive base samples: the white noise's share only (σ = mean|Δ|·√π/2),
    /// whatever slow motion there is.
    sum_abs_diff_base: f64,
    prev_base: f64,
    /// The same for the mass channel: a mass still ringing (rigd restarted after a shock)
    /// has a spread far above its white noise.
    sum_abs_diff_mass: f64,
    prev_mass: f64,
    /// Σ(Δ²)² of the mass channel's second differences: white noise σ² · 6 per sample,
    /// blind to a slow vibration left in the window (its second difference is (ω·dt)² A).
    sum_sq_diff2_mass: f64,
    prev_diff_mass: f64,
    min_base: f64,
    max_base: f64,
    /// Windows restarted because the mass was moving.
    retries: u32,
    done: bool,
}

impl Zeroing {
    fn start(auto_zero: bool) -> Self {
        Self {
            done: !auto_zero,
            ..Default::default()
        }
    }

    fn add(&mut self, base: f64, mass: f64) {
        if self.n == 0 {
            self.min_base = base;
            self.max_base = base;
        }
        self.n += 1;
        self.sum_base += base;
        self.sum_mass += mass;
        self.sum_sq_base += base * base;
        self.sum_sq_mass += mass * mass;
        self.min_base = self.min_base.min(base);
        self.max_base = self.max_base.max(base);
        if self.n > 1 {
            self.sum_abs_diff_base += (base - self.prev_base).abs();
            let d = mass - self.prev_mass;
            self.sum_abs_diff_mass += d.abs();
            if self.n > 2 {
                self.sum_sq_diff2_mass += (d - self.prev_diff_mass).powi(2);
            }
            self.prev_diff_mass = d;
        }
        self.prev_base = base;
        self.prev_mass = mass;
    }
}

/// What the auto-zero concluded at the end of a window.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum Zeroed {
    /// The mass is moving (a restart in the middle of a residual vibration): the window
    /// starts again. Reported at the first retry only.
    Waiting { spread: f64, white: f64 },
    /// The mass did not come to rest: the configured offsets are kept.
    MassMoving { spread: f64, white: f64 },
    /// The base moved while zeroing (a shock): the configured offsets are kept.
    BaseMoved { excursion: f64, white: f64 },
    /// Offsets measured, with the sensor noise.
    Measured { base: f64, mass: f64, noise: Noise },
}

impl Zeroed {
    /// The two numbers of its event.
    pub fn values(&self) -> (f64, f64) {
        match *self {
            Zeroed::Waiting { spread, white } | Zeroed::MassMoving { spread, white } => {
                (spread, white)
            }
            Zeroed::BaseMoved { excursion, white } => (excursion, white),
            Zeroed::Measured { base, mass, .. } => (base, mass),
        }
    }
}

/// The alarm texts (a measurement is reported with the thresholds it gives, by the pipeline).
impl core::fmt::Display for Zeroed {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            Zeroed::Waiting { spread, white } => write!(
                f,
                "auto-zero waits: the mass is moving ({spread:.3} m/s² rms, noise {white:.3})"
            ),
            Zeroed::MassMoving { spread, .. } => write!(
                f,
                "auto-zero abandoned: the mass did not come to rest ({spread:.3} m/s² rms); configured offsets kept"
            ),
            Zeroed::BaseMoved { excursion, .. } => write!(
                f,
                "auto-zero abandoned: the base moved ({excursion:.3} m/s²); configured offsets kept"
            ),
            Zeroed::Measured { base, mass, .. } => {
                write!(f, "offsets measured: base {base:.4}, mass {mass:.4} m/s²")
            }
        }
    }
}

/// Offset removal, validity and the auto-zero.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Conditioner {
    base_offset: f64,
    mass_offset: f64,
    zero: Zeroing,
    invalid_run: u32,
    rejected: u64,
}

impl Conditioner {
    /// A decoded state's offsets and auto-zero sums are numbers.
    pub fn check(&self) -> Result<(), &'static str> {
        let z = &self.zero;
        let sums = [
            self.base_offset,
            self.mass_offset,
            z.sum_base,
            z.sum_mass,
            z.sum_sq_base,
            z.sum_sq_mass,
        ];
        if !sums.iter().all(|v| v.is_finite()) {
            return Err("an offset");
        }
        // Counted per sample (`+= 1`): a run's counts, not ones at the brink of overflow.
        if !crate::snapshot::counts(&[z.n, self.rejected])
            || !crate::snapshot::small_counts(&[z.retries, self.invalid_run])
        {
            return Err("a sample count");
        }
        Ok(())
    }

    pub fn new(c: &ConditioningConfig) -> Self {
        Self {
            base_offset: c.base_offset_mps2,
            mass_offset: c.mass_offset_mps2,
            zero: Zeroing::start(c.auto_zero),
            invalid_run: 0,
            rejected: 0,
        }
    }

    /// NaN and implausible values never reach the law. (A clipped channel, at its full
    /// scale or flagged saturated, is valid: the pipeline rides it through,
    /// [`crate::health`].)
    #[inline]
    pub fn is_valid(s: &SampleIn, c: &ConditioningConfig) -> bool {
        s.base_accel_mps2.is_finite()
            && s.mass_accel_mps2.is_finite()
            && s.base_accel_mps2.abs() <= c.max_abs_accel_mps2
            && s.mass_accel_mps2.abs() <= c.max_abs_accel_mps2
    }

    /// A rejected sample: counted; the fault once `conditioning.max_invalid_run` came in a row.
    #[inline]
    pub fn reject(&mut self, c: &ConditioningConfig) -> Option<Trip> {
        self.rejected += 1;
        self.invalid_run += 1;
        (self.invalid_run >= c.max_invalid_run).then_some(Trip {
            code: FaultCode::InvalidSamples,
            value: self.invalid_run as f64,
            limit: c.max_invalid_run as f64,
        })
    }

    /// A valid sample ends a run of invalid ones.
    #[inline]
    pub fn accept(&mut self) {
        self.invalid_run = 0;
    }

    /// Forgets a run of invalid samples (a fault reset, a new session).
    pub fn clear_invalid_run(&mut self) {
        self.invalid_run = 0;
    }

    /// The source started again: the auto-zero too (the offsets found stay until then).
    pub fn restart(&mut self, c: &ConditioningConfig) {
        self.invalid_run = 0;
        self.zero = Zeroing::start(c.auto_zero);
    }

    /// The auto-zero is over (or off): the offsets are the ones to use.
    #[inline]
    pub fn zeroed(&self) -> bool {
        self.zero.done
    }

    #[inline]
    pub fn rejected(&self) -> u64 {
        self.rejected
    }

    /// The accelerations with the offsets removed, (base, mass).
    #[inline]
    pub fn remove_offsets(&self, s: &SampleIn) -> (f64, f64) {
        (
            s.base_accel_mps2 - self.base_offset,
            s.mass_accel_mps2 - self.mass_offset,
        )
    }

    /// One valid sample for the auto-zero (while it runs), over windows of
    /// `conditioning.zero_window_s` at the sample period `period_ns`. The base moved when it
    /// left its mean by half the shock onset threshold, and by far more than its noise could.
    #[inline]
    pub fn zero(&mut self, s: &SampleIn, cfg: &Config, period_ns: u64) -> Option<Zeroed> {
        if self.zero.done {
            return None;
        }
        self.zero_window(s, cfg, period_ns)
    }

    fn zero_window(&mut self, s: &SampleIn, cfg: &Config, period_ns: u64) -> Option<Zeroed> {
        let z = &mut self.zero;
        z.add(s.base_accel_mps2, s.mass_accel_mps2);
        let window = (cfg.conditioning.zero_window_s * 1e9 / period_ns as f64) as u64;
        if z.n < window.max(2) {
            return None;
        }
        let n = z.n as f64;
        let mean = z.sum_base / n;
        let excursion = (z.max_base - mean).max(mean - z.min_base);
        // White noise from the mean |Δ| of successive samples (σ = mean|Δ|·√π/2), and the
        // spread (standard deviation) of a channel over the window.
        let white_of =
            |sum_abs_diff: f64| sum_abs_diff / (n - 1.0) * core::f64::consts::PI.sqrt() / 2.0;
        let std = |sq: f64, mean: f64| (sq / n - mean * mean).max(0.0).sqrt();
        let white = white_of(z.sum_abs_diff_base);
        let white_mass = white_of(z.sum_abs_diff_mass);
        let spread_mass = std(z.sum_sq_mass, z.sum_mass / n);
        // (The µm/s² floor keeps the rounding of a noiseless source from counting as motion.)
        let moving = spread_mass > MOVING_RATIO * white_mass + 1e-6;
        if moving && z.retries < MAX_ZERO_RETRIES {
            // Its mean is not the offset and its spread not the noise: wait for rest.
            let retries = z.retries + 1;
            self.zero = Zeroing {
                retries,
                ..Default::default()
            };
            return (retries == 1).then_some(Zeroed::Waiting {
                spread: spread_mass,
                white: white_mass,
            });
        }
        z.done = true;
        if moving {
            return Some(Zeroed::MassMoving {
                spread: spread_mass,
                white: white_mass,
            });
        }
        // 6 σ: once in 10⁶ windows.
        if excursion > 0.5 * cfg.shock.onset_threshold_mps2 && excursion > 6.0 * white {
            return Some(Zeroed::BaseMoved { excursion, white });
        }
        self.base_offset = z.sum_base / n;
        self.mass_offset = z.sum_mass / n;
        // What is left of a ring-down below the motion test must not count as noise (it
        // would raise the thresholds): the second differences see only the white part.
        let white2_mass = (z.sum_sq_diff2_mass / (6.0 * (n - 2.0).max(1.0))).sqrt();
        Some(Zeroed::Measured {
            base: self.base_offset,
            mass: self.mass_offset,
            noise: Noise {
                base_mps2: std(z.sum_sq_base, self.base_offset),
                mass_mps2: spread_mass.min(white2_mass),
            },
        })
    }
}

/// Thresholds in force: the configured ones, raised to the measured noise (auto-zero).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Thresholds {
    /// Standard deviation of the amplitude estimate at rest, m.
    pub amp_noise_m: f64,
    pub start_amplitude_m: f64,
    pub stop_amplitude_m: f64,
    pub onset_threshold_mps2: f64,
}

impl Thresholds {
    /// Every threshold a finite, non-negative number.
    pub fn is_finite(&self) -> bool {
        [
            self.amp_noise_m,
            self.start_amplitude_m,
            self.stop_amplitude_m,
            self.onset_threshold_mps2,
        ]
        .iter()
        .all(|v| v.is_finite() && *v >= 0.0)
    }

    pub fn configured(cfg: &Config) -> Self {
        Self {
            amp_noise_m: 0.0,
            start_amplitude_m: cfg.residual.start_amplitude_m,
            stop_amplitude_m: cfg.residual.stop_amplitude_m,
            onset_threshold_mps2: cfg.shock.onset_threshold_mps2,
        }
    }

    /// Raised to the noise: the stop amplitude to `noise_stop_factor` σ_A, the start
    /// amplitude to twice the stop amplitude, the shock onset to 6 σ of the base channel
    /// (a false onset once in 10⁹ samples).
    pub fn for_noise(cfg: &Config, amp_noise_m: f64, base_noise_mps2: f64) -> Self {
        let r = &cfg.residual;
        let stop = r.stop_amplitude_m.max(r.noise_stop_factor * amp_noise_m);
        Self {
            amp_noise_m,
            start_amplitude_m: r.start_amplitude_m.max(2.0 * stop),
            stop_amplitude_m: stop,
            onset_threshold_mps2: cfg.shock.onset_threshold_mps2.max(6.0 * base_noise_mps2),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rig_model::sensor::Rng;
    use rig_protocol::sample_flags;

    /// The default 50 ms window at 10 kHz.
    const WINDOW: u64 = 500;

    fn sample(base: f64, mass: f64) -> SampleIn {
        SampleIn {
            base_accel_mps2: base,
            mass_accel_mps2: mass,
            ..Default::default()
        }
    }

    /// Feeds `f(i)` until the auto-zero concludes (or `max` samples).
    fn zero_until(c: &mut Conditioner, max: u64, f: impl Fn(u64) -> (f64, f64)) -> Vec<Zeroed> {
        let cfg = Config::default();
        let mut got = Vec::new();
        for i in 0..max {
            let (b, m) = f(i);
            if let Some(z) = c.zero(&sample(b, m), &cfg, 100_000) {
                got.push(z);
            }
            if c.zeroed() {
                break;
            }
        }
        got
    }

    #[test]
    fn offsets_and_noise_are_measured_at_rest() {
        let mut c = Conditioner::new(&ConditioningConfig::default());
        let mut rng = Rng::new(3);
        let noise: Vec<(f64, f64)> = (0..WINDOW)
            .map(|_| (0.2 + 0.03 * rng.gaussian(), -0.1 + 0.02 * rng.gaussian()))
            .collect();
        let got = zero_until(&mut c, WINDOW, |i| noise[i as usize]);
        let [Zeroed::Measured { base, mass, noise }] = got[..] else {
            panic!("{got:?}");
        };
        assert!((base - 0.2).abs() < 0.01 && (mass + 0.1).abs() < 0.01);
        assert!((noise.base_mps2 - 0.03).abs() < 0.005, "{noise:?}");
        assert!((noise.mass_mps2 - 0.02).abs() < 0.005, "{noise:?}");
        let (b, m) = c.remove_offsets(&sample(0.2, -0.1));
        assert!(b.abs() < 0.01 && m.abs() < 0.01);
    }

    #[test]
    fn a_ringing_mass_is_waited_for_then_given_up() {
        let mut c = Conditioner::new(&ConditioningConfig::default());
        let ring = |i: u64| {
            (
                0.0,
                5.0 * (i as f64 * 2e-3 * 2.0 * core::f64::consts::PI).sin(),
            )
        };
        let got = zero_until(&mut c, 100 * WINDOW, ring);
        assert!(matches!(got[0], Zeroed::Waiting { .. }), "{got:?}");
        assert!(matches!(got[1], Zeroed::MassMoving { .. }), "{got:?}");
        assert_eq!(got.len(), 2, "waiting is reported once");
        let (b, m) = c.remove_offsets(&sample(1.0, 1.0));
        assert_eq!((b, m), (1.0, 1.0), "the configured offsets (0) are kept");
    }

    #[test]
    fn a_base_moving_while_zeroing_keeps_the_configured_offsets() {
        let cfg = ConditioningConfig {
            base_offset_mps2: 0.5,
            ..Default::default()
        };
        let mut c = Conditioner::new(&cfg);
        let got = zero_until(&mut c, WINDOW, |i| (if i == 100 { 3.0 } else { 0.0 }, 0.0));
        assert!(matches!(got[..], [Zeroed::BaseMoved { .. }]), "{got:?}");
        assert_eq!(c.remove_offsets(&sample(0.5, 0.0)), (0.0, 0.0));
    }

    #[test]
    fn invalid_samples_are_refused_and_a_run_of_them_trips() {
        let cfg = ConditioningConfig {
            max_invalid_run: 3,
            ..Default::default()
        };
        assert!(Conditioner::is_valid(&sample(1.0, -1.0), &cfg));
        assert!(!Conditioner::is_valid(&sample(f64::NAN, 0.0), &cfg));
        assert!(!Conditioner::is_valid(&sample(0.0, 501.0), &cfg));
        let mut saturated = sample(0.0, 0.0);
        saturated.flags = sample_flags::MASS_SATURATED;
        assert!(
            Conditioner::is_valid(&saturated, &cfg),
            "a clip is ridden through, not refused"
        );
        let mut c = Conditioner::new(&cfg);
        assert!(c.reject(&cfg).is_none());
        c.accept();
        assert!(c.reject(&cfg).is_none() && c.reject(&cfg).is_none());
        let trip = c.reject(&cfg).expect("the third in a row");
        assert_eq!(
            (trip.code, trip.value, trip.limit),
            (FaultCode::InvalidSamples, 3.0, 3.0)
        );
        assert_eq!(c.rejected(), 4);
    }

    #[test]
    fn thresholds_are_raised_to_the_noise_only() {
        let cfg = Config::default();
        let quiet = Thresholds::for_noise(&cfg, 1e-7, 1e-3);
        assert_eq!(
            (
                quiet.start_amplitude_m,
                quiet.stop_amplitude_m,
                quiet.onset_threshold_mps2
            ),
            (50e-6, 10e-6, 2.0)
        );
        let noisy = Thresholds::for_noise(&cfg, 5e-6, 0.5);
        assert_eq!(noisy.stop_amplitude_m, 4.0 * 5e-6);
        assert_eq!(noisy.start_amplitude_m, 50e-6);
        assert_eq!(noisy.onset_threshold_mps2, 3.0);
        let very = Thresholds::for_noise(&cfg, 10e-6, 0.0);
        assert_eq!(
            very.start_amplitude_m,
            2.0 * very.stop_amplitude_m,
            "twice the stop amplitude"
        );
    }
}
