//! The residual law as the controller applies it (docs/architecture.md, *The pipeline*):
//! the on-off law with hysteresis and a minimum dwell ([`ResidualLaw`], 4.3 / 6.3),
//! evaluated on the state one actuation delay ahead when
//! `delay.compensation = "predictive"` (App. D: switching late returns energy), or with the
//! observer's model acceleration for the `ẍ·ẋ` form.

use rig_model::{ResidualForm, RigParams};

use crate::config::{Compensation, Config, EstimatorKind};
use crate::delay::Delay;
#[cfg(test)]
use crate::estimator::Springs;
use crate::estimator::{Estimate, Motion};
use crate::residual::ResidualLaw;

/// The mass's acceleration the rig model gives for the state `(z, ż)` with the coils
/// `on`: the spring and damper force, `−(k z + c ż)/m`.
#[inline]
fn model_accel(rig: &RigParams, on: bool, z: f64, zd: f64) -> f64 {
    let (k, c) = rig.k_c(on);
    -(k * z + c * zd) / rig.mass_kg
}

/// One decision of the law.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Decision {
    /// Coils on (high stiffness).
    pub on: bool,
    /// The law changed its mind at this sample.
    pub switched: bool,
    /// It decided on the predicted state.
    pub predicted: bool,
}

/// The residual law with its delay compensation.
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
pub struct Law {
    law: ResidualLaw,
    predictive: bool,
    /// `ẍ·ẋ` on the observer: the measured acceleration carries the full sensor noise,
    /// which makes the product chatter at small amplitudes; the model's does not.
    model_accel: bool,
}

impl Law {
    /// For the configuration, with the hysteresis widened to `noise_band_m` / A at amplitude A.
    pub fn new(cfg: &Config, noise_band_m: f64) -> Self {
        let r = &cfg.residual;
        let mut law = ResidualLaw::new(r.law, r.hysteresis, r.min_dwell_s);
        law.noise_band_m = noise_band_m;
        Self {
            law,
            predictive: cfg.delay.compensation == Compensation::Predictive,
            model_accel: r.law == ResidualForm::AccelVel
                && cfg.estimator.kind == EstimatorKind::Observer,
        }
    }

    /// The residual stage starts: the law's own decision for the state now.
    pub fn start(&mut self, t_ns: u64, est: &Estimate) {
        self.law.start(t_ns, est.z, est.zd, est.mass_accel);
    }

    pub fn is_on(&self) -> bool {
        self.law.is_on()
    }

    /// The decision at `t_ns`. In the residual stage the base is at rest, so the law's
    /// absolute state is the relative one, which the observer estimates without drift;
    /// with prediction, it is the state one delay ahead under the commands already issued.
    #[inline]
    pub fn decide(
        &mut self,
        t_ns: u64,
        est: &Estimate,
        acting: bool,
        motion: &Motion,
        delay: &Delay,
        rig: &RigParams,
    ) -> Decision {
        let (mut z, mut zd, mut a) = (est.z, est.zd, est.mass_accel);
        let mut predicted = false;
        if self.predictive
            && let Some(x) = delay.predict(z, zd)
        {
            (z, zd) = (x[0], x[1]);
            a = model_accel(rig, self.law.is_on(), z, zd);
            predicted = true;
        } else if self.model_accel {
            a = model_accel(rig, acting, z, zd);
        }
        let was_on = self.law.is_on();
        let on = self.law.decide(t_ns, z, zd, a, motion.amp, motion.omega);
        Decision {
            on,
            switched: on != was_on,
            predicted,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rig_model::Preset;

    fn setup(delay_s: f64, comp: Compensation) -> (Config, Delay, RigParams) {
        let mut cfg = Config::default();
        cfg.delay.actuation_delay_s = delay_s;
        cfg.delay.compensation = comp;
        let rig = Preset::Nylon12V.params();
        let mut d = Delay::new(&cfg.delay, true);
        d.configure(&cfg.delay, &rig, 1e-4);
        (cfg, d, rig)
    }

    /// A free vibration of 100 µm at the coils-on frequency, at phase `phase`.
    fn at_phase(rig: &RigParams, phase: f64) -> (Estimate, Motion) {
        let w = rig.omega_on();
        let est = Estimate {
            z: 1e-4 * phase.cos(),
            zd: -1e-4 * w * phase.sin(),
            ..Default::default()
        };
        (est, Springs::new(rig).motion(&est, true))
    }

    #[test]
    fn without_a_delay_the_law_switches_off_past_the_peak() {
        let (cfg, d, rig) = setup(0.0, Compensation::Predictive);
        let mut law = Law::new(&cfg, 0.0);
        let (est, m) = at_phase(&rig, -0.3); // moving out: v·v̇ > 0, stay on
        law.start(0, &est);
        assert!(law.is_on());
        let (est, m2) = at_phase(&rig, 0.3); // moving back: off
        let d1 = law.decide(10_000_000, &est, true, &m2, &d, &rig);
        assert_eq!(
            d1,
            Decision {
                on: false,
                switched: true,
                predicted: false
            },
            "no delay: nothing to predict ({m:?})"
        );
    }

    #[test]
    fn prediction_switches_one_delay_early() {
        // 5 ms before the peak the state now says "on", the state 5 ms ahead "off".
        let (cfg, d, rig) = setup(0.005, Compensation::Predictive);
        let w = rig.omega_on();
        let (est, m) = at_phase(&rig, -0.6 * w * 0.005);
        let mut law = Law::new(&cfg, 0.0);
        law.start(0, &at_phase(&rig, -1.0).0);
        let got = law.decide(10_000_000, &est, true, &m, &d, &rig);
        assert!(got.predicted && got.switched && !got.on, "{got:?}");
        // The same without compensation: still on.
        let (cfg, d, _) = setup(0.005, Compensation::None);
        let mut law = Law::new(&cfg, 0.0);
        law.start(0, &at_phase(&rig, -1.0).0);
        let got = law.decide(10_000_000, &est, true, &m, &d, &rig);
        assert!(!got.predicted && got.on, "{got:?}");
    }
}
