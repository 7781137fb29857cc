//! The residual on-off law (4.3 / 6.3) on estimates, with hysteresis and a minimum dwell
//! time, and the live decay estimate.

use rig_model::ResidualForm;
use rig_model::laws::residual_switching_function;
use rig_model::theory::equivalent_damping_4_13;

/// The on-off law with hysteresis and a minimum dwell time.
///
/// The switching function is normalised by its amplitude scale (`A²ω` for `v·v̇`, `A²ω³` for
/// `ẍ·ẋ`, `A` the vibration amplitude), so one hysteresis works at every amplitude: a band
/// `h` delays a switch by about `h/(2π)` of a period, and keeps noise at the crossings from
/// chattering the coils.
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
pub struct ResidualLaw {
    pub form: ResidualForm,
    pub hysteresis: f64,
    pub min_dwell_ns: u64,
    /// Noise band of the amplitude estimate, m: at amplitude `A` the hysteresis is at least
    /// `noise_band / A` (the estimate's relative noise, scaled by the configured factor).
    pub noise_band_m: f64,
    on: bool,
    last_switch_ns: Option<u64>,
}

impl ResidualLaw {
    pub fn new(form: ResidualForm, hysteresis: f64, min_dwell_s: f64) -> Self {
        Self {
            form,
            hysteresis,
            min_dwell_ns: (min_dwell_s * 1e9) as u64,
            noise_band_m: 0.0,
            on: true,
            last_switch_ns: None,
        }
    }

    /// Starts the stage with the law's own decision for the current state (6.6: at the end
    /// of the shock the law usually asks for the low stiffness at once).
    pub fn start(&mut self, t_ns: u64, disp: f64, vel: f64, accel: f64) {
        self.on = rig_model::laws::residual_law(self.form, disp, vel, accel);
        self.last_switch_ns = Some(t_ns);
    }

    pub fn is_on(&self) -> bool {
        self.on
    }

    /// The decision at `t_ns` for the state (`disp`, `vel`, `accel`), amplitude `amp` and
    /// angular frequency `omega`.
    #[inline]
    pub fn decide(
        &mut self,
        t_ns: u64,
        disp: f64,
        vel: f64,
        accel: f64,
        amp: f64,
        omega: f64,
    ) -> bool {
        let s = residual_switching_function(self.form, disp, vel, accel);
        let scale = match self.form {
            ResidualForm::AccelVel => amp * amp * omega * omega * omega,
            _ => amp * amp * omega,
        };
        let sn = if scale > 0.0 { s / scale } else { s };
        let h = if amp > 0.0 {
            self.hysteresis.max(self.noise_band_m / amp)
        } else {
            self.hysteresis
        };
        let want = if self.on { sn >= -h } else { sn > h };
        if want != self.on {
            let dwell_ok = self
                .last_switch_ns
                .is_none_or(|t| t_ns.saturating_sub(t) >= self.min_dwell_ns);
            if dwell_ok {
                self.on = want;
                self.last_switch_ns = Some(t_ns);
            }
        }
        self.on
    }
}

/// Live decay estimate from successive positive peaks of the displacement.
#[derive(Debug, Clone, Copy, Default, serde::Serialize, serde::Deserialize)]
pub struct LiveDecay {
    prev_vel: f64,
    last_peak: Option<(u64, f64)>,
    pub ratio: f64,
    pub period_s: f64,
    pub zeta_eq: f64,
    pub peaks: u32,
}

impl LiveDecay {
    /// A decoded state's peak count is one a run reaches (each peak adds one).
    pub fn check(&self) -> Result<(), &'static str> {
        if !crate::snapshot::small_counts(&[self.peaks]) {
            return Err("the peak count");
        }
        Ok(())
    }

    /// The vibration's period: the one measured, else `mean_period_s` (the rig's `T_m`), ns.
    #[inline]
    pub fn period_ns_or(&self, mean_period_s: f64) -> u64 {
        let t = if self.period_s > 0.0 {
            self.period_s
        } else {
            mean_period_s
        };
        (t * 1e9) as u64
    }

    pub fn reset(&mut self) {
        *self = Self::default();
    }

    /// Feeds one estimate; `min_amp` rejects noise peaks, `min_gap_ns` rejects peaks closer
    /// than half a period.
    #[inline]
    pub fn update(&mut self, t_ns: u64, disp: f64, vel: f64, min_amp: f64, min_gap_ns: u64) {
        if self.prev_vel > 0.0 && vel <= 0.0 && disp > min_amp {
            match self.last_peak {
                Some((t0, p0)) if t_ns.saturating_sub(t0) >= min_gap_ns => {
                    self.ratio = disp / p0;
                    self.period_s = t_ns.saturating_sub(t0) as f64 * 1e-9;
                    self.zeta_eq = if self.ratio > 0.0 && self.ratio < 1.0 {
                        equivalent_damping_4_13(-self.ratio.ln())
                    } else {
                        0.0
                    };
                    self.peaks += 1;
                    self.last_peak = Some((t_ns, disp));
                }
                Some(_) => {}
                None => {
                    self.last_peak = Some((t_ns, disp));
                    self.peaks = 1;
                }
            }
        }
        self.prev_vel = vel;
    }
}

#[cfg(test)]
mod tests {

    #[test]
    fn a_peak_stamped_before_the_last_one_gives_no_period_instead_of_overflowing() {
        let mut d = LiveDecay::default();
        // Two positive peaks (velocity through zero downwards), the second one earlier.
        for (t, disp, vel) in [
            (1_000, 1e-3, 1.0),
            (2_000, 1e-3, -1.0),
            (3_000, 1e-3, 1.0),
            (500, 5e-4, -1.0),
        ] {
            d.update(t, disp, vel, 1e-4, 0);
        }
        assert_eq!(d.period_s, 0.0);
        assert!((d.ratio - 0.5).abs() < 1e-12);
    }
    use super::*;

    #[test]
    fn hysteresis_and_dwell() {
        let mut law = ResidualLaw::new(ResidualForm::DispVel, 0.05, 0.001);
        let (a, w) = (1.0, 1.0);
        assert!(law.decide(0, 1.0, 0.01, 0.0, a, w)); // v·v̇ = 0.01 > -h: stays on
        assert!(law.decide(2_000_000, 1.0, -0.01, 0.0, a, w)); // inside the band
        assert!(!law.decide(3_000_000, 1.0, -0.1, 0.0, a, w)); // past the band: off
        // Back on only beyond +h, and not before the dwell time.
        assert!(!law.decide(3_500_000, 1.0, 0.1, 0.0, a, w));
        assert!(law.decide(4_100_000, 1.0, 0.1, 0.0, a, w));
    }

    #[test]
    fn noise_band_widens_the_hysteresis_at_small_amplitudes_only() {
        let mut law = ResidualLaw::new(ResidualForm::DispVel, 0.02, 0.0);
        law.noise_band_m = 1e-6;
        // A = 100 µm: band 1e-6/1e-4 = 0.01 < 0.02, the configured hysteresis rules.
        assert!(!law.decide(0, 1e-4, -0.03e-4, 0.0, 1e-4, 1.0));
        // A = 10 µm: band 0.1; −0.05 of the scale stays inside it (no switch on noise).
        let mut law = ResidualLaw::new(ResidualForm::DispVel, 0.02, 0.0);
        law.noise_band_m = 1e-6;
        assert!(law.decide(0, 1e-5, -0.05e-5, 0.0, 1e-5, 1.0));
        assert!(!law.decide(1, 1e-5, -0.2e-5, 0.0, 1e-5, 1.0));
    }

    #[test]
    fn live_decay_from_peaks() {
        let mut d = LiveDecay::default();
        let w = 2.0 * std::f64::consts::PI * 10.0;
        let zeta: f64 = 0.05;
        let dt = 1e-4;
        for i in 0..10_000 {
            let t = i as f64 * dt;
            let env = (-zeta * w * t).exp();
            let wd = w * (1.0 - zeta * zeta).sqrt();
            let x = env * (wd * t).sin();
            let v = env * (wd * (wd * t).cos() - zeta * w * (wd * t).sin());
            d.update((t * 1e9) as u64, x, v, 1e-3, 50_000_000);
        }
        assert!(d.peaks > 5);
        assert!((d.zeta_eq - zeta).abs() < 2e-3, "{}", d.zeta_eq);
        assert!((d.period_s - 0.1).abs() < 1e-3);
    }
}
