//! The thesis's shock circuit as a detector (6.3.1, App. F): a negative peak detector and two
//! D-type flip-flops on the base accelerometer's signal. The effective shock pulse, its
//! residual ringing left aside, lies between the first two minima of the base acceleration
//! (fig. F3, points A and B): the circuit "detects a rise in the signal after the first
//! minimum and turns off the voltage supply", and "detects when the signal rises again at
//! the second minimum and recovers the power supply".
//!
//! Which way is down: the thesis's recorded pulses (figs 6.5, F3) are negative at the two
//! drive pulses, "the effective pulse duration is the interval between the two first peaks"
//! (6.2), and the circuit switches between the first two minima: so its minima are the two
//! peaks of the drive, its accelerometer wired so that the pulse's first excursion reads
//! negative. The detector orients the signal the same way, by the sign of its first sample
//! (the one past the onset threshold). For a versed-sine displacement the first minimum is
//! then the onset itself and the second the pulse's end: off exactly during the pulse, the
//! ideal law of 3.3.
//!
//! As code: a minimum is confirmed when the signal has risen `hysteresis` above the lowest
//! value since the search began (the analogue detector's droop and its input noise play that
//! part; with 0 it is the first sample that is higher). A is the first minimum below
//! `−hysteresis` (a negative peak: the small dips near the positive peak of the pulse's start
//! are not one). B is the first minimum after a positive lobe above `lobe_level` (the
//! circuit's input level, the onset threshold): a dip of A's own noise before the signal has
//! swung back up is not the second minimum. B needs no sign: behind a drive that cancels the
//! shaker's ringing the second minimum is where the signal stops falling, near zero.
//!
//! Pure and allocation-free; one call per sample.

/// Where the search is.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Phase {
    /// Looking for A (a negative peak).
    #[default]
    First,
    /// A found; waiting for the positive lobe between A and B to peak.
    Lobe,
    /// Looking for B.
    Second,
    /// A and B found.
    Done,
}

/// What a sample told.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Found {
    /// The first minimum (A): the coils go off.
    First,
    /// The second minimum (B): the coils go back on.
    Second,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MinimaDetector {
    hysteresis: f64,
    lobe_level: f64,
    phase: Phase,
    /// The lowest (looking for a minimum) or highest (in the lobe) value since the phase
    /// began.
    extreme: f64,
    started: bool,
    /// −1 when the first sample was positive (the signal is turned over), else 1.
    orientation: f64,
}

impl MinimaDetector {
    /// `hysteresis`: the rise that confirms a minimum, m/s² (≥ 0); `lobe_level`: the height
    /// the lobe between the minima must reach, m/s².
    pub fn new(hysteresis: f64, lobe_level: f64) -> Self {
        Self {
            hysteresis: hysteresis.max(0.0),
            lobe_level,
            ..Self::default()
        }
    }

    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// One sample of the base acceleration, m/s² (the first one sets which way is down).
    pub fn update(&mut self, x: f64) -> Option<Found> {
        if !x.is_finite() {
            return None;
        }
        if !self.started {
            self.started = true;
            self.orientation = if x > 0.0 { -1.0 } else { 1.0 };
            self.extreme = self.orientation * x;
            return None;
        }
        let x = self.orientation * x;
        let h = self.hysteresis;
        match self.phase {
            Phase::First | Phase::Second => {
                if x < self.extreme {
                    self.extreme = x;
                    return None;
                }
                if x <= self.extreme + h {
                    return None;
                }
                if self.phase == Phase::First {
                    if self.extreme >= -h {
                        // A dip above the band: no negative peak yet.
                        self.extreme = x;
                        return None;
                    }
                    self.phase = Phase::Lobe;
                    self.extreme = x;
                    Some(Found::First)
                } else {
                    self.phase = Phase::Done;
                    Some(Found::Second)
                }
            }
            Phase::Lobe => {
                if x > self.extreme {
                    self.extreme = x;
                } else if x < self.extreme - h {
                    if self.extreme > self.lobe_level {
                        self.phase = Phase::Second;
                    }
                    self.extreme = x;
                }
                None
            }
            Phase::Done => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    /// Runs `signal` at `dt`, returning the sample indices of A and B.
    fn instants(d: &mut MinimaDetector, n: usize, signal: impl Fn(usize) -> f64) -> Vec<usize> {
        (0..n)
            .filter_map(|i| d.update(signal(i)).map(|_| i))
            .collect()
    }

    #[test]
    fn the_switches_are_one_sample_after_the_two_minima() {
        // A decaying cosine that starts on its negative peak (a shaker's table at its first
        // drive pulse, as the circuit sees it): minima at 0 and near one period. Each switch
        // comes at the first sample above the lowest one, which is within half a sample of
        // the minimum.
        let (dt, f, z) = (1e-4, 20.0, 0.08);
        let w = 2.0 * PI * f;
        let wd = w * (1.0f64 - z * z).sqrt();
        let x = |i: usize| {
            let t = i as f64 * dt;
            -15.0 * (-z * w * t).exp() * (wd * t).cos()
        };
        // d/dt (−e^{−ζωt} cos ω_d t) = 0 where tan(ω_d t) = −ζω/ω_d: past t = 0 (where the
        // derivative ζω > 0: the lowest point), the next minimum is (2π + atan(−ζω/ω_d))/ω_d.
        let minima = [0.0, (2.0 * PI + (-z * w / wd).atan()) / wd];
        for flip in [1.0, -1.0] {
            let mut d = MinimaDetector::new(0.0, 2.0);
            // Turned over, the detector turns it back by its first sample.
            let at = instants(&mut d, 2000, |i| flip * x(i));
            assert_eq!(at.len(), 2, "{at:?}");
            for (i, t_min) in at.iter().zip(minima) {
                let lowest = ((i - 1) as f64) * dt;
                assert!((lowest - t_min).abs() <= 0.5 * dt, "{lowest} vs {t_min}");
                assert!(i - 1 == 0 || x(i - 1) < x(i - 2), "{i}");
                assert!(x(i - 1) < x(*i), "{i}");
            }
            assert_eq!(d.phase(), Phase::Done);
        }
    }

    #[test]
    fn a_versed_sine_is_switched_exactly_over_its_pulse() {
        // ξ̈ = (a ω²/2) cos ωt on [0, τ), then 0: the first minimum (turned over) is the
        // onset, the second the pulse's end.
        let (dt, tau) = (1e-4, 0.025);
        let w = 2.0 * PI / tau;
        let x = |i: usize| {
            let t = i as f64 * dt;
            if t < tau { 20.0 * (w * t).cos() } else { 0.0 }
        };
        let mut d = MinimaDetector::new(0.0, 2.0);
        let at = instants(&mut d, 1000, x);
        assert_eq!(at, vec![1, (tau / dt).round() as usize]);
    }

    #[test]
    fn noise_makes_no_minimum_and_a_hysteresis_holds_it_off() {
        // Noise of 0.03 σ about a level past the onset: never a rise of 0.3 (10 σ).
        let mut rng = rig_model::sensor::Rng::new(3);
        let mut d = MinimaDetector::new(0.3, 2.0);
        for _ in 0..10_000 {
            assert_eq!(d.update(-5.0 + 0.03 * rng.gaussian()), None);
        }
        // A real minimum through the noise: −3 − 10 sin ωt at 5 Hz is lowest at 0.05 s, and
        // a rise of 0.3 after it takes √(0.06)/ω = 7.8 ms.
        let mut d = MinimaDetector::new(0.3, 2.0);
        let mut first = None;
        for i in 0..3000 {
            let t = i as f64 * 1e-4;
            let x = -3.0 - 10.0 * (2.0 * PI * 5.0 * t).sin() + 0.03 * rng.gaussian();
            if d.update(x) == Some(Found::First) {
                first = Some(t);
                break;
            }
        }
        let t = first.expect("A");
        assert!((0.05 + 0.006..0.05 + 0.0095).contains(&t), "{t}");
        assert_eq!(d.phase(), Phase::Lobe);
    }

    #[test]
    fn the_second_minimum_waits_for_the_lobe_between() {
        // After A, a wiggle that never reaches the lobe level is not B.
        let mut d = MinimaDetector::new(0.0, 2.0);
        let seq = [
            -2.0, -4.0, -3.0, -3.5, 1.0, 0.5, 1.5, 3.0, 2.0, 0.0, -1.0, -0.5,
        ];
        let found: Vec<_> = seq.iter().filter_map(|&x| d.update(x)).collect();
        // A at -3.0 (after -4.0); the dip to -3.5 comes before the lobe; the lobe peaks at
        // 3.0 > 2.0; B at -0.5 (after -1.0).
        assert_eq!(found, vec![Found::First, Found::Second]);
        let mut d = MinimaDetector::new(0.0, 2.0);
        let idx: Vec<_> = seq
            .iter()
            .enumerate()
            .filter_map(|(i, &x)| d.update(x).map(|_| i))
            .collect();
        assert_eq!(idx, vec![2, 11]);
        assert_eq!(d.update(f64::NAN), None);
    }
}
