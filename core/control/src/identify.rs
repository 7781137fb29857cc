//! The online identification's two halves. On the control thread, per sample and without
//! allocating: whether the sample belongs to a residual decay, with the coil state acting at
//! the rig (the read-back, or the command one actuation delay ago); the result is a [`Feed`]
//! the shell hands to another thread. There, a [`Collector`] gathers each decay and
//! fits it ([`crate::decayfit`]); the fit comes back to [`crate::Pipeline::identified`].

use rig_model::RigParams;

use crate::decayfit::{self, Decay, DecayFit};

/// A rig's `(ω_on, ζ_on, ω_off, ζ_off)`: a start for the fit.
pub fn model_of(r: &RigParams) -> [f64; 4] {
    [r.omega_on(), r.zeta_on(), r.omega_off(), r.zeta_off()]
}

/// Why a fitted decay is not a free decay of a physical rig, if it is not: damping that
/// is not positive (a free decay of a passive rig loses energy), a stiffness ratio
/// `σ = 1 − (f_off/f_on)²` (5.1) outside `(0, 1)` (the coils add stiffness, never all of
/// it), or a residual more than `residual_bound` m/s² rms (the model does not explain the
/// motion: for a free decay the residual is the sensor noise). A forced response fitted as
/// a free decay fails these.
pub fn physical(f: &DecayFit, residual_bound: f64) -> Result<(), &'static str> {
    let (sigma, _) = f.sigma();
    let positive = |w: f64| w.is_finite() && w > 0.0;
    if !(positive(f.on.omega) && positive(f.off.omega)) {
        Err("a natural frequency is not positive")
    } else if !(f.on.zeta > 0.0 && f.off.zeta > 0.0) {
        Err("a damping ratio is not positive")
    } else if f.off.omega >= f.on.omega {
        Err("f_off is not below f_on")
    } else if !(sigma > 0.0 && sigma < 1.0) {
        Err("σ is outside (0, 1)")
    } else if f.rms_residual.is_nan() || f.rms_residual > residual_bound {
        Err("the residual is past its bound")
    } else {
        Ok(())
    }
}

/// The residual a free decay's fit stays within, in σ of the mass channel's noise (the
/// fit's residual is the noise within 10 % when the model holds).
pub const RESIDUAL_SIGMAS: f64 = 3.0;

/// What one sample gives the identification.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum Feed {
    /// Not part of a decay.
    #[default]
    None,
    /// A sample of the decay under way: the coils on at the rig during the interval before
    /// it, and its conditioned mass acceleration, m/s².
    Sample { on: bool, mass_accel: f64 },
    /// The decay ended with the sample before (the stage left the residual law, a sample was
    /// invalid or lost, the decay grew too long): fit it, samples `dt_s` apart.
    End { dt_s: f64 },
    /// Part of the decay was lost on its way (a full queue): drop it unfitted.
    Abort,
}

/// Switches of the residual law before a decay is taken: what started it (a tap's force on
/// the mass, the end of a shock) acts in the first stretch, which is no free vibration.
const SKIP_SWITCHES: u32 = 2;

/// Splits the samples into decays: the residual law acting, every sample valid and in order,
/// from its second switch on.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Splitter {
    len: usize,
    max_len: usize,
    /// The residual run under way: its last coil state and its switches so far.
    last_on: Option<bool>,
    switches: u32,
}

impl Splitter {
    /// A decoded state's splitter: its decay no longer than its limit, the limit what a
    /// rate of at most 1 MHz gives.
    pub fn check(&self) -> Result<(), &'static str> {
        if self.len > self.max_len || self.max_len > 10_000_000 {
            return Err("the decay under way");
        }
        // Each switch of the residual run adds one.
        if !crate::snapshot::small_counts(&[self.switches]) {
            return Err("the switch count");
        }
        Ok(())
    }

    /// Decays longer than `max_s` at `rate_hz` are fitted in parts.
    pub fn new(rate_hz: f64, max_s: f64) -> Self {
        Self {
            len: 0,
            max_len: (rate_hz * max_s).max(16.0) as usize,
            last_on: None,
            switches: 0,
        }
    }

    /// One sample: `usable` when the residual law acted on a valid sample with no gap
    /// before it, `on` the state at the rig (None: not known).
    pub fn feed(&mut self, usable: bool, on: Option<bool>, mass_accel: f64, dt_s: f64) -> Feed {
        let Some(on) = on.filter(|_| usable) else {
            (self.last_on, self.switches) = (None, 0);
            return self.end(dt_s);
        };
        if self.last_on.is_some_and(|l| l != on) {
            self.switches += 1;
        }
        self.last_on = Some(on);
        if self.switches < SKIP_SWITCHES {
            return Feed::None;
        }
        if self.len < self.max_len {
            self.len += 1;
            Feed::Sample { on, mass_accel }
        } else {
            self.end(dt_s)
        }
    }

    fn end(&mut self, dt_s: f64) -> Feed {
        if self.len == 0 {
            return Feed::None;
        }
        self.len = 0;
        Feed::End { dt_s }
    }
}

/// Gathers the decays off the control thread and fits each one.
#[derive(Debug, Default)]
pub struct Collector {
    on: Vec<bool>,
    accel: Vec<f64>,
}

impl Collector {
    /// Takes one feed; at the end of a decay, its fit (None: it could not be fitted).
    /// `model`: the configured rig's (ω_on, ζ_on, ω_off, ζ_off), a second start.
    pub fn push(&mut self, f: Feed, model: Option<[f64; 4]>) -> Option<Option<DecayFit>> {
        match f {
            Feed::None => None,
            Feed::Sample { on, mass_accel } => {
                self.on.push(on);
                self.accel.push(mass_accel);
                None
            }
            Feed::Abort => {
                self.on.clear();
                self.accel.clear();
                None
            }
            Feed::End { dt_s } => {
                let d = Decay {
                    on: &self.on,
                    accel: &self.accel,
                    dt: dt_s,
                };
                let fit = decayfit::fit(&d, model);
                self.on.clear();
                self.accel.clear();
                Some(fit)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decays_start_at_the_law_s_second_switch_and_end_when_it_stops_or_they_grow_long() {
        let mut s = Splitter::new(1000.0, 0.03); // at most 30 samples
        let mut feed = |usable, on| s.feed(usable, on, 1.0, 1e-3);
        assert_eq!(feed(false, Some(true)), Feed::None);
        // Two switches pass before the decay is taken.
        for on in [true, true, false, false] {
            assert_eq!(feed(true, Some(on)), Feed::None);
        }
        assert!(matches!(
            feed(true, Some(true)),
            Feed::Sample { on: true, .. }
        ));
        assert!(matches!(feed(true, Some(true)), Feed::Sample { .. }));
        assert_eq!(feed(true, None), Feed::End { dt_s: 1e-3 });
        assert_eq!(feed(false, None), Feed::None);
        for on in [false, true] {
            assert_eq!(feed(true, Some(on)), Feed::None);
        }
        let feeds: Vec<Feed> = (0..32).map(|_| feed(true, Some(false))).collect();
        assert!(feeds[..30].iter().all(|f| matches!(f, Feed::Sample { .. })));
        assert_eq!(feeds[30], Feed::End { dt_s: 1e-3 });
        assert!(matches!(feeds[31], Feed::Sample { .. }));
    }
}
