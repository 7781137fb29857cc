//! The base's own motion. The thesis assumes the base at rest once the shock is over; on a
//! shaker, a humming floor or a ringing table it keeps moving, and then what the residual law
//! does depends on the forcing's frequency (see [`rig_model::studies::switching_crossover_hz`]:
//! below the crossover, switching drives the rig towards its soft resonance).
//!
//! [`BaseWatch`] follows the base acceleration, band-passed to the rig's band (a high-pass
//! at 1 Hz, so that an offset drifting after the auto-zero cannot keep it "moving", and a
//! low-pass, so that the sensor's broadband noise does not hide a small forcing): whether the base is quiet, the
//! lobes between its zero crossings (counted past a hysteresis band of 5 σ of the filtered
//! noise: a false crossing once in 3.5 million samples), their peaks, and from the last
//! half periods the forcing's frequency when it is steady (a sine dwell, a sweep, a ringing
//! table) or none when it is not (random vibration). Allocation-free, per sample.

use crate::estimator::HighPass;
use rig_model::memo::Memo;

/// Half periods the frequency is measured over.
const HALVES: usize = 6;

/// The half periods of a steady forcing agree within this share of their mean (a log sweep
/// of 3 octaves in 20 s changes by 6.5 % over 6 half periods at 5 Hz).
const STEADY_SPREAD: f64 = 0.25;

/// The hysteresis band on the filtered base acceleration, in σ of its noise.
const BAND_SIGMAS: f64 = 5.0;

/// The high-pass corner, Hz: a fifth of the lowest forcing the studies sweep (5 Hz), where
/// it passes 98 % of the amplitude; an offset step decays with 0.16 s.
const DRIFT_CORNER_HZ: f64 = 1.0;

/// A second-order Butterworth low-pass (bilinear transform, `Q = 1/√2`).
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
struct LowPass {
    b: [f64; 3],
    a: [f64; 2],
    x: [f64; 2],
    y: [f64; 2],
}

impl LowPass {
    fn new(cutoff_hz: f64, dt: f64) -> Self {
        let k = (std::f64::consts::PI * cutoff_hz * dt).tan();
        let q = std::f64::consts::FRAC_1_SQRT_2;
        let norm = 1.0 / (1.0 + k / q + k * k);
        Self {
            b: [k * k * norm, 2.0 * k * k * norm, k * k * norm],
            a: [2.0 * (k * k - 1.0) * norm, (1.0 - k / q + k * k) * norm],
            x: [0.0; 2],
            y: [0.0; 2],
        }
    }

    #[inline]
    fn step(&mut self, x: f64) -> f64 {
        let y = self.b[0] * x + self.b[1] * self.x[0] + self.b[2] * self.x[1]
            - self.a[0] * self.y[0]
            - self.a[1] * self.y[1];
        self.x = [x, self.x[0]];
        self.y = [y, self.y[0]];
        y
    }
}

/// The white-noise power gain `Σ h[n]²` of the high-pass and low-pass in cascade, from
/// their impulse response. The drift corner's pole makes that response some 3·10⁴ samples
/// long, about a million instructions, and every pipeline built asks for it, and rebuilds its
/// watch when it learns its noise at arming, inside a sample. The gain depends only on the
/// sample period and the cutoff, so it is kept per pair ([`Memo`]: found again without
/// allocating, the same bits as computing it). (A closed form, the Lyapunov sum of a
/// realisation by doubling, was 2.5e-10 off the 30-digit sum at 50 kHz and 20 Hz: the
/// low-pass's near-double pole makes its powers ill-conditioned.)
fn noise_gain(cutoff_hz: f64, dt: f64) -> f64 {
    static KNOWN: Memo<2, 16> = Memo::new();
    KNOWN.get_or([cutoff_hz.to_bits(), dt.to_bits()], || {
        impulse_power(
            HighPass::new(DRIFT_CORNER_HZ, dt),
            LowPass::new(cutoff_hz, dt),
        )
    })
}

fn impulse_power(mut hp: HighPass, mut lp: LowPass) -> f64 {
    let mut sum = 0.0;
    for n in 0..200_000 {
        let h = lp.step(hp.step(if n == 0 { 1.0 } else { 0.0 }));
        sum += h * h;
        if n > 1000 && h.abs() < 1e-12 {
            break;
        }
    }
    sum
}

/// The forcing going on now, a first guess while [`BaseWatch::frequency_hz`] cannot tell.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Current {
    /// The frequency of the last whole half period, Hz; or, before one, the most it can be
    /// (`at_most`) for the lobe under way to have lasted as long as it has.
    pub freq_hz: f64,
    pub at_most: bool,
    /// The base amplitude: the larger of the last two lobes' peaks and the one under way,
    /// m/s² (filtered).
    pub amp_mps2: f64,
}

/// What the base is doing, per sample.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct BaseWatch {
    hp: HighPass,
    lp: LowPass,
    /// Hysteresis band of the crossings, m/s² (filtered).
    band: f64,
    /// The base is quiet after this long without a sample outside the band, ns.
    quiet_after_ns: u64,
    /// The sample period and the last sample's time, ns: time without samples (a gap, a
    /// stall) is no evidence of anything and is taken out of every interval.
    dt_ns: u64,
    last_t_ns: Option<u64>,
    last_loud_ns: Option<u64>,
    /// The base became loud (left the band after a quiet spell) at.
    loud_since_ns: u64,
    sign: i8,
    last_cross_ns: Option<u64>,
    /// The lobe under way began before it was seen (after a restart or a gap).
    partial: bool,
    /// The last half periods, ns (a ring).
    halves: [u64; HALVES],
    n_halves: usize,
    /// The peak of the lobe under way and of the last completed ones.
    lobe_peak: f64,
    last_peaks: [f64; 2],
    /// Completed lobes since the base became loud.
    lobes: u32,
}

impl BaseWatch {
    /// A decoded state's half-period count is one a run reaches (each half period adds one).
    pub fn check(&self) -> Result<(), &'static str> {
        if !crate::snapshot::counts(&[self.n_halves as u64])
            || !crate::snapshot::small_counts(&[self.lobes])
        {
            return Err("a half-period count");
        }
        Ok(())
    }

    /// For samples `dt` apart: the rig's band up to `cutoff_hz`, the base channel's noise
    /// `noise_mps2` rms (unfiltered), and quiet after `quiet_after_s` without forcing.
    pub fn new(dt: f64, cutoff_hz: f64, noise_mps2: f64, quiet_after_s: f64) -> Self {
        let cutoff = cutoff_hz.min(0.25 / dt);
        let lp = LowPass::new(cutoff, dt);
        let hp = HighPass::new(DRIFT_CORNER_HZ, dt);
        let band = BAND_SIGMAS * noise_mps2 * noise_gain(cutoff, dt).sqrt();
        Self {
            hp,
            lp,
            band,
            quiet_after_ns: (quiet_after_s * 1e9) as u64,
            dt_ns: (dt * 1e9).round() as u64,
            last_t_ns: None,
            last_loud_ns: None,
            loud_since_ns: 0,
            sign: 0,
            last_cross_ns: None,
            partial: false,
            halves: [0; HALVES],
            n_halves: 0,
            lobe_peak: 0.0,
            last_peaks: [0.0; 2],
            lobes: 0,
        }
    }

    /// The hysteresis band on the filtered acceleration, m/s².
    pub fn band_mps2(&self) -> f64 {
        self.band
    }

    /// Tuned alike: the same sample period, band and quiet time.
    pub fn same_setup(&self, other: &Self) -> bool {
        self.dt_ns == other.dt_ns
            && self.band == other.band
            && self.quiet_after_ns == other.quiet_after_ns
    }

    /// One sample of the base acceleration (offset removed), m/s², at `t_ns`.
    #[inline]
    pub fn update(&mut self, t_ns: u64, base_accel: f64) {
        if let Some(last) = self.last_t_ns {
            if t_ns < last {
                // Time went back (a source's clock stepped): every instant kept is void.
                self.reset();
            } else {
                let gap = (t_ns - last).saturating_sub(self.dt_ns);
                if gap > self.dt_ns {
                    self.skip(gap);
                }
            }
        }
        self.last_t_ns = Some(t_ns);
        let a = self.lp.step(self.hp.step(base_accel));
        if a.abs() > self.band {
            if self.quiet(t_ns) {
                self.restart();
                self.loud_since_ns = t_ns;
            }
            self.last_loud_ns = Some(t_ns);
        }
        self.lobe_peak = self.lobe_peak.max(a.abs());
        let s = if a > self.band {
            1
        } else if a < -self.band {
            -1
        } else {
            return;
        };
        if s == self.sign {
            return;
        }
        let previous = self.sign;
        self.sign = s;
        // A lobe starts here. The first after a restart or a gap began before it was seen,
        // so its length is no half period (it bounds one from below: [`Self::current`]).
        let whole = previous != 0 && !self.partial;
        if let (Some(last), true) = (self.last_cross_ns, whole) {
            self.halves[self.n_halves % HALVES] = t_ns.saturating_sub(last);
            self.n_halves += 1;
            self.complete_lobe();
        }
        self.partial = previous == 0;
        self.last_cross_ns = Some(t_ns);
    }

    /// Moves the loud spell `gap_ns` later, as if the gap had not been; the half period
    /// across the gap is not known, so the lobe under way is partial.
    fn skip(&mut self, gap_ns: u64) {
        if let Some(t) = &mut self.last_loud_ns {
            *t = t.saturating_add(gap_ns);
        }
        self.loud_since_ns = self.loud_since_ns.saturating_add(gap_ns);
        if let Some(t) = &mut self.last_cross_ns {
            *t = t.saturating_add(gap_ns);
        }
        self.partial = true;
    }

    fn complete_lobe(&mut self) {
        let peak = self.lobe_peak;
        self.last_peaks = [peak, self.last_peaks[0]];
        self.lobes = self.lobes.saturating_add(1);
        self.lobe_peak = 0.0;
    }

    /// The base became loud after a quiet spell: what was measured before is another
    /// excitation's.
    fn restart(&mut self) {
        self.sign = 0;
        self.partial = false;
        self.last_cross_ns = None;
        self.n_halves = 0;
        self.lobes = 0;
        self.lobe_peak = 0.0;
        self.last_peaks = [0.0; 2];
    }

    /// A shock's pulse ended at `t_ns`: the lobes so far were the shock's, and a forcing is
    /// measured from here (the base counts as moving since now, if it still moves).
    pub fn restart_at(&mut self, t_ns: u64) {
        self.restart();
        self.loud_since_ns = t_ns;
    }

    /// Forgets everything (estimation restarts).
    pub fn reset(&mut self) {
        self.restart();
        self.last_loud_ns = None;
        self.last_t_ns = None;
        self.hp.reset();
    }

    /// The base has been within the band for the quiet time (or never left it).
    #[inline]
    pub fn quiet(&self, t_ns: u64) -> bool {
        self.last_loud_ns
            .is_none_or(|l| t_ns.saturating_sub(l) >= self.quiet_after_ns)
    }

    /// How long the base has been moving, s (0 when quiet).
    #[inline]
    pub fn loud_for_s(&self, t_ns: u64) -> f64 {
        if self.quiet(t_ns) {
            0.0
        } else {
            t_ns.saturating_sub(self.loud_since_ns) as f64 * 1e-9
        }
    }

    /// The forcing going on now ([`Current`]). None before a lobe began, or when the base
    /// has not crossed for one and a half of its last half period: the forcing stopped (a
    /// shock's lobes are over).
    #[inline]
    pub fn current(&self, t_ns: u64) -> Option<Current> {
        let since = t_ns.saturating_sub(self.last_cross_ns?);
        let amp = self.amplitude_mps2().max(self.lobe_peak);
        if self.n_halves == 0 {
            // No whole half period yet: the lobe under way has lasted `since` at least, so
            // the frequency is at most 1/(2 since).
            return (since > 0).then(|| Current {
                freq_hz: 0.5e9 / since as f64,
                at_most: true,
                amp_mps2: amp,
            });
        }
        let last = self.halves[(self.n_halves - 1) % HALVES];
        (last > 0 && (since as f64) < 1.5 * last as f64).then(|| Current {
            freq_hz: 0.5e9 / last as f64,
            at_most: false,
            amp_mps2: amp,
        })
    }

    /// Completed lobes (half cycles) since the base became loud.
    #[inline]
    pub fn lobes(&self) -> u32 {
        self.lobes
    }

    /// The larger of the last two completed lobes' peaks, m/s² (filtered).
    #[inline]
    pub fn amplitude_mps2(&self) -> f64 {
        self.last_peaks[0].max(self.last_peaks[1])
    }

    /// The last completed lobe's peak, m/s² (filtered).
    #[inline]
    pub fn last_lobe_peak(&self) -> f64 {
        self.last_peaks[0]
    }

    /// The forcing's frequency, Hz, when the last half periods agree (a sine dwell, a sweep,
    /// a ringing table) and the last crossing is recent; None for random or no forcing.
    #[inline]
    pub fn frequency_hz(&self, t_ns: u64) -> Option<f64> {
        if self.n_halves < HALVES || self.quiet(t_ns) {
            return None;
        }
        let (mut lo, mut hi, mut sum) = (u64::MAX, 0u64, 0u64);
        for &h in &self.halves {
            lo = lo.min(h);
            hi = hi.max(h);
            sum += h;
        }
        let mean = sum as f64 / HALVES as f64;
        let recent = self
            .last_cross_ns
            .is_some_and(|c| (t_ns.saturating_sub(c) as f64) < 1.5 * hi as f64);
        (mean > 0.0 && recent && ((hi - lo) as f64) < STEADY_SPREAD * mean).then(|| 0.5e9 / mean)
    }
}

/// The lobes of a shock's base acceleration of at least half its largest one: a shock pulse
/// has up to three (the versed sine's +, −, + of 3.2); a ringing table's fall below half
/// within three (ζ = 0.083: 0.77 per lobe); a sustained forcing keeps them coming, so past
/// [`SUSTAINED_LOBES`] the "pulse" is a vibration, not a shock.
#[derive(Debug, Clone, Copy, Default, serde::Serialize, serde::Deserialize)]
pub struct StrongLobes {
    seen: u32,
    max: f64,
    strong: u32,
}

/// Strong lobes after which the base is vibrating rather than delivering a shock.
pub const SUSTAINED_LOBES: u32 = 5;

impl StrongLobes {
    /// A decoded state's lobe counts are ones a pulse reaches (each strong lobe adds one).
    pub fn check(&self) -> Result<(), &'static str> {
        if !crate::snapshot::small_counts(&[self.seen, self.strong]) {
            return Err("a lobe count");
        }
        Ok(())
    }

    /// Counting starts now (a shock's onset).
    pub fn start(w: &BaseWatch) -> Self {
        Self {
            seen: w.lobes(),
            max: 0.0,
            strong: 0,
        }
    }

    /// Takes the lobes completed since the last call; the strong ones so far.
    #[inline]
    pub fn update(&mut self, w: &BaseWatch) -> u32 {
        if w.lobes() < self.seen {
            self.seen = w.lobes(); // the watch restarted
        }
        if w.lobes() > self.seen {
            self.seen = w.lobes();
            let peak = w.last_lobe_peak();
            self.max = self.max.max(peak);
            if peak >= 0.5 * self.max {
                self.strong += 1;
            }
        }
        self.strong
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rig_model::sensor::Rng;
    use std::f64::consts::TAU;

    const DT: f64 = 1e-4;

    fn watch() -> BaseWatch {
        BaseWatch::new(DT, 60.0, 0.03, 0.08)
    }

    #[test]
    fn the_noise_gain_is_kept_per_period_and_cutoff() {
        let fresh = |c: f64, dt: f64| {
            impulse_power(HighPass::new(DRIFT_CORNER_HZ, dt), LowPass::new(c, dt))
        };
        for (c, dt) in [(53.25, 1e-4), (60.0, 1e-4), (20.0, 2e-5), (53.25, 1e-4)] {
            assert_eq!(noise_gain(c, dt).to_bits(), fresh(c, dt).to_bits());
            assert_eq!(noise_gain(c, dt).to_bits(), fresh(c, dt).to_bits());
        }
    }

    fn run(w: &mut BaseWatch, from_s: f64, to_s: f64, seed: u64, mut a: impl FnMut(f64) -> f64) {
        let mut rng = Rng::new(seed);
        let (i0, i1) = ((from_s / DT) as u64, (to_s / DT) as u64);
        for i in i0..i1 {
            let t = i as f64 * DT;
            w.update((t * 1e9) as u64, a(t) + 0.03 * rng.gaussian());
        }
    }

    #[test]
    fn noise_alone_is_quiet_and_the_band_is_the_filtered_noise() {
        let mut w = watch();
        // The second-order Butterworth's noise bandwidth is π/(2√2) of its cutoff: 60 Hz of
        // a 5 kHz band, σ_f = 0.03·√(1.1107 · 60/5000) = 0.00346 m/s².
        let enbw = std::f64::consts::PI / (2.0 * std::f64::consts::SQRT_2);
        let expect = 5.0 * 0.03 * (enbw * 60.0 / 5000.0).sqrt();
        assert!(
            (w.band_mps2() / expect - 1.0).abs() < 0.05,
            "{}",
            w.band_mps2()
        );
        run(&mut w, 0.0, 20.0, 1, |_| 0.0);
        assert!(w.quiet(20_000_000_000));
        assert_eq!(w.frequency_hz(20_000_000_000), None);
    }

    #[test]
    fn a_small_sine_under_the_noise_is_found_with_its_frequency_and_amplitude() {
        for f in [5.0, 13.0, 17.75, 40.0] {
            let mut w = watch();
            // 0.05 m/s²: the raw channel's noise is 0.03 rms, peaks 0.1.
            run(&mut w, 0.0, 2.0, 2, |t| 0.05 * (TAU * f * t).sin());
            let t = 2_000_000_000;
            assert!(!w.quiet(t));
            let got = w.frequency_hz(t).expect("steady");
            assert!((got / f - 1.0).abs() < 0.02, "{f}: {got}");
            // The low-pass passes the band: within 0.75-1.05 of the amplitude up to 40 Hz.
            let a = w.amplitude_mps2();
            assert!(a > 0.75 * 0.05 && a < 1.05 * 0.05 + 0.01, "{f}: {a}");
            assert!(w.lobes() > 15);
        }
    }

    #[test]
    fn an_offset_that_drifts_after_the_auto_zero_does_not_keep_the_base_moving() {
        let mut w = watch();
        // 0.1 m/s² (10 mg, thirty bands) appears at 1 s and stays.
        run(&mut w, 0.0, 3.0, 11, |t| if t > 1.0 { 0.1 } else { 0.0 });
        assert!(w.quiet(3_000_000_000));
        // Time going back voids what was kept.
        run(&mut w, 0.0, 0.5, 12, |t| 0.6 * (TAU * 13.0 * t).sin());
        assert!(!w.quiet(500_000_000));
        assert!(w.loud_for_s(500_000_000) <= 0.5);
    }

    #[test]
    fn a_gap_in_the_samples_is_no_quiet_spell() {
        let mut w = watch();
        run(&mut w, 0.0, 1.0, 9, |t| 0.6 * (TAU * 13.0 * t).sin());
        let before = w.loud_for_s(1_000_000_000);
        // 150 ms without samples (a stall), then the same forcing.
        run(&mut w, 1.15, 1.2, 10, |t| 0.6 * (TAU * 13.0 * t).sin());
        let t = 1_200_000_000;
        assert!(!w.quiet(t));
        assert!(w.loud_for_s(t) > before, "{} {before}", w.loud_for_s(t));
        assert!((w.frequency_hz(t).expect("steady") / 13.0 - 1.0).abs() < 0.05);
    }

    #[test]
    fn random_vibration_has_no_frequency_and_a_sweep_has_its_own() {
        let mut w = watch();
        let mut rng = Rng::new(3);
        run(&mut w, 0.0, 3.0, 4, |_| 2.0 * rng.gaussian());
        assert!(!w.quiet(3_000_000_000));
        assert!(w.lobes() > 20);
        assert_eq!(w.frequency_hz(3_000_000_000), None);
        let mut w = watch();
        let (f1, f2, d) = (5.0f64, 40.0f64, 20.0);
        let l = (f2 / f1).ln();
        let phase = |t: f64| TAU * f1 * d * ((t * l / d).exp() - 1.0) / l;
        for (t_end, f_expect) in [(10.0, (f1 * f2).sqrt()), (15.0, f1 * (f2 / f1).powf(0.75))] {
            run(&mut w, t_end - 1.0, t_end, 5, |t| 0.6 * phase(t).sin());
            let got = w.frequency_hz((t_end * 1e9) as u64).expect("steady");
            assert!((got / f_expect - 1.0).abs() < 0.05, "{t_end}: {got}");
        }
    }

    #[test]
    fn a_shock_has_few_strong_lobes_and_a_sustained_forcing_many() {
        // A versed-sine displacement pulse's acceleration: +, −, + over τ = 25 ms.
        let strong = |w: &mut BaseWatch, to_s: f64, seed: u64, a: &dyn Fn(f64) -> f64| {
            let mut lobes = StrongLobes::start(w);
            let mut rng = Rng::new(seed);
            for i in 0..(to_s / DT) as u64 {
                let t = i as f64 * DT;
                w.update((t * 1e9) as u64, a(t) + 0.03 * rng.gaussian());
                lobes.update(w);
            }
            lobes.update(w)
        };
        let mut w = watch();
        let tau = 0.025;
        let n = strong(&mut w, 0.5, 6, &|t| {
            if t < tau {
                100.0 * (TAU * t / tau).cos()
            } else {
                0.0
            }
        });
        // Its three lobes (the filter's overshoot after the last makes it the third).
        assert!(n <= 3, "{n}");
        // The base is quiet again 80 ms after the pulse.
        assert!(w.quiet(500_000_000));
        // A ringing table (ζ = 0.083 at 20 Hz): its lobes fall below half within three.
        let mut w = watch();
        let n = strong(&mut w, 1.0, 7, &|t| {
            15.0 * (-0.083 * TAU * 20.0 * t).exp() * (TAU * 20.0 * t).sin()
        });
        assert!(n <= 3, "{n}");
        // A sine dwell's ramp: every lobe is stronger than the last.
        let mut w = watch();
        let n = strong(&mut w, 0.3, 8, &|t| 3.0 * t / 0.3 * (TAU * 13.0 * t).sin());
        assert!(n > SUSTAINED_LOBES, "{n}");
    }
}
