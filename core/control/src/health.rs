//! The accelerometer channels' health (docs/sensors.md): a clip ridden through up to a bound
//! derived from the rig, and frozen, dead and noisy channels found from the sample-to-sample
//! noise against the floor the auto-zero measured.
//!
//! **The noise measure.** Of a channel's samples `a_n`, the second difference
//! `Δ²a_n = a_n − 2a_{n−1} + a_{n−2}` of white noise σ has variance 6σ², so
//! `E|Δ²a| = √6·√(2/π)·σ ≈ 1.954 σ`. The rig's own motion hardly enters it: a vibration of
//! amplitude `A` at `f` adds `(2π f dt)² A`, 1.2·10⁻⁴ A at the rig's 18 Hz and 10 kHz (0.01 m/s²
//! for a 100 m/s² shock, a third of the noise floor at 0.003 g); only edges (a versed sine's
//! onset, a tap) add a few large values. So the mean `|Δ²a|` over a block reads the noise
//! whatever the rig does, and a channel that stopped following the motion shows it at once.
//!
//! - **Frozen**: a block's noise below [`FROZEN_RATIO`] of the floor. Over a block of `W`
//!   samples the estimate's relative spread is ≈ 0.75/√(W/1.6) (|Δ²a| of successive samples
//!   are correlated), 0.12 at the smallest block, 64 samples: the threshold lies six spreads
//!   below a healthy channel, once in ~10⁹ blocks. Back at [`BACK_RATIO`].
//! - **Dead**: a block of an exact constant (the noise spans several counts, so a healthy
//!   channel repeats its count 64 times in a row with a probability below 10⁻⁵⁰), or a clip
//!   past the ride-through bound.
//! - **Noisy**: in a block of [`NOISY_BLOCKS`] W, more than [`NOISY_SHARE`] of the `|Δ²a|`
//!   past four of their standard deviations at the floor (6·10⁻⁵ of them for a healthy
//!   channel; 18 % for noise three times the floor; a shock's edges are a few dozen samples,
//!   under 3 %). Back under [`CALM_SHARE`].
//!
//! A floor below two counts of the ADC cannot be judged (a quantised quiet channel reads a
//! constant): such a channel is never called frozen, dead or noisy.

use rig_model::sensor::Calibration;
use rig_protocol::SensorHealth;

/// `E|Δ²a| / σ` for white noise: √6 · √(2/π).
pub const ABS_D2_PER_SIGMA: f64 = 1.954_410_047_611_1;
/// A block's noise under this share of the floor: frozen.
pub const FROZEN_RATIO: f64 = 0.25;
/// A frozen channel's block at this share of the floor or more: back.
pub const BACK_RATIO: f64 = 0.5;
/// Noisy blocks are this many frozen-test blocks long.
pub const NOISY_BLOCKS: u32 = 16;
/// Share of `|Δ²a|` past [`NOISY_SIGMAS`] that makes a noisy block.
pub const NOISY_SHARE: f64 = 0.10;
/// Share under which a noisy channel is calm again.
pub const CALM_SHARE: f64 = 0.02;
/// A `|Δ²a|` past this many of its standard deviations (√6 σ) at the floor counts as noise
/// above the floor.
pub const NOISY_SIGMAS: f64 = 4.0;
/// The smallest block, samples: the frozen test's statistics (above).
pub const MIN_BLOCK: u32 = 64;
/// A reading within this share of the full scale of a rail (and at least two counts) is
/// clipped: a clipped reading sits on the rail to within half a count, a measured one
/// reaches it only by clipping.
pub const CLIP_MARGIN: f64 = 0.001;

/// The longest clip ridden through, s: a quarter of the coils-on period, the time the law
/// takes between two switches (a shorter clip costs it at most one decision), and no longer
/// than the prediction stays within the rattle space. A clip hides how far the acceleration
/// went past the rail; if it hides as much again as the full scale `a_fs` (a pulse peaking at
/// twice the range), the model's prediction misses `a_fs D²/2` of displacement after `D`,
/// which must stay within the rattle space `x_max`: `D ≤ √(2 x_max / a_fs)`.
pub fn clip_bound_s(period_on_s: f64, max_displacement_m: f64, full_scale_mps2: f64) -> f64 {
    (0.25 * period_on_s).min((2.0 * max_displacement_m / full_scale_mps2).sqrt())
}

/// The frozen test's block, samples: an eighth of the coils-on period (two blocks, the
/// longest a freeze goes unseen, are a quarter period: one decision of the law), at least
/// [`MIN_BLOCK`].
pub fn block_samples(period_on_s: f64, dt_s: f64) -> u32 {
    ((0.125 * period_on_s / dt_s) as u32).max(MIN_BLOCK)
}

/// A channel's health changed.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Change {
    pub from: SensorHealth,
    pub to: SensorHealth,
    /// The block's noise over the floor (frozen, dead, back) or the share of noisy
    /// differences (noisy, calm).
    pub value: f64,
}

/// A clip ended or passed its bound.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum Clip {
    /// Not clipped, and it was not before.
    None,
    /// Clipped, within the bound.
    Riding,
    /// Clipped past the bound (once per clip): `samples` in a row.
    PastBound { samples: u32 },
    /// A clipping episode ended: the channel stayed off its rails for a block. Its longest
    /// clip (within the bound, or past it) and its clipped samples in all (a noisy reading
    /// near the rail leaves it and comes back many times in one shock: one report).
    Ended { longest: u32, total: u32 },
}

/// One channel.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct ChannelWatch {
    lo: f64,
    hi: f64,
    margin: f64,
    clip_bound: u32,
    clip_run: u32,
    /// The clipping episode under way: its clipped samples, its longest clip, and the
    /// samples off the rails since its last clip.
    episode_total: u32,
    episode_longest: u32,
    off_rail: u32,
    block: u32,
    /// White-noise σ the auto-zero measured, m/s² (0: not judged).
    floor: f64,
    lsb: f64,
    /// The last two samples (for Δ²) and how many of them there are.
    prev: f64,
    prev_d: f64,
    history: u8,
    n: u32,
    sum_abs_d2: f64,
    min: f64,
    max: f64,
    noisy_n: u32,
    noisy_exceed: u32,
    state: SensorHealth,
    /// The last unclipped reading, and whether the clip under way came from the half of
    /// the range next to its rail (an over-range) rather than from anywhere (an overload).
    last_unclipped: f64,
    over_range: bool,
}

impl ChannelWatch {
    /// A decoded state's channel watch: its counts are ones a run reaches (each sample adds
    /// one; `clip_bound + 1` is compared with a run), the Δ² history at most 2 (the next
    /// sample adds one to it).
    pub fn check(&self) -> Result<(), &'static str> {
        let c = [
            self.clip_bound,
            self.clip_run,
            self.episode_total,
            self.episode_longest,
            self.off_rail,
            self.block,
            self.n,
            self.noisy_n,
            self.noisy_exceed,
        ];
        if !crate::snapshot::small_counts(&c) || self.history > 2 {
            return Err("a sensor check's count");
        }
        Ok(())
    }

    /// For the channel's calibration, the clip bound and the block, in samples.
    pub fn new(cal: &Calibration, clip_bound: u32, block: u32) -> Self {
        let mut w = Self {
            lo: 0.0,
            hi: 0.0,
            margin: 0.0,
            clip_bound,
            clip_run: 0,
            episode_total: 0,
            episode_longest: 0,
            off_rail: 0,
            block,
            floor: 0.0,
            lsb: 0.0,
            prev: 0.0,
            prev_d: 0.0,
            history: 0,
            n: 0,
            sum_abs_d2: 0.0,
            min: f64::INFINITY,
            max: f64::NEG_INFINITY,
            noisy_n: 0,
            noisy_exceed: 0,
            state: SensorHealth::Ok,
            last_unclipped: 0.0,
            over_range: false,
        };
        w.configure(cal, clip_bound, block);
        w
    }

    /// New calibration, bound or block; the state and the floor are kept.
    pub fn configure(&mut self, cal: &Calibration, clip_bound: u32, block: u32) {
        let (lo, hi) = cal.rails_mps2();
        self.lo = lo;
        self.hi = hi;
        self.lsb = cal.lsb_mps2();
        self.margin = (CLIP_MARGIN * cal.full_scale_mps2()).max(2.0 * self.lsb);
        self.clip_bound = clip_bound.max(1);
        if block != self.block {
            self.block = block;
            self.restart_blocks();
        }
    }

    /// The floor the auto-zero measured (white-noise σ, m/s²); judged only above two counts.
    pub fn set_floor(&mut self, sigma: f64) {
        self.floor = if sigma >= 2.0 * self.lsb && sigma.is_finite() {
            sigma
        } else {
            0.0
        };
        self.restart_blocks();
    }

    /// Whether the channel is judged (its floor is known and above two counts).
    pub fn judged(&self) -> bool {
        self.floor > 0.0
    }

    pub fn floor(&self) -> f64 {
        self.floor
    }

    /// The source started again: the history and the verdicts go, the floor stays until the
    /// auto-zero measures it again.
    pub fn reset(&mut self) {
        self.clip_run = 0;
        self.episode_total = 0;
        self.episode_longest = 0;
        self.off_rail = 0;
        self.state = SensorHealth::Ok;
        self.restart_blocks();
    }

    fn restart_blocks(&mut self) {
        self.history = 0;
        self.n = 0;
        self.sum_abs_d2 = 0.0;
        self.min = f64::INFINITY;
        self.max = f64::NEG_INFINITY;
        self.noisy_n = 0;
        self.noisy_exceed = 0;
    }

    /// Whether a reading (as the source gives it, before the offsets are removed) is on a
    /// rail.
    #[inline]
    pub fn on_rail(&self, v: f64) -> bool {
        v >= self.hi - self.margin || v <= self.lo + self.margin
    }

    /// One sample's clip accounting: `clipped` when the reading `v` is on a rail or flagged.
    #[inline]
    pub fn clip(&mut self, clipped: bool, v: f64) -> Clip {
        if !clipped {
            self.last_unclipped = v;
            self.clip_run = 0;
            if self.episode_total == 0 {
                return Clip::None;
            }
            self.off_rail += 1;
            if self.off_rail < self.block {
                return Clip::None;
            }
            let ended = Clip::Ended {
                longest: self.episode_longest,
                total: self.episode_total,
            };
            self.episode_total = 0;
            self.episode_longest = 0;
            self.off_rail = 0;
            return ended;
        }
        // The samples' continuity is broken: Δ² starts again after the clip.
        self.history = 0;
        self.off_rail = 0;
        if self.clip_run == 0 {
            let rail = if v >= 0.0 { self.hi } else { self.lo };
            self.over_range =
                self.last_unclipped * rail > 0.0 && self.last_unclipped.abs() >= 0.5 * rail.abs();
        }
        self.clip_run = self.clip_run.saturating_add(1);
        self.episode_total = self.episode_total.saturating_add(1);
        self.episode_longest = self.episode_longest.max(self.clip_run);
        if self.clip_run == self.clip_bound + 1 {
            Clip::PastBound {
                samples: self.clip_run,
            }
        } else {
            Clip::Riding
        }
    }

    /// What to take for a clipped reading `v`: the rail when the channel came to it from
    /// the half of the range next to it (an over-range: the true value lies beyond, and the
    /// rail is the nearest value the reading allows), else the last reading before the clip
    /// (a conditioner overload jumps to a rail from anywhere, and its rail says nothing of
    /// the motion; so does a pulse that starts above the range, whose clip the mass channel
    /// then carries).
    #[inline]
    pub fn clipped_value(&self, v: f64) -> f64 {
        if self.over_range {
            v
        } else {
            self.last_unclipped
        }
    }

    pub fn clip_bound(&self) -> u32 {
        self.clip_bound
    }

    /// The frozen test's block at the sample period `dt_s`, s.
    pub fn block_s(&self, dt_s: f64) -> f64 {
        self.block as f64 * dt_s
    }

    /// A sample that says nothing of the channel (NaN, implausible, lost): Δ² starts again.
    pub fn gap(&mut self) {
        self.history = 0;
    }

    /// One valid, unclipped reading: the noise blocks, and a verdict at a block's end.
    #[inline]
    pub fn feed(&mut self, v: f64) -> Option<Change> {
        if self.floor == 0.0 {
            return None;
        }
        let d = v - self.prev;
        let h = self.history;
        self.prev = v;
        self.history = (h + 1).min(2);
        if h == 0 {
            return None;
        }
        if h == 1 {
            self.prev_d = d;
            return None;
        }
        let d2 = (d - self.prev_d).abs();
        self.prev_d = d;
        self.n += 1;
        self.sum_abs_d2 += d2;
        self.min = self.min.min(v);
        self.max = self.max.max(v);
        self.noisy_n += 1;
        if d2 > NOISY_SIGMAS * 6f64.sqrt() * self.floor {
            self.noisy_exceed += 1;
        }
        let mut change = None;
        if self.n >= self.block {
            change = self.judge_block();
        }
        if self.noisy_n >= NOISY_BLOCKS * self.block {
            change = change.or(self.judge_noise());
        }
        change
    }

    fn judge_block(&mut self) -> Option<Change> {
        let ratio = self.sum_abs_d2 / (self.n as f64 * ABS_D2_PER_SIGMA) / self.floor;
        let constant = self.max == self.min;
        self.n = 0;
        self.sum_abs_d2 = 0.0;
        self.min = f64::INFINITY;
        self.max = f64::NEG_INFINITY;
        let to = match self.state {
            _ if constant => SensorHealth::Dead,
            SensorHealth::Frozen | SensorHealth::Dead if ratio < BACK_RATIO => SensorHealth::Frozen,
            SensorHealth::Frozen | SensorHealth::Dead => SensorHealth::Ok,
            _ if ratio < FROZEN_RATIO => SensorHealth::Frozen,
            s => s,
        };
        self.change(to, ratio)
    }

    fn judge_noise(&mut self) -> Option<Change> {
        let share = self.noisy_exceed as f64 / self.noisy_n as f64;
        self.noisy_n = 0;
        self.noisy_exceed = 0;
        let to = match self.state {
            SensorHealth::Ok if share > NOISY_SHARE => SensorHealth::Noisy,
            SensorHealth::Noisy if share < CALM_SHARE => SensorHealth::Ok,
            s => s,
        };
        self.change(to, share)
    }

    fn change(&mut self, to: SensorHealth, value: f64) -> Option<Change> {
        let from = core::mem::replace(&mut self.state, to);
        (from != to).then_some(Change { from, to, value })
    }

    /// The verdict (a clipping episode under way shows as clipped, a clip past its bound
    /// as dead).
    pub fn health(&self) -> SensorHealth {
        if self.clip_run > self.clip_bound {
            SensorHealth::Dead
        } else if self.episode_total > 0 {
            SensorHealth::Clipped
        } else {
            self.state
        }
    }

    /// Frozen or dead: the channel no longer says what the rig does.
    pub fn blind(&self) -> bool {
        matches!(self.state, SensorHealth::Frozen | SensorHealth::Dead)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rig_model::sensor::{Accelerometer, G, SensorParams};

    const DT: f64 = 1e-4;
    /// nylon 12 V, coils on.
    const T_ON: f64 = 1.0 / 17.75;

    fn watch(sensor: &SensorParams) -> ChannelWatch {
        let mut w = ChannelWatch::new(&sensor.calibration, 100, block_samples(T_ON, DT));
        w.set_floor(sensor.noise_mps2_rms);
        w
    }

    fn sensor(noise_g: f64) -> SensorParams {
        SensorParams {
            noise_mps2_rms: noise_g * G,
            ..SensorParams::mass_default()
        }
    }

    /// Feeds `f(t)` through a simulated channel for `secs`; returns the changes with their
    /// times.
    fn run(
        w: &mut ChannelWatch,
        acc: &mut Accelerometer,
        from_s: f64,
        secs: f64,
        f: impl Fn(f64) -> f64,
    ) -> Vec<(f64, Change)> {
        let mut got = Vec::new();
        let n0 = (from_s / DT) as u64;
        for i in n0..n0 + (secs / DT) as u64 {
            let t = i as f64 * DT;
            let r = acc.measure(f(t));
            if let Some(c) = w.feed(r.accel_mps2) {
                got.push((t, c));
            }
        }
        got
    }

    #[test]
    fn the_bounds_follow_the_rig() {
        // Default full scale 104.8 m/s², rattle space 5 mm: √(0.01/104.8) = 9.8 ms, under
        // the quarter period 14.1 ms.
        let fs = SensorParams::mass_default().calibration.full_scale_mps2();
        assert!((clip_bound_s(T_ON, 5e-3, fs) - (0.01 / fs).sqrt()).abs() < 1e-12);
        assert!((clip_bound_s(T_ON, 5e-3, fs) - 9.77e-3).abs() < 0.05e-3);
        // 3 g: the quarter period bounds it.
        assert_eq!(clip_bound_s(T_ON, 5e-3, 3.0 * G), 0.25 * T_ON);
        assert_eq!(block_samples(T_ON, DT), 70);
        assert_eq!(block_samples(T_ON, 1e-3), MIN_BLOCK);
    }

    /// At every noise of the envelope, a healthy channel through shocks, taps, vibration and
    /// broadband base motion is never called anything; frozen, it is seen within two blocks;
    /// back, within two more.
    #[test]
    fn frozen_is_seen_within_two_blocks_and_nothing_else_is_frozen() {
        let block_s = block_samples(T_ON, DT) as f64 * DT;
        for noise_g in [0.002, 0.003, 0.01, 0.03] {
            let s = sensor(noise_g);
            let mut w = watch(&s);
            let mut acc = Accelerometer::new(s, 11);
            let motion = |t: f64| {
                // A 60 m/s² versed-sine shock's acceleration at 0.2 s (its edges included),
                // a 1 ms tap of 80 m/s² at 0.6 s and an 18 Hz ring-down.
                let tau = 0.025;
                let shock = if (0.2..0.2 + tau).contains(&t) {
                    60.0 * (std::f64::consts::TAU * (t - 0.2) / tau).cos()
                } else {
                    0.0
                };
                let tap = if (0.6..0.601).contains(&t) {
                    80.0 * (std::f64::consts::PI * (t - 0.6) / 0.001).sin()
                } else {
                    0.0
                };
                let ring = 20.0 * (-3.0 * t).exp() * (std::f64::consts::TAU * 17.75 * t).sin();
                shock + tap + ring
            };
            let healthy = run(&mut w, &mut acc, 0.0, 2.0, motion);
            assert!(healthy.is_empty(), "{noise_g} g: {healthy:?}");
            let last = acc.measure(0.0);
            acc.set_frozen(true, last);
            let frozen = run(&mut w, &mut acc, 2.0, 0.3, motion);
            let (t, c) = frozen.first().copied().expect("frozen seen");
            assert!(
                matches!(c.to, SensorHealth::Frozen | SensorHealth::Dead),
                "{c:?}"
            );
            assert!(
                t - 2.0 <= 2.0 * block_s + DT,
                "{noise_g} g: seen after {} s",
                t - 2.0
            );
            assert!(w.blind());
            acc.set_frozen(false, last);
            let back = run(&mut w, &mut acc, 2.3, 0.3, motion);
            let (t, c) = back.last().copied().expect("back");
            assert_eq!(c.to, SensorHealth::Ok, "{back:?}");
            assert!(t - 2.3 <= 2.0 * block_s + DT, "back after {} s", t - 2.3);
        }
    }

    #[test]
    fn broadband_base_motion_is_no_noise() {
        // Random base vibration, white to 200 Hz at 5 m/s² rms (plant-sim's random pulse
        // is broadband to 200 Hz): second differences of 200 Hz are (2π·200·dt)² = 1.6 % of
        // it, far under the noisy threshold at the lowest floor of the envelope.
        let s = sensor(0.002);
        let mut w = watch(&s);
        let mut acc = Accelerometer::new(s, 3);
        let parts: Vec<(f64, f64)> = (1..=40).map(|k| (5.0 * k as f64, k as f64)).collect();
        let got = run(&mut w, &mut acc, 0.0, 3.0, |t| {
            parts
                .iter()
                .map(|&(f, ph)| (std::f64::consts::TAU * f * t + ph).sin())
                .sum::<f64>()
                * 5.0
                / (20f64).sqrt()
        });
        assert!(got.is_empty(), "{got:?}");
    }

    #[test]
    fn noise_far_above_the_floor_is_noisy_and_calms_again() {
        for noise_g in [0.002, 0.01, 0.03] {
            for factor in [3.0, 10.0] {
                let s = sensor(noise_g);
                let mut w = watch(&s);
                let mut acc = Accelerometer::new(s, 9);
                assert!(run(&mut w, &mut acc, 0.0, 0.5, |_| 0.0).is_empty());
                acc.set_noise_factor(factor);
                let got = run(&mut w, &mut acc, 0.5, 0.5, |_| 0.0);
                let noisy = NOISY_BLOCKS as f64 * block_samples(T_ON, DT) as f64 * DT;
                let (t, c) = got.first().copied().expect("noisy seen");
                assert_eq!(c.to, SensorHealth::Noisy, "{noise_g} g ×{factor}");
                assert!(t - 0.5 <= 2.0 * noisy + DT, "after {} s", t - 0.5);
                assert!(!w.blind(), "a noisy channel still measures");
                acc.set_noise_factor(1.0);
                let got = run(&mut w, &mut acc, 1.0, 0.5, |_| 0.0);
                assert_eq!(
                    got.last().map(|c| c.1.to),
                    Some(SensorHealth::Ok),
                    "{got:?}"
                );
            }
        }
        // Twice the floor is within what a channel may do: no alarm.
        let s = sensor(0.003);
        let mut w = watch(&s);
        let mut acc = Accelerometer::new(s, 9);
        acc.set_noise_factor(1.5);
        assert!(run(&mut w, &mut acc, 0.0, 1.0, |_| 0.0).is_empty());
    }

    #[test]
    fn an_exact_constant_is_dead_and_a_quantised_quiet_channel_is_not_judged() {
        let s = sensor(0.003);
        let mut w = watch(&s);
        let mut acc = Accelerometer::new(s, 1);
        run(&mut w, &mut acc, 0.0, 0.2, |_| 0.0);
        let r = acc.measure(0.0);
        acc.set_stuck(true, r);
        let got = run(&mut w, &mut acc, 0.2, 0.1, |_| 0.0);
        assert_eq!(got.first().map(|c| c.1.to), Some(SensorHealth::Dead));
        // A floor under two counts: a constant at rest is what it reads.
        let quiet = sensor(0.0002);
        let mut w = watch(&quiet);
        assert!(!w.judged());
        let mut acc = Accelerometer::new(quiet, 1);
        assert!(run(&mut w, &mut acc, 0.0, 1.0, |_| 0.0).is_empty());
    }

    #[test]
    fn a_clip_is_ridden_through_up_to_its_bound() {
        let s = SensorParams {
            calibration: Calibration {
                full_scale_g: Some(3.0),
                ..Calibration::base_default()
            },
            ..SensorParams::base_default()
        };
        let mut w = ChannelWatch::new(&s.calibration, 50, 70);
        let off = |w: &mut ChannelWatch, n: u32| {
            (0..n)
                .map(|_| w.clip(false, 1.0))
                .filter(|c| *c != Clip::None)
                .collect::<Vec<_>>()
        };
        let mut acc = Accelerometer::new(s, 2);
        let r = acc.measure(40.0);
        assert!(r.saturated && w.on_rail(r.accel_mps2), "{r:?}");
        assert!(!w.on_rail(acc.measure(28.0).accel_mps2));
        assert!(w.on_rail(acc.measure(-40.0).accel_mps2));
        let rail = r.accel_mps2;
        w.clip(false, 0.9 * rail);
        for _ in 0..50 {
            assert_eq!(w.clip(true, rail), Clip::Riding);
        }
        assert_eq!(w.clipped_value(rail), rail, "an over-range: the rail");
        assert_eq!(w.health(), SensorHealth::Clipped);
        // Off the rail for less than a block, and on it again: the same episode.
        assert_eq!(off(&mut w, 69), vec![]);
        for _ in 0..10 {
            assert_eq!(w.clip(true, -rail), Clip::Riding);
        }
        assert_eq!(w.clipped_value(-rail), 1.0, "an overload: the last reading");
        assert_eq!(w.health(), SensorHealth::Clipped);
        assert_eq!(
            off(&mut w, 70),
            vec![Clip::Ended {
                longest: 50,
                total: 60
            }]
        );
        assert_eq!(w.health(), SensorHealth::Ok);
        for _ in 0..50 {
            w.clip(true, rail);
        }
        assert_eq!(w.clip(true, rail), Clip::PastBound { samples: 51 });
        assert_eq!(w.clip(true, rail), Clip::Riding, "once per clip");
        assert_eq!(w.health(), SensorHealth::Dead);
        assert_eq!(
            off(&mut w, 70),
            vec![Clip::Ended {
                longest: 52,
                total: 52
            }]
        );
        assert_eq!(w.health(), SensorHealth::Ok);
    }
}
