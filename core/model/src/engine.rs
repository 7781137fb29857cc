//! Exact piecewise-linear simulation of the rig.
//!
//! The plant advances through linear sections. A section ends at a step boundary, at a
//! scheduled coil change (a command applied after its actuation delay), at a pulse breakpoint,
//! or at a state event located inside the step: the compound model's clamp (the two masses
//! coincide while the coil asks to reconnect, 4.18) and any guard of a [`Watch`] (the ideal
//! laws of the model studies switch at the exact zero of `v·v̇`). Inside a section the state
//! is propagated exactly ([`Propagator`]); an RL coil's current transient is followed with
//! sub-steps of `L/R / 6` during which stiffness and damping are held at their mid-step value.
//!
//! What a step costs: the sample step of a settled coil reuses its section's propagator (one
//! 2×2 product and the input's two terms); a transient's sub-steps each sum their own short
//! series ([`Propagator`], tens of nanoseconds); guards are evaluated only for a [`Watch`]
//! that has them, and events are located only inside a section where one changed sign.

use nalgebra::Vector2;

use crate::params::{CoilParams, RigParams};
use crate::propagator::{Propagator, PropagatorCache};
use crate::pulse::{BaseMotion, Pulse};

/// What the plant looks like at one instant.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Observation {
    /// Simulation time, s.
    pub t: f64,
    pub base: BaseMotion,
    /// Relative displacement of the (primary) mass `z = v − ξ`, m.
    pub z: f64,
    /// Relative velocity `ż`, m/s.
    pub zd: f64,
    /// Absolute displacement `v`, m.
    pub v: f64,
    /// Absolute velocity `v̇`, m/s.
    pub vd: f64,
    /// Absolute acceleration `v̈`, m/s².
    pub vdd: f64,
    /// Stiffness acting on the (primary) mass, N/m.
    pub k_eff: f64,
    /// Damping acting on the (primary) mass, N·s/m.
    pub c_eff: f64,
    /// The (primary) mass, kg (`m − Δm` while the compound model is released).
    pub m_eff: f64,
    /// Coil drive level being applied (after the delay), 0..1.
    pub drive: f64,
    /// Effective coil fraction `i/I_on` (equals `drive` for an ideal coil).
    pub frac: f64,
    /// Coil current, A (0 for an ideal coil).
    pub current_a: f64,
    /// Compound model: secondary clamped to the primary (always true for the simple model).
    pub attached: bool,
    /// Secondary mass absolute displacement and velocity (compound; equal to the primary's
    /// while attached).
    pub v2: f64,
    pub vd2: f64,
    /// Mechanical energy `½ m v̇² + ½ k_eff z²` (+ the secondary's when detached), J.
    pub energy: f64,
}

impl Observation {
    /// The stiffness state the coil is in, for laws and statistics.
    pub fn coil_on(&self) -> bool {
        self.frac >= 0.5
    }
}

/// Guards watched during the simulation (the ideal laws of the model studies).
pub trait Watch {
    /// Writes up to 4 guard values at `obs`; a change of sign of guard `i` between two
    /// instants is located exactly and reported through [`Watch::crossed`].
    fn guards(&self, obs: &Observation, g: &mut [f64; 4]) -> usize;
    /// Guard `index` crossed zero at `obs.t`. The watch may schedule coil changes.
    fn crossed(&mut self, index: usize, obs: &Observation, schedule: &mut Schedule);
    /// Called at every section end (with the state just before any coil change due there)
    /// and after coil changes were applied, e.g. to track maxima that sit on a switch.
    fn sample(&mut self, _obs: &Observation, _schedule: &mut Schedule) {}
    /// Whether the watch looks at the plant at all. [`NoWatch`] does not, and the engine
    /// then builds none of the observations its guards and samples would be given: a
    /// closed-loop study's step is the propagation and nothing else.
    fn observes(&self) -> bool {
        true
    }
}

/// No guards.
pub struct NoWatch;

impl Watch for NoWatch {
    fn guards(&self, _: &Observation, _: &mut [f64; 4]) -> usize {
        0
    }
    fn crossed(&mut self, _: usize, _: &Observation, _: &mut Schedule) {}
    fn observes(&self) -> bool {
        false
    }
}

const QUEUE: usize = 256;

/// Coil changes waiting for their application time. Fixed capacity, no allocation.
#[derive(Debug, Clone)]
pub struct Schedule {
    items: [(f64, f64); QUEUE],
    len: usize,
    last_level: f64,
    /// Commands dropped because the queue was full.
    pub overflowed: u64,
}

impl Schedule {
    fn new(level: f64) -> Self {
        Self {
            items: [(0.0, 0.0); QUEUE],
            len: 0,
            last_level: level,
            overflowed: 0,
        }
    }

    /// Applies coil drive `level` (0..1) at time `t_apply`. A level equal to the last
    /// scheduled one is not stored: one command per sample would otherwise fill the queue.
    pub fn at(&mut self, t_apply: f64, level: f64) {
        let level = level.clamp(0.0, 1.0);
        if level == self.last_level {
            return;
        }
        if self.len == QUEUE {
            self.overflowed += 1;
            return;
        }
        // Keep sorted by time (commands normally arrive in order; stay correct if not).
        let mut i = self.len;
        while i > 0 && self.items[i - 1].0 > t_apply {
            self.items[i] = self.items[i - 1];
            i -= 1;
        }
        self.items[i] = (t_apply, level);
        self.len += 1;
        self.last_level = level;
    }

    fn next_time(&self) -> Option<f64> {
        (self.len > 0).then(|| self.items[0].0)
    }

    fn pop(&mut self) -> Option<(f64, f64)> {
        if self.len == 0 {
            return None;
        }
        let first = self.items[0];
        self.items.copy_within(1..self.len, 0);
        self.len -= 1;
        Some(first)
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Mech {
    Attached(Vector2<f64>),
    /// Compound model, released: primary `[z1, ż1]` and secondary `[z2, ż2]`.
    Detached(Vector2<f64>, Vector2<f64>),
}

/// Counters of things that happened in the plant.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PlantStats {
    /// Coil drive changes applied.
    pub switches: u64,
    /// Compound model: inelastic impacts (clamps).
    pub impacts: u64,
    /// Energy dissipated by the impacts, J.
    pub impact_energy_j: f64,
}

/// The simulated rig.
#[derive(Debug, Clone)]
pub struct Plant {
    p: RigParams,
    pulse: Pulse,
    onset_s: f64,
    t: f64,
    mech: Mech,
    drive: f64,
    frac: f64,
    schedule: Schedule,
    cache: PropagatorCache,
    stats: PlantStats,
    /// Upper limit for a section, so guards are checked often enough (≤ 1/200 of a period).
    max_section_s: f64,
    /// An impulse still to come: (time, velocity given to the mass).
    kick: Option<(f64, f64)>,
    /// The pulse starts again every this many seconds (a hammer tapping on a schedule).
    repeat_s: Option<f64>,
}

/// Time tolerance of event location, relative to the high-stiffness period.
const EVENT_TOL: f64 = 1e-13;
/// Events closer than this (relative to the period) are one event.
const COINCIDENT: f64 = 1e-9;

impl Plant {
    /// A plant at rest (or with the impulse's initial velocity), coil drive `initial_level`,
    /// pulse starting at `onset_s`.
    pub fn new(p: RigParams, pulse: Pulse, onset_s: f64, initial_level: f64) -> Self {
        let level = initial_level.clamp(0.0, 1.0);
        // An impulse at t = 0 is an initial velocity; later, a velocity jump at the onset.
        let v0 = pulse.initial_mass_velocity();
        let (x, kick) = if onset_s > 0.0 && v0 != 0.0 {
            (Vector2::zeros(), Some((onset_s, v0)))
        } else {
            (Vector2::new(0.0, v0), None)
        };
        let mech = match p.compound {
            Some(_) if level < 0.5 => Mech::Detached(x, x),
            _ => Mech::Attached(x),
        };
        let period = p.period_on().min(match p.compound {
            Some(_) => {
                let ws = p.omega_secondary().unwrap_or(1.0);
                2.0 * std::f64::consts::PI / ws
            }
            None => f64::INFINITY,
        });
        Self {
            p,
            pulse,
            onset_s,
            t: 0.0,
            mech,
            drive: level,
            frac: level,
            schedule: Schedule::new(level),
            cache: PropagatorCache::default(),
            stats: PlantStats::default(),
            max_section_s: period / 200.0,
            kick,
            repeat_s: None,
        }
    }

    /// The pulse repeats every `period_s` from its onset on. Only for pulses after which
    /// the base is back at rest (versed-sine base displacement, impulse, tap, none), and the
    /// period must be longer than the pulse: then moving the onset changes nothing but the
    /// next pulse.
    pub fn set_repeat(&mut self, period_s: f64) -> Result<(), String> {
        let returns_to_rest = matches!(
            self.pulse,
            Pulse::None | Pulse::VersedSine { .. } | Pulse::Impulse { .. } | Pulse::Hammer { .. }
        );
        if !returns_to_rest {
            return Err(
                "only a pulse after which the base is at rest can repeat (versed-sine, impulse, \
                 ideal-impulse, none); an acceleration pulse leaves the base moving"
                    .into(),
            );
        }
        if !(period_s.is_finite() && period_s > self.pulse.end_s()) {
            return Err(format!(
                "repeat period {period_s} s must be longer than the pulse ({} s)",
                self.pulse.end_s()
            ));
        }
        if self.pulse.initial_mass_velocity() != 0.0 && self.kick.is_none() && self.t == 0.0 {
            return Err("an ideal impulse at t = 0 cannot repeat: give it an onset > 0".into());
        }
        self.repeat_s = Some(period_s);
        Ok(())
    }

    /// Longest linear section (s): guards are checked and the input is held linearly over at
    /// most this long. Defaults to 1/200 of the shortest natural period.
    pub fn set_max_section(&mut self, h: f64) {
        self.max_section_s = h;
    }

    pub fn params(&self) -> &RigParams {
        &self.p
    }

    pub fn pulse(&self) -> &Pulse {
        &self.pulse
    }

    pub fn onset_s(&self) -> f64 {
        self.onset_s
    }

    pub fn time(&self) -> f64 {
        self.t
    }

    pub fn stats(&self) -> PlantStats {
        self.stats
    }

    pub fn schedule(&mut self) -> &mut Schedule {
        &mut self.schedule
    }

    /// Sets the mass's absolute state (displacement, velocity) with the base at rest and
    /// the secondary clamped; used by the free-vibration studies.
    pub fn set_state(&mut self, v: f64, vd: f64) {
        let b = self.base_at(self.t, false);
        let x = Vector2::new(v - b.disp_m, vd - b.vel_mps);
        self.mech = match self.mech {
            Mech::Attached(_) => Mech::Attached(x),
            Mech::Detached(..) => Mech::Detached(x, x),
        };
    }

    fn base_at(&self, t: f64, left: bool) -> BaseMotion {
        let s = t - self.onset_s;
        if left {
            self.pulse.at_left(s)
        } else {
            self.pulse.at(s)
        }
    }

    /// The current observation.
    pub fn observe(&self) -> Observation {
        self.observe_at(self.t, self.mech, self.frac, false)
    }

    /// External force on the (primary) mass over its mass in section `m`, m/s².
    fn force_accel(&self, t: f64, m: f64) -> f64 {
        self.pulse.mass_force_per_kg(t - self.onset_s) * self.p.mass_kg / m
    }

    fn observe_at(&self, t: f64, mech: Mech, frac: f64, left: bool) -> Observation {
        let base = self.base_at(t, left);
        let ((k, c, m), sec) = sections(&self.p, mech, frac);
        let (x, x2) = match mech {
            Mech::Attached(x) => (x, x),
            Mech::Detached(a, b) => (a, b),
        };
        let vdd = -(k * x[0] + c * x[1]) / m + self.force_accel(t, m);
        let mut energy = 0.5 * m * (x[1] + base.vel_mps).powi(2) + 0.5 * k * x[0] * x[0];
        if let Some((k2, _, m2)) = sec {
            energy += 0.5 * m2 * (x2[1] + base.vel_mps).powi(2) + 0.5 * k2 * x2[0] * x2[0];
        }
        Observation {
            t,
            base,
            z: x[0],
            zd: x[1],
            v: x[0] + base.disp_m,
            vd: x[1] + base.vel_mps,
            vdd,
            k_eff: k,
            c_eff: c,
            m_eff: m,
            drive: self.drive,
            frac,
            current_a: frac * self.p.coil.on_current_a(),
            attached: matches!(mech, Mech::Attached(_)),
            v2: x2[0] + base.disp_m,
            vd2: x2[1] + base.vel_mps,
            energy,
        }
    }

    /// One section. `cached`: its stiffness state comes back (a sample step of a settled
    /// coil), so its propagator is kept; the sections of an RL transient each have their
    /// own stiffness, and keeping them would only push the sample steps' out of the cache.
    fn propagate(&mut self, mech: Mech, frac: f64, t0: f64, h: f64, cached: bool) -> Mech {
        let u0 = self.base_at(t0, false).accel_mps2;
        let u1 = self.base_at(t0 + h, true).accel_mps2;
        let ((k, c, m), sec) = sections(&self.p, mech, frac);
        // A force on the mass enters the relative coordinates like a base acceleration of
        // the opposite sign: m z̈ = −k z − c ż − m ξ̈ + F.
        let (f0, f1) = (self.force_accel(t0, m), self.force_accel(t0 + h, m));
        let mut get = |k, c, m| {
            if cached {
                self.cache.get(k, c, m, h)
            } else {
                Propagator::new(k, c, m, h)
            }
        };
        let prop = get(k, c, m);
        match mech {
            Mech::Attached(x) => Mech::Attached(prop.step(x, u0 - f0, u1 - f1)),
            Mech::Detached(a, b) => {
                let (k2, c2, m2) = sec.expect("detached has a secondary");
                let p2 = get(k2, c2, m2);
                Mech::Detached(prop.step(a, u0 - f0, u1 - f1), p2.step(b, u0, u1))
            }
        }
    }

    // Propagation for event location: not cached (arbitrary h), and exact base inputs.
    fn propagate_uncached(&self, mech: Mech, frac: f64, t0: f64, h: f64) -> Mech {
        let u0 = self.base_at(t0, false).accel_mps2;
        let u1 = self.base_at(t0 + h, true).accel_mps2;
        let ((k, c, m), sec) = sections(&self.p, mech, frac);
        let (f0, f1) = (self.force_accel(t0, m), self.force_accel(t0 + h, m));
        let prop = Propagator::new(k, c, m, h);
        match mech {
            Mech::Attached(x) => Mech::Attached(prop.step(x, u0 - f0, u1 - f1)),
            Mech::Detached(a, b) => {
                let (k2, c2, m2) = sec.expect("detached has a secondary");
                Mech::Detached(
                    prop.step(a, u0 - f0, u1 - f1),
                    Propagator::new(k2, c2, m2, h).step(b, u0, u1),
                )
            }
        }
    }

    fn wants_clamp(&self) -> bool {
        self.p.compound.is_some() && matches!(self.mech, Mech::Detached(..)) && self.frac >= 0.5
    }

    fn clamp_guard(mech: Mech) -> f64 {
        match mech {
            Mech::Detached(a, b) => a[0] - b[0],
            Mech::Attached(_) => 0.0,
        }
    }

    /// Perfectly inelastic impact: the masses move together with the common velocity of
    /// momentum conservation (4.18).
    fn clamp(&mut self) {
        if let (Mech::Detached(a, b), Some(cp)) = (self.mech, self.p.compound) {
            let before = self.observe().energy;
            let (m1, m2) = (1.0 - cp.mu, cp.mu);
            let v0 = m1 * a[1] + m2 * b[1];
            // Positions coincide at a clamp; take the primary's (the tolerance is tiny).
            self.mech = Mech::Attached(Vector2::new(a[0], v0));
            let after = self.observe().energy;
            self.stats.impacts += 1;
            self.stats.impact_energy_j += before - after;
        }
    }

    fn release(&mut self) {
        if let Mech::Attached(x) = self.mech
            && self.p.compound.is_some()
        {
            self.mech = Mech::Detached(x, x);
        }
    }

    /// Applies a coil fraction change to the mechanics (compound release/clamp).
    fn on_frac_change(&mut self, old: f64) {
        if self.p.compound.is_none() {
            return;
        }
        if old >= 0.5 && self.frac < 0.5 {
            self.release();
        } else if old < 0.5 && self.frac >= 0.5 {
            // Reconnect now if the masses coincide; otherwise the clamp guard waits for it.
            if let Mech::Detached(a, b) = self.mech {
                // Compare with the size of the motion, not of the positions: at a clamp on the
                // equilibrium both positions are ~0.
                let w = self.p.omega_on();
                let scale = a[0].abs() + b[0].abs() + (a[1].abs() + b[1].abs()) / w;
                if (a[0] - b[0]).abs() <= 1e-9 * scale.max(f64::MIN_POSITIVE) {
                    self.clamp();
                }
            }
        }
    }

    fn apply_due_commands(&mut self) -> bool {
        let mut applied = false;
        if let Some((tk, dv)) = self.kick
            && tk <= self.t + EVENT_TOL * self.p.period_on()
        {
            // The impulse I = m·Δv (2.7) changes every mass's velocity, not its position.
            self.mech = match self.mech {
                Mech::Attached(x) => Mech::Attached(x + Vector2::new(0.0, dv)),
                Mech::Detached(a, b) => {
                    Mech::Detached(a + Vector2::new(0.0, dv), b + Vector2::new(0.0, dv))
                }
            };
            self.kick = None;
            applied = true;
        }
        while let Some(t_apply) = self.schedule.next_time() {
            if t_apply > self.t + EVENT_TOL * self.p.period_on() {
                break;
            }
            let (_, level) = self.schedule.pop().expect("peeked");
            if level != self.drive {
                self.drive = level;
                self.stats.switches += 1;
                applied = true;
                if matches!(self.p.coil, CoilParams::Ideal) {
                    let old = self.frac;
                    self.frac = level;
                    self.on_frac_change(old);
                }
            }
        }
        applied
    }

    fn apply_due_commands_watched(&mut self, watch: &mut dyn Watch) {
        if !watch.observes() {
            self.apply_due_commands();
            return;
        }
        let o = self.observe();
        watch.sample(&o, &mut self.schedule);
        if self.apply_due_commands() {
            let o = self.observe();
            watch.sample(&o, &mut self.schedule);
        }
    }

    /// Advances the plant to `t_end` with no guards.
    pub fn advance_to(&mut self, t_end: f64) {
        self.advance_watched(t_end, &mut NoWatch);
    }

    /// Advances the plant to `t_end`, locating the zero crossings of the watch's guards.
    pub fn advance_watched(&mut self, t_end: f64, watch: &mut dyn Watch) {
        let period = self.p.period_on();
        let tol = EVENT_TOL * period;
        let observes = watch.observes();
        let mut g_prev = [0.0f64; 4];
        let mut n_prev = if observes {
            watch.guards(&self.observe(), &mut g_prev)
        } else {
            0
        };
        let mut clamp_prev = Self::clamp_guard(self.mech);
        self.apply_due_commands_watched(watch);
        while self.t < t_end - tol {
            // End of this section: the step end, the next command, the next pulse breakpoint.
            let mut t_next = t_end.min(self.t + self.max_section_s);
            if let Some(tc) = self.schedule.next_time() {
                t_next = t_next.min(tc.max(self.t));
            }
            if let Some(p) = self.repeat_s {
                let next = self.onset_s + p;
                if self.t >= next - tol {
                    // The previous pulse is over and the base at rest: the next one starts.
                    self.onset_s = next;
                    let v0 = self.pulse.initial_mass_velocity();
                    if v0 != 0.0 {
                        self.kick = Some((next, v0));
                    }
                } else {
                    t_next = t_next.min(next);
                }
            }
            if let Some((tk, _)) = self.kick {
                t_next = t_next.min(tk.max(self.t));
            }
            for bp in self.pulse.breakpoints() {
                let tb = bp + self.onset_s;
                if tb > self.t + tol && tb < t_next {
                    t_next = tb;
                }
            }
            // A force pulse is held linearly over a section: resolve it finely.
            if let Pulse::Hammer { width_s, .. } = self.pulse {
                let since = self.t - self.onset_s;
                if since > -tol && since < width_s {
                    t_next = t_next.min(self.t + width_s / 256.0);
                }
            }
            let tau_l = self.p.coil.time_constant_s();
            let transient = tau_l > 0.0 && (self.frac - self.drive).abs() > 1e-5;
            if transient {
                t_next = t_next.min(self.t + tau_l / 6.0);
            }
            let h = t_next - self.t;
            if h <= tol {
                self.t = t_next.max(self.t);
                self.apply_due_commands_watched(watch);
                continue;
            }
            // Coil fraction held at its mid-section value during an RL transient.
            let (frac_sec, frac_end) = if transient {
                let d = self.frac - self.drive;
                (
                    self.drive + d * (-0.5 * h / tau_l).exp(),
                    self.drive + d * (-h / tau_l).exp(),
                )
            } else {
                (self.frac, self.frac)
            };
            let mech_end = self.propagate(self.mech, frac_sec, self.t, h, !transient);

            // State events inside the section.
            let mut g_end = [0.0f64; 4];
            let n_end = if observes {
                let obs_end = self.observe_at(t_next, mech_end, frac_sec, true);
                watch.guards(&obs_end, &mut g_end)
            } else {
                0
            };
            let clamp_active = self.wants_clamp();
            let clamp_end = Self::clamp_guard(mech_end);
            // Roots of every guard that changed sign; several may coincide (the law switches
            // at the very peak the recorder records), and all of them must be handled there.
            let mut roots = [None::<f64>; 4];
            let n = n_prev.min(n_end);
            for (i, root) in roots.iter_mut().enumerate().take(n) {
                if crossed(g_prev[i], g_end[i]) {
                    *root = Some(self.locate(
                        h,
                        frac_sec,
                        |o| {
                            let mut g = [0.0; 4];
                            watch.guards(o, &mut g);
                            g[i]
                        },
                        g_prev[i],
                        g_end[i],
                    ));
                }
            }
            let clamp_root = (clamp_active && crossed(clamp_prev, clamp_end))
                .then(|| self.locate(h, frac_sec, |o| o.v - o.v2, clamp_prev, clamp_end));
            let first = roots
                .iter()
                .flatten()
                .chain(clamp_root.iter())
                .copied()
                .reduce(f64::min);

            match first {
                None => {
                    self.mech = mech_end;
                    self.t = t_next;
                    self.set_frac(frac_end);
                    g_prev = g_end;
                    n_prev = n_end;
                    clamp_prev = Self::clamp_guard(self.mech);
                    self.apply_due_commands_watched(watch);
                }
                Some(s) => {
                    let coincident =
                        |r: &Option<f64>| r.is_some_and(|r| r <= s + COINCIDENT * period);
                    let mech_c = self.propagate_uncached(self.mech, frac_sec, self.t, s);
                    let frac_c = if transient {
                        let d = self.frac - self.drive;
                        self.drive + d * (-s / tau_l).exp()
                    } else {
                        self.frac
                    };
                    self.mech = mech_c;
                    self.t += s;
                    self.set_frac(frac_c);
                    let obs = self.observe();
                    for (i, r) in roots.iter().enumerate() {
                        if coincident(r) {
                            watch.crossed(i, &obs, &mut self.schedule);
                        }
                    }
                    if coincident(&clamp_root) {
                        self.clamp();
                    }
                    self.apply_due_commands_watched(watch);
                    // Re-evaluate the guards here; the crossed ones take the side they
                    // crossed to (at the root their value is rounding noise).
                    let obs = self.observe();
                    n_prev = watch.guards(&obs, &mut g_prev);
                    for (i, r) in roots.iter().enumerate().take(n_prev) {
                        if coincident(r) {
                            g_prev[i] = g_end[i].signum() * g_prev[i].abs().max(f64::MIN_POSITIVE);
                        }
                    }
                    clamp_prev = if coincident(&clamp_root) {
                        0.0
                    } else {
                        Self::clamp_guard(self.mech)
                    };
                }
            }
        }
        self.t = self.t.max(t_end);
    }

    fn set_frac(&mut self, f: f64) {
        let old = self.frac;
        self.frac = if (f - self.drive).abs() <= 1e-5 {
            self.drive
        } else {
            f
        };
        if (old >= 0.5) != (self.frac >= 0.5) {
            self.on_frac_change(old);
        }
    }

    /// Offset `s` in `(0, h]` where `f` crosses zero, by the Illinois variant of regula falsi.
    fn locate(&self, h: f64, frac: f64, f: impl Fn(&Observation) -> f64, f0: f64, f1: f64) -> f64 {
        let tol = EVENT_TOL * self.p.period_on();
        let (mut a, mut b) = (0.0, h);
        let (mut fa, mut fb) = (f0, f1);
        let mut side = 0;
        let eval = |s: f64| {
            let m = self.propagate_uncached(self.mech, frac, self.t, s);
            let o = self.observe_at(self.t + s, m, frac, true);
            f(&o)
        };
        for _ in 0..100 {
            if (b - a) <= tol {
                break;
            }
            let mut s = (a * fb - b * fa) / (fb - fa);
            if !s.is_finite() || s <= a || s >= b {
                s = 0.5 * (a + b);
            }
            let fs = eval(s);
            if fs == 0.0 {
                return s;
            }
            if crossed(fa, fs) {
                b = s;
                fb = fs;
                if side == -1 {
                    fa *= 0.5;
                }
                side = -1;
            } else {
                a = s;
                fa = fs;
                if side == 1 {
                    fb *= 0.5;
                }
                side = 1;
            }
        }
        b
    }
}

/// Sign change from `a` to `b`. A guard sitting exactly at zero has not crossed yet: the
/// crossing is reported when it leaves zero to the other side.
fn crossed(a: f64, b: f64) -> bool {
    (a < 0.0 && b >= 0.0) || (a > 0.0 && b <= 0.0)
}

/// (k, c, m) of one linear section.
type Section = (f64, f64, f64);

/// Section parameters for a coil fraction: the primary's, and the secondary's when the
/// compound model is released.
fn sections(p: &RigParams, mech: Mech, frac: f64) -> (Section, Option<Section>) {
    match (mech, p.compound) {
        (Mech::Attached(_), None) => {
            let (k, c) = p.k_c_at(frac);
            ((k, c, p.mass_kg), None)
        }
        // Clamped: one mass m on both springs, both dampers (3.14).
        (Mech::Attached(_), Some(cp)) => (
            (p.k_on_npm, p.c_on_nspm + cp.c_secondary_nspm, p.mass_kg),
            None,
        ),
        // Released: m−Δm on k−Δk with the rig's damper, Δm on Δk (3.15, 3.16).
        (Mech::Detached(..), Some(cp)) => (
            (p.k_off_npm, p.c_on_nspm, p.mass_kg * (1.0 - cp.mu)),
            Some((p.delta_k(), cp.c_secondary_nspm, p.mass_kg * cp.mu)),
        ),
        (Mech::Detached(..), None) => unreachable!("the simple model never detaches"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::RigParams;
    use std::f64::consts::PI;

    #[test]
    fn passive_free_vibration_is_exact() {
        let p = RigParams::normalised(0.5, 0.0);
        let mut plant = Plant::new(p, Pulse::Impulse { velocity_mps: 1.0 }, 0.0, 1.0);
        plant.advance_to(0.25);
        let o = plant.observe();
        // Quarter period: peak displacement v̇0/ω.
        assert!((o.v - 1.0 / (2.0 * PI)).abs() < 1e-12, "{}", o.v);
        assert!(o.vd.abs() < 1e-12);
    }

    #[test]
    fn scheduled_switch_changes_frequency() {
        let p = RigParams::normalised(0.75, 0.0); // ω_off = ω/2
        let mut plant = Plant::new(p, Pulse::Impulse { velocity_mps: 1.0 }, 0.0, 1.0);
        plant.schedule().at(0.25, 0.0); // off at the peak
        plant.advance_to(0.25 + 0.5); // a quarter period of the off state (T_off = 2)
        let o = plant.observe();
        assert!(o.v.abs() < 1e-10, "{}", o.v);
        // Energy removed at the switch: ½Δk v² (4.6): velocity now ω_off·v_max.
        let vmax = 1.0 / (2.0 * PI);
        assert!((o.vd.abs() - PI * vmax).abs() < 1e-9);
        assert_eq!(plant.stats().switches, 1);
    }

    #[test]
    fn a_repeated_pulse_is_the_superposition_of_single_pulses() {
        // Linear plant (simple model, coils held): the train equals the sum of its pulses.
        let p = RigParams::normalised(0.5, 0.05);
        for pulse in [
            Pulse::Hammer {
                velocity_mps: 0.3,
                width_s: 0.01,
            },
            Pulse::VersedSine {
                amplitude_m: 0.01,
                tau_s: 0.4,
            },
            Pulse::Impulse { velocity_mps: 0.2 },
        ] {
            let mut train = Plant::new(p, pulse.clone(), 0.3, 1.0);
            train.set_repeat(1.5).unwrap();
            let mut first = Plant::new(p, pulse.clone(), 0.3, 1.0);
            let mut second = Plant::new(p, pulse.clone(), 1.8, 1.0);
            for i in 1..=300 {
                let t = i as f64 * 0.01;
                train.advance_to(t);
                first.advance_to(t);
                second.advance_to(t);
                let (a, b, c) = (train.observe(), first.observe(), second.observe());
                let sum = b.z + c.z;
                assert!(
                    (a.z - sum).abs() <= 1e-9 * b.z.abs().max(c.z.abs()).max(1e-6),
                    "{pulse:?} at {t}: train {} vs {sum}",
                    a.z
                );
            }
        }
        let mut p_acc = Plant::new(
            p,
            Pulse::Acceleration {
                shape: crate::pulse::Shape::HalfSine,
                amplitude_mps2: 1.0,
                tau_s: 0.1,
            },
            0.1,
            1.0,
        );
        assert!(p_acc.set_repeat(1.0).is_err(), "the base would keep moving");
        let mut short = Plant::new(
            p,
            Pulse::VersedSine {
                amplitude_m: 0.01,
                tau_s: 0.4,
            },
            0.1,
            1.0,
        );
        assert!(short.set_repeat(0.3).is_err(), "shorter than the pulse");
    }

    #[test]
    fn impulse_after_onset_is_a_velocity_jump() {
        let p = RigParams::normalised(0.5, 0.0);
        let mut plant = Plant::new(p, Pulse::Impulse { velocity_mps: 1.0 }, 0.5, 1.0);
        plant.advance_to(0.5 - 1e-9);
        assert_eq!(plant.observe().vd, 0.0);
        plant.advance_to(0.75);
        let o = plant.observe();
        assert!((o.v - 1.0 / (2.0 * PI)).abs() < 1e-9, "{}", o.v);
    }

    #[test]
    fn hammer_tap_is_recorded_by_the_mass_and_gives_its_velocity() {
        let p = RigParams::normalised(0.5, 0.0); // ω = 2π
        let w = 0.005;
        let pulse = Pulse::Hammer {
            velocity_mps: 1.0,
            width_s: w,
        };
        let mut plant = Plant::new(p, pulse, 0.5, 1.0);
        // The accelerometer sees the force: at mid-contact v̈ = πΔv/(2w) less the spring's
        // tiny share.
        plant.advance_to(0.5 + 0.5 * w);
        let o = plant.observe();
        let peak = PI / (2.0 * w);
        assert!((o.vdd - peak).abs() < 1e-3 * peak, "{} vs {peak}", o.vdd);
        assert_eq!(o.base.accel_mps2, 0.0);
        // After the contact the free vibration is the impulse's, from the pulse's centroid,
        // scaled by the half-sine's spectrum at ω: cos(ωw/2)/(1 − (ωw/π)²).
        let wn = 2.0 * PI;
        let factor = (wn * w / 2.0).cos() / (1.0 - (wn * w / PI).powi(2));
        plant.advance_to(0.5 + 0.5 * w + 0.25);
        let o = plant.observe();
        let want = factor / wn;
        // The force is held linearly over sections of w/256: 1.3e-5 relative (trapezoid).
        assert!((o.v - want).abs() < 3e-5 * want, "{} vs {want}", o.v);
    }

    #[test]
    fn a_watch_that_looks_changes_nothing() {
        // The engine builds no observation for [`NoWatch`]; a watch that is given them all
        // and does nothing with them must see the same plant, bit for bit: through a pulse,
        // a coil switched every 0.7 ms (RL transients), and the compound model's impacts.
        struct Looks;
        impl Watch for Looks {
            fn guards(&self, _: &Observation, _: &mut [f64; 4]) -> usize {
                0
            }
            fn crossed(&mut self, _: usize, _: &Observation, _: &mut Schedule) {}
        }
        let rig = crate::Preset::Nylon12V.params();
        let pulse = Pulse::VersedSine {
            amplitude_m: 1e-3,
            tau_s: 0.025,
        };
        for p in [rig, rig.with_compound_omega(3.0, 0.05)] {
            let mut a = Plant::new(p, pulse.clone(), 0.01, 1.0);
            let mut b = a.clone();
            for i in 1..=2000 {
                let t = i as f64 * 1e-4;
                if i % 7 == 0 {
                    let level = if (i / 7) % 2 == 0 { 1.0 } else { 0.0 };
                    a.schedule().at(t, level);
                    b.schedule().at(t, level);
                }
                a.advance_to(t);
                b.advance_watched(t, &mut Looks);
                assert_eq!(a.observe(), b.observe(), "at {t}");
            }
            assert_eq!(a.stats(), b.stats());
            assert!(a.stats().switches > 100);
            if p.compound.is_some() {
                assert!(a.stats().impacts > 0);
            }
        }
    }

    #[test]
    fn rl_coil_delays_the_stiffness() {
        let mut p = RigParams::normalised(0.5, 0.0);
        p.coil = CoilParams::Rl {
            inductance_h: 0.01,
            resistance_ohm: 1.0,
            supply_v: 1.0,
        };
        let mut plant = Plant::new(p, Pulse::None, 0.0, 1.0);
        plant.schedule().at(0.1, 0.0);
        plant.advance_to(0.1 + 0.01); // one time constant
        let o = plant.observe();
        assert!((o.frac - (-1.0f64).exp()).abs() < 1e-9, "{}", o.frac);
        assert!((o.current_a - (-1.0f64).exp()).abs() < 1e-9);
    }
}
