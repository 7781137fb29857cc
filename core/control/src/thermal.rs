//! The coil thermal guard: a first-order thermal model of each coil winding from
//! the commanded level and the supply voltage, a warning and a maximum temperature.
//!
//! Per coil, `C dT/dt = P − (T − T_amb)/R_th` with `P = (level·V)²/R` and `τ = R_th C`: the
//! level is held between samples, so the step `T ← T_∞ + (T − T_∞) e^(−dt/τ)` with
//! `T_∞ = T_amb + R_th P` is exact. Both coils get the same drive, so one model stands for
//! either. Pure arithmetic: no allocation, no I/O.

use crate::config::CoilConfig;
use crate::outcome::Thermal;

/// One coil winding's first-order thermal model.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ThermalModel {
    /// `V`, the supply at level 1, V.
    pub supply_v: f64,
    /// `R` of one coil, Ω.
    pub resistance_ohm: f64,
    /// `R_th`, winding to ambient, K/W.
    pub r_th_k_per_w: f64,
    /// `τ = R_th C`, s.
    pub tau_s: f64,
    pub ambient_c: f64,
    /// Winding temperature, °C.
    pub temperature_c: f64,
    /// Power at the level of the last step, W.
    pub power_w: f64,
}

impl ThermalModel {
    /// At ambient temperature, unpowered (the coils are taken as cold when rigd starts).
    pub fn new(c: &CoilConfig) -> Self {
        Self {
            supply_v: c.supply_v,
            resistance_ohm: c.resistance_ohm,
            r_th_k_per_w: c.thermal_resistance_k_per_w,
            tau_s: c.thermal_time_constant_s,
            ambient_c: c.ambient_c,
            temperature_c: c.ambient_c,
            power_w: 0.0,
        }
    }

    /// Electrical power of one coil at a drive level in [0, 1], W.
    #[inline]
    pub fn power_w(&self, level: f64) -> f64 {
        let v = level.clamp(0.0, 1.0) * self.supply_v;
        v * v / self.resistance_ohm
    }

    /// The temperature the winding settles at when held at `level`, °C.
    #[inline]
    pub fn steady_c(&self, level: f64) -> f64 {
        self.ambient_c + self.r_th_k_per_w * self.power_w(level)
    }

    /// `dt` seconds at `level`: the exact solution of the first-order model.
    #[inline]
    pub fn step(&mut self, level: f64, dt: f64) {
        self.power_w = self.power_w(level);
        let t_inf = self.steady_c(level);
        let decay = (-dt.max(0.0) / self.tau_s).exp();
        self.temperature_c = t_inf + (self.temperature_c - t_inf) * decay;
    }

    /// A gap no rigd saw (a restart's), `gap_s` long, after a snapshot: for its first
    /// [`UNSEEN_DRIVE_S`] the coils may still have been driven (by the rigd that died, then
    /// until the source's watchdog acted) and are taken as fully on, which no drive heats
    /// more; for the rest the watchdog held them at `safe_level`. The model never comes out
    /// cooler than the coils.
    pub fn coast(&mut self, gap_s: f64, safe_level: f64) {
        let driven = gap_s.clamp(0.0, UNSEEN_DRIVE_S);
        self.step(1.0, driven);
        self.step(safe_level, (gap_s - driven).max(0.0));
    }

    /// How long from `from_c` at `level` until `to_c` (the analytic inverse of the step
    /// response, `t = −τ ln(1 − (T − T₀)/(T_∞ − T₀))`), s; `None` when never reached.
    pub fn time_to(&self, from_c: f64, to_c: f64, level: f64) -> Option<f64> {
        let span = self.steady_c(level) - from_c;
        let frac = (to_c - from_c) / span;
        (span != 0.0 && (0.0..1.0).contains(&frac)).then(|| -self.tau_s * (1.0 - frac).ln())
    }
}

/// How long after its last snapshot a rigd that died may have driven the coils without
/// the next rigd knowing, s: one snapshot period (10 Hz, docs/architecture.md) and the
/// source's watchdog (100 ms, plant-sim's and rig-daq's default).
pub const UNSEEN_DRIVE_S: f64 = 0.2;

/// What a step of the guard found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Crossing {
    None,
    /// The winding rose past the warning (once until it cooled again).
    Warning,
    /// The winding rose past the maximum: the coils must be de-energised.
    Maximum,
}

/// Below the warning by this much before another warning can be raised, K: the model's
/// temperature ripples with the switching, and one warning per heating is enough.
pub const WARN_HYSTERESIS_K: f64 = 2.0;

/// The model with its limits and the time of the last step.
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
pub struct ThermalGuard {
    pub model: ThermalModel,
    pub warn_c: f64,
    pub max_c: f64,
    /// The warning was raised and the winding has not cooled below it since.
    warned: bool,
    /// The maximum was exceeded (the thermal fault is latched until the operator's reset).
    tripped: bool,
    /// Sample time of the last step, ns (`None` before the first).
    last_t_ns: Option<u64>,
    /// Longest interval one step integrates, s (`safety.sample_timeout_ms`): after that long
    /// without samples the watchdog made the coils safe, the level in between is unknown.
    max_dt_s: f64,
}

impl ThermalGuard {
    pub fn new(c: &CoilConfig, max_dt_s: f64) -> Self {
        Self {
            model: ThermalModel::new(c),
            warn_c: c.warn_temperature_c,
            max_c: c.max_temperature_c,
            warned: false,
            tripped: false,
            last_t_ns: None,
            max_dt_s,
        }
    }

    /// New settings; the winding keeps its temperature.
    pub fn configure(&mut self, c: &CoilConfig, max_dt_s: f64) {
        let temperature_c = self.model.temperature_c;
        *self = Self {
            warned: self.warned,
            tripped: self.tripped,
            last_t_ns: self.last_t_ns,
            ..Self::new(c, max_dt_s)
        };
        self.model.temperature_c = temperature_c;
    }

    /// The coils were held at `level` from the last sample until sample time `t_ns`. A
    /// sample time that goes back (a new session) integrates nothing.
    pub fn advance(&mut self, t_ns: u64, level: f64) -> Crossing {
        let dt = match self.last_t_ns {
            Some(last) if t_ns > last => ((t_ns - last) as f64 * 1e-9).min(self.max_dt_s),
            _ => 0.0,
        };
        self.last_t_ns = Some(t_ns);
        self.model.step(level, dt);
        self.check()
    }

    fn check(&mut self) -> Crossing {
        let t = self.model.temperature_c;
        if self.warned && t < self.warn_c - WARN_HYSTERESIS_K {
            self.warned = false;
        }
        if t > self.max_c && !self.tripped {
            self.tripped = true;
            self.warned = true;
            return Crossing::Maximum;
        }
        if t > self.warn_c && !self.warned {
            self.warned = true;
            return Crossing::Warning;
        }
        Crossing::None
    }

    /// The winding is cool enough for the coils to be powered again (below the warning).
    pub fn cooled(&self) -> bool {
        self.model.temperature_c < self.warn_c
    }

    /// Until sample time `t_ns` with no sample (the gap a restarted rigd did not see),
    /// integrated whole ([`ThermalModel::coast`]).
    pub fn coast_to(&mut self, t_ns: u64, safe_level: f64) {
        if let Some(last) = self.last_t_ns
            && t_ns > last
        {
            self.model.coast((t_ns - last) as f64 * 1e-9, safe_level);
        }
        self.last_t_ns = Some(t_ns);
    }

    /// The winding's temperature from outside the model (a snapshot's, or the warning
    /// temperature assumed when none can be trusted). `warned`: the warning for this heating
    /// was raised already. A latched fault is cleared, so that a temperature above the
    /// maximum latches it anew at the next sample, with its event.
    pub fn set_temperature(&mut self, temperature_c: f64, warned: bool) {
        self.model.temperature_c = temperature_c;
        self.warned = warned;
        self.tripped = false;
    }

    /// The warning was raised and the winding has not cooled below it since.
    pub fn warned(&self) -> bool {
        self.warned
    }

    /// The thermal fault is latched.
    pub fn tripped(&self) -> bool {
        self.tripped
    }

    /// The thermal fault was reset: the next crossing of the maximum trips again.
    pub fn reset(&mut self) {
        self.tripped = false;
    }

    pub fn temperature_c(&self) -> f64 {
        self.model.temperature_c
    }

    /// For the status: 2 tripped or above the maximum, 1 above the warning, else 0.
    pub fn status(&self) -> Thermal {
        let t = self.model.temperature_c;
        let state = if self.tripped || t > self.max_c {
            2
        } else if t > self.warn_c {
            1
        } else {
            0
        };
        Thermal {
            temperature_c: t,
            power_w: self.model.power_w,
            state,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fast() -> CoilConfig {
        CoilConfig {
            thermal_time_constant_s: 2.0,
            supply_v: 18.0,
            ..CoilConfig::default()
        }
    }

    #[test]
    fn the_power_is_each_coils_at_the_level() {
        let m = ThermalModel::new(&CoilConfig::default());
        // V²/R of one coil at 18.82 Ω: 7.7 W at 12 V; 17 W at 18 V.
        assert!((m.power_w(1.0) - 144.0 / 18.82).abs() < 1e-12);
        assert!((m.power_w(1.0) - 7.65).abs() < 0.01);
        let m18 = ThermalModel::new(&fast());
        assert!((m18.power_w(1.0) - 17.2).abs() < 0.05);
        assert_eq!(m.power_w(0.0), 0.0);
        assert!((m.power_w(0.5) - m.power_w(1.0) / 4.0).abs() < 1e-12);
    }

    #[test]
    fn steps_follow_the_analytic_step_response_whatever_the_step() {
        let c = fast();
        let (t_amb, rise) = (c.ambient_c, c.thermal_resistance_k_per_w * 324.0 / 18.82);
        for dt in [1e-4, 1e-3, 0.1] {
            let mut m = ThermalModel::new(&c);
            let n = (3.0 / dt) as usize;
            for _ in 0..n {
                m.step(1.0, dt);
            }
            let t = n as f64 * dt;
            let want = t_amb + rise * (1.0 - (-t / 2.0).exp());
            assert!((m.temperature_c - want).abs() < 1e-9 * rise, "dt {dt}");
        }
        // And cooling back to ambient with the coils off.
        let mut m = ThermalModel::new(&c);
        m.temperature_c = 100.0;
        m.step(0.0, 2.0);
        let want = t_amb + (100.0 - t_amb) * (-1.0f64).exp();
        assert!((m.temperature_c - want).abs() < 1e-9);
        assert_eq!(m.power_w, 0.0);
    }

    #[test]
    fn the_defaults_hold_at_12v_and_trip_at_18v() {
        let c = CoilConfig::default();
        let m = ThermalModel::new(&c);
        assert!(
            m.steady_c(1.0) < c.warn_temperature_c,
            "{}",
            m.steady_c(1.0)
        );
        let m18 = ThermalModel::new(&CoilConfig {
            supply_v: 18.0,
            ..c.clone()
        });
        assert!(m18.steady_c(1.0) > c.max_temperature_c);
        let t = m18.time_to(c.ambient_c, c.max_temperature_c, 1.0).unwrap();
        assert!((400.0..500.0).contains(&t), "{t} s to the maximum at 18 V");
        assert_eq!(m.time_to(c.ambient_c, c.max_temperature_c, 1.0), None);
    }

    /// Holds the coils on at 10 kHz sample time; the sample times of the crossings.
    fn crossings(g: &mut ThermalGuard, seconds: f64) -> (Option<f64>, Option<f64>) {
        let (mut warn, mut max) = (None, None);
        for i in 0..=(seconds * 1e4) as u64 {
            let t_ns = i * 100_000;
            match g.advance(t_ns, 1.0) {
                Crossing::Warning => {
                    assert!(warn.is_none(), "one warning");
                    warn = Some(t_ns as f64 * 1e-9);
                }
                Crossing::Maximum => {
                    assert!(max.is_none(), "one trip");
                    max = Some(t_ns as f64 * 1e-9);
                }
                Crossing::None => {}
            }
        }
        (warn, max)
    }

    #[test]
    fn warning_and_maximum_come_once_at_the_analytic_times() {
        let c = fast();
        let mut g = ThermalGuard::new(&c, 0.05);
        let m = g.model;
        let (warn, max) = crossings(&mut g, 10.0);
        let want_warn = m.time_to(c.ambient_c, c.warn_temperature_c, 1.0).unwrap();
        let want_max = m.time_to(c.ambient_c, c.max_temperature_c, 1.0).unwrap();
        let (warn, max) = (warn.unwrap(), max.unwrap());
        assert!(
            (warn / want_warn - 1.0).abs() < 0.01,
            "{warn} vs {want_warn}"
        );
        assert!((max / want_max - 1.0).abs() < 0.01, "{max} vs {want_max}");
        assert_eq!(g.status().state, 2);
        assert!(!g.cooled());
    }

    #[test]
    fn the_trip_stays_until_reset_and_a_new_warning_needs_cooling_first() {
        let c = fast();
        let mut g = ThermalGuard::new(&c, 0.05);
        crossings(&mut g, 10.0);
        let mut t_ns = 10_000_000_000u64;
        // Coils off: it cools; below the maximum the state stays tripped until the reset.
        while g.temperature_c() > c.warn_temperature_c - 1.0 {
            t_ns += 1_000_000;
            assert_eq!(g.advance(t_ns, 0.0), Crossing::None);
        }
        assert!(g.cooled());
        assert_eq!(g.status().state, 2);
        g.reset();
        assert_eq!(g.status().state, 0);
        // Within the hysteresis: heating again raises no second warning.
        let mut raised = Crossing::None;
        while g.temperature_c() < c.max_temperature_c - 1.0 {
            t_ns += 1_000_000;
            let x = g.advance(t_ns, 1.0);
            assert_ne!(x, Crossing::Maximum);
            if x != Crossing::None {
                raised = x;
            }
        }
        assert_eq!(raised, Crossing::None);
        // Cooled past the hysteresis, it warns again.
        while g.temperature_c() > c.warn_temperature_c - 2.0 * WARN_HYSTERESIS_K {
            t_ns += 1_000_000;
            g.advance(t_ns, 0.0);
        }
        let mut warned = false;
        while g.temperature_c() < c.warn_temperature_c + 1.0 {
            t_ns += 1_000_000;
            warned |= g.advance(t_ns, 1.0) == Crossing::Warning;
        }
        assert!(warned);
    }

    #[test]
    fn gaps_integrate_at_most_the_timeout_and_time_going_back_nothing() {
        let c = fast();
        let mut g = ThermalGuard::new(&c, 0.05);
        g.advance(0, 1.0);
        g.advance(10_000_000_000, 1.0); // 10 s later: only 50 ms counted
        let mut m = ThermalModel::new(&c);
        m.step(1.0, 0.05);
        assert!((g.temperature_c() - m.temperature_c).abs() < 1e-12);
        let before = g.temperature_c();
        g.advance(5, 1.0);
        assert_eq!(g.temperature_c(), before);
    }

    #[test]
    fn new_settings_keep_the_temperature() {
        let c = fast();
        let mut g = ThermalGuard::new(&c, 0.05);
        crossings(&mut g, 1.0);
        let t = g.temperature_c();
        g.configure(
            &CoilConfig {
                warn_temperature_c: 80.0,
                ..c
            },
            0.05,
        );
        assert_eq!(g.temperature_c(), t);
        assert_eq!(g.warn_c, 80.0);
    }
}
