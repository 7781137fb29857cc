//! The model studies behind `plant-sim sweep`: each function computes one row of a sweep on
//! the exact simulation, with the ideal laws switching at the exact instants.
//!
//! Times are normalised to the high-stiffness period (`T_on = 1 s`, `m = 1 kg`), so `τ/T` is
//! the pulse duration in seconds; ratios are dimensionless, so nothing is lost.

use crate::engine::{Observation, Plant, Schedule, Watch};
use crate::laws::{ResidualForm, residual_switching_function};
use crate::memo::Memo;
use crate::params::{CoilParams, CompoundParams, Preset, RigParams, damping_constant};
use crate::propagator::Propagator;
use crate::pulse::{Pulse, Shape};
use crate::theory;

/// Simple (massless secondary spring) or compound (secondary mass) model.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Model {
    Simple,
    Compound,
}

impl Model {
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "simple" => Some(Model::Simple),
            "compound" => Some(Model::Compound),
            _ => None,
        }
    }
}

/// Tracks what the studies measure, and optionally drives an ideal residual law.
///
/// Guards: 0 = the law's switching function, 1 = `v̇` (extrema of the absolute displacement),
/// 2 = `ż` (extrema of the relative displacement), 3 = jerk (extrema of the acceleration).
#[derive(Debug, Clone)]
pub struct Recorder {
    /// The ideal residual law, its actuation delay (s), and its current decision.
    pub law: Option<(ResidualForm, f64)>,
    law_on: bool,
    /// After this time the law is active (before it, the coil is left alone).
    pub law_from: f64,
    pub max_abs_disp: f64,
    pub max_rel_disp: f64,
    pub max_abs_accel: f64,
    /// Positive peaks of `v` (time, value), located exactly.
    pub positive_peaks: Vec<(f64, f64)>,
    /// Extrema of `v` of either sign (time, value).
    pub extrema: Vec<(f64, f64)>,
    pub law_switches: u64,
    /// Decisions put right by the safety net (0 in a healthy run).
    pub resyncs: u64,
}

impl Recorder {
    pub fn new(law: Option<(ResidualForm, f64)>, initially_on: bool) -> Self {
        Self {
            law,
            law_on: initially_on,
            law_from: 0.0,
            max_abs_disp: 0.0,
            max_rel_disp: 0.0,
            max_abs_accel: 0.0,
            positive_peaks: Vec::new(),
            extrema: Vec::new(),
            law_switches: 0,
            resyncs: 0,
        }
    }

    fn track(&mut self, o: &Observation) {
        self.max_abs_disp = self.max_abs_disp.max(o.v.abs());
        self.max_rel_disp = self.max_rel_disp.max(o.z.abs());
        self.max_abs_accel = self.max_abs_accel.max(o.vdd.abs());
    }
}

fn jerk(o: &Observation) -> f64 {
    // v̈ = −(k z + c ż)/m  ⇒  d v̈/dt = −(k ż + c z̈)/m with z̈ = v̈ − ξ̈
    -(o.k_eff * o.zd + o.c_eff * (o.vdd - o.base.accel_mps2)) / o.m_eff
}

impl Watch for Recorder {
    fn guards(&self, o: &Observation, g: &mut [f64; 4]) -> usize {
        g[0] = match self.law {
            Some((form, _)) if o.t >= self.law_from => {
                residual_switching_function(form, o.v, o.vd, o.vdd)
            }
            // Inactive: a constant guard never crosses.
            _ => 1.0,
        };
        g[1] = o.vd;
        g[2] = o.zd;
        g[3] = jerk(o);
        4
    }

    fn crossed(&mut self, index: usize, o: &Observation, schedule: &mut Schedule) {
        self.track(o);
        match index {
            0 => {
                if let Some((form, delay)) = self.law {
                    // The side the switching function crosses to, from its derivative: a
                    // toggle would turn into the inverted law after one missed crossing.
                    let rising = match form {
                        ResidualForm::DispVel => o.vd * o.vd + o.v * o.vdd,
                        ResidualForm::AccelVel => -(jerk(o) * o.vd + o.vdd * o.vdd),
                        ResidualForm::Inverted => -(o.vd * o.vd + o.v * o.vdd),
                    } > 0.0;
                    if rising != self.law_on {
                        self.law_on = rising;
                        self.law_switches += 1;
                        schedule.at(o.t + delay, if self.law_on { 1.0 } else { 0.0 });
                    }
                }
            }
            1 => {
                self.extrema.push((o.t, o.v));
                if o.v > 0.0 {
                    self.positive_peaks.push((o.t, o.v));
                }
            }
            _ => {}
        }
    }

    fn sample(&mut self, o: &Observation, schedule: &mut Schedule) {
        self.track(o);
        // Safety net: should the law's decision ever disagree clearly with its switching
        // function (a crossing lost between two samples), it is put right here.
        if let Some((form, delay)) = self.law
            && o.t >= self.law_from
        {
            let g = residual_switching_function(form, o.v, o.vd, o.vdd);
            let scale = match form {
                ResidualForm::AccelVel => (o.vdd * o.vd).abs() + (o.vd * o.vd * o.k_eff / o.m_eff),
                _ => (o.v * o.vd).abs() + o.vd * o.vd * (o.m_eff / o.k_eff).sqrt(),
            };
            let want = g >= 0.0;
            if want != self.law_on && g.abs() > 1e-3 * scale {
                self.law_on = want;
                self.law_switches += 1;
                self.resyncs += 1;
                schedule.at(o.t + delay, if want { 1.0 } else { 0.0 });
            }
        }
    }
}

fn run(plant: &mut Plant, rec: &mut Recorder, t_end: f64, h: f64) {
    plant.set_max_section(h);
    rec.track(&plant.observe());
    plant.advance_watched(t_end, rec);
    rec.track(&plant.observe());
}

// ---------------------------------------------------------------------------------------
// SRS

/// One point of a passive SDOF shock response spectrum.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SrsPoint {
    pub tau_hat: f64,
    /// Max |response| while the pulse acts, normalised by the pulse amplitude.
    pub primary: f64,
    /// Max |response| after the pulse.
    pub residual: f64,
    pub maximax: f64,
}

/// Passive SDOF SRS of a unit pulse (figs 2.5-2.9): the pulse is the base excitation and the
/// response its absolute counterpart (Table 2.1: base acceleration → absolute acceleration,
/// which obeys the same equation 2.15 as base displacement → absolute displacement).
pub fn srs_point(shape: Shape, tau_hat: f64, zeta: f64) -> SrsPoint {
    let p = RigParams::normalised(0.0, zeta);
    let pulse = Pulse::Acceleration {
        shape,
        amplitude_mps2: 1.0,
        tau_s: tau_hat,
    };
    let mut plant = Plant::new(p, pulse, 0.0, 1.0);
    let h = (tau_hat / 4000.0).min(1.0 / 4000.0);
    let mut during = Recorder::new(None, true);
    run(&mut plant, &mut during, tau_hat, h);
    // One and a half periods after the pulse hold the largest residual excursion (the
    // free vibration decays from there).
    let mut after = Recorder::new(None, true);
    plant.set_max_section(h.max(1.0 / 4000.0));
    plant.advance_watched(tau_hat + 1.5, &mut after);
    let primary = during.max_abs_accel;
    let residual = after.max_abs_accel;
    SrsPoint {
        tau_hat,
        primary,
        residual,
        maximax: primary.max(residual),
    }
}

// ---------------------------------------------------------------------------------------
// Shock stage

/// Damping of a shock study: one ζ with a fixed damper (3.3.4), or a preset's ζ_on/ζ_off.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Damping {
    Fixed(f64),
    Preset(Preset),
}

/// One point of the shock-stage study (figs 3.6-3.10, 3.22-3.25).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShockPoint {
    pub tau_hat: f64,
    pub sigma: f64,
    /// `Δ1 = Δt1/τ`
    pub delay1: f64,
    /// `Δ2 = Δt2/τ`
    pub delay2: f64,
    /// Switched over passive maximax of the absolute displacement.
    pub abs_disp_ratio: f64,
    pub rel_disp_ratio: f64,
    pub abs_accel_ratio: f64,
    /// Normalised maximax responses of the switched rig (3.3.2): `v_m`, `v_rel`, `v̈_m`.
    pub switched: [f64; 3],
    /// The same for the passive rig (coils held on).
    pub passive: [f64; 3],
}

/// The normalised rig of a shock study.
pub fn shock_rig(model: Model, sigma: f64, omega: f64, damping: Damping) -> RigParams {
    let w = 2.0 * std::f64::consts::PI;
    let mut p = match damping {
        Damping::Fixed(z) => RigParams::normalised(sigma, z),
        Damping::Preset(pr) => {
            let (z_off, z_on) = pr.damping_ratios();
            let k = w * w;
            let s = pr.params().sigma();
            RigParams {
                mass_kg: 1.0,
                k_on_npm: k,
                k_off_npm: k * (1.0 - s),
                c_on_nspm: damping_constant(z_on, k, 1.0),
                c_off_nspm: damping_constant(z_off, k * (1.0 - s), 1.0),
                coil: crate::params::CoilParams::Ideal,
                compound: None,
            }
        }
    };
    if model == Model::Compound {
        // The damper stays on the primary mass (3.4.4); the secondary is undamped.
        p = p.with_compound_omega(omega, 0.0);
    }
    p
}

/// Maximax responses (normalised as in 3.3.2) of one shock run: in closed form for the
/// simple model, on the event-located simulation for the compound one (its masses part and
/// meet at instants that are roots of transcendental equations).
fn shock_run(p: RigParams, tau_hat: f64, schedule: Option<(f64, f64)>) -> [f64; 3] {
    let pulse = Pulse::VersedSine {
        amplitude_m: 1.0,
        tau_s: tau_hat,
    };
    let (xi_c, xi_dd_c) = (pulse.peak_disp(), pulse.peak_accel());
    if p.compound.is_none() {
        let [v, z, a] = crate::closed_form::simple_shock_maximax(&p, 1.0, tau_hat, schedule);
        return [v / xi_c, z / xi_c, a / xi_dd_c];
    }
    let mut plant = Plant::new(p, pulse, 0.0, 1.0);
    let mut t_end = tau_hat + 3.0 * p.period_off().max(p.period_on());
    if let Some((off, on)) = schedule {
        plant.schedule().at(off, 0.0);
        plant.schedule().at(on, 1.0);
        t_end += on;
    }
    let h = (tau_hat / 2000.0).min(1.0 / 2000.0);
    let mut rec = Recorder::new(None, true);
    run(&mut plant, &mut rec, t_end, h);
    // Compound: the masses reconnect at their next coincidence, which may come late; the
    // residual maximax needs a full period of the reconnected rig.
    let mut guard = 0;
    while !plant.observe().attached && guard < 50 {
        let t = plant.time() + 1.0;
        plant.advance_watched(t, &mut rec);
        guard += 1;
    }
    if guard > 0 {
        let t = plant.time() + 1.5;
        plant.advance_watched(t, &mut rec);
    }
    [
        rec.max_abs_disp / xi_c,
        rec.max_rel_disp / xi_c,
        rec.max_abs_accel / xi_dd_c,
    ]
}

/// Shock stage with the ideal schedule (3.3): off at `Δ1·τ`, on at `τ + Δ2·τ`, versed-sine
/// base displacement (3.2), against the passive rig held on.
pub fn shock_point(
    model: Model,
    sigma: f64,
    tau_hat: f64,
    delay1: f64,
    delay2: f64,
    omega: f64,
    damping: Damping,
) -> ShockPoint {
    let p = shock_rig(model, sigma, omega, damping);
    let passive = shock_run(p, tau_hat, None);
    let switched = shock_run(
        p,
        tau_hat,
        Some((delay1 * tau_hat, tau_hat * (1.0 + delay2))),
    );
    ShockPoint {
        tau_hat,
        sigma: p.sigma(),
        delay1,
        delay2,
        abs_disp_ratio: switched[0] / passive[0],
        rel_disp_ratio: switched[1] / passive[1],
        abs_accel_ratio: switched[2] / passive[2],
        switched,
        passive,
    }
}

// ---------------------------------------------------------------------------------------
// Residual law

/// One point of the residual-law study (figs 4.11, 4.13, 4.20).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ResidualPoint {
    pub sigma: f64,
    pub zeta: f64,
    /// Amplitude ratio between successive positive peaks (geometric mean).
    pub decay_ratio_per_cycle: f64,
    /// Damping ratio from that decay by (4.11, 4.13): the total, passive damping included.
    pub zeta_eq: f64,
    /// Theory: (4.13) for the simple model plus ζ (fig. 4.13's light-damping asymptote);
    /// from the impact energy (4.38) for the compound model.
    pub zeta_eq_theory: f64,
    /// Positive peaks used.
    pub peaks: usize,
}

/// The normalised rig of a residual study. Compound: the same ζ for the primary and the
/// secondary system (4.3.2).
pub fn residual_rig(model: Model, sigma: f64, zeta: f64, omega: f64) -> RigParams {
    let mut p = RigParams::normalised(sigma, zeta);
    if model == Model::Compound {
        let mu = theory::mu_for_omega(sigma, omega);
        let (m, k, dk) = (p.mass_kg, p.k_on_npm, p.delta_k());
        let c_p = damping_constant(zeta, k - dk, m * (1.0 - mu));
        let c_s = damping_constant(zeta, dk, m * mu);
        p.c_on_nspm = c_p;
        p.c_off_nspm = c_p;
        p.compound = Some(CompoundParams {
            mu,
            c_secondary_nspm: c_s,
        });
    }
    p
}

/// Free vibration after an impulse under the ideal on-off law with actuation delay `delay`
/// (s, i.e. in units of T_on). Returns the recorder after `cycles` mean periods.
pub fn residual_run(p: RigParams, form: ResidualForm, delay: f64, cycles: f64) -> Recorder {
    let mut plant = Plant::new(p, Pulse::Impulse { velocity_mps: 1.0 }, 0.0, 1.0);
    let mut rec = Recorder::new(Some((form, delay)), true);
    let t_end = cycles * p.mean_period();
    run(&mut plant, &mut rec, t_end, 1.0 / 2000.0);
    rec
}

fn decay_from_peaks(peaks: &[(f64, f64)]) -> Option<f64> {
    // Peaks below 1e-9 of the first are numerical dust (the optimum compound rig stops).
    let first = peaks.first()?.1;
    let used: Vec<f64> = peaks
        .iter()
        .map(|p| p.1)
        .take_while(|&v| v > 1e-9 * first)
        .collect();
    if used.len() < 2 {
        return None;
    }
    Some((used[used.len() - 1] / used[0]).powf(1.0 / (used.len() - 1) as f64))
}

pub fn residual_point(model: Model, sigma: f64, zeta: f64, omega: f64) -> ResidualPoint {
    let p = residual_rig(model, sigma, zeta, omega);
    let rec = residual_run(p, ResidualForm::DispVel, 0.0, 8.0);
    let peaks = &rec.positive_peaks;
    let ratio = decay_from_peaks(peaks).unwrap_or(0.0);
    let zeta_eq = if ratio > 0.0 {
        theory::equivalent_damping_4_13(-ratio.ln())
    } else {
        1.0 // stopped within one cycle: no oscillation left (the optimum of 4.41, 4.42)
    };
    let zeta_eq_theory = match model {
        Model::Simple => theory::zeta_total_light_damping(zeta, sigma),
        Model::Compound => {
            // Two impacts per cycle, each keeping (1 − E_d) of the energy: the amplitude
            // ratio per cycle is (1 − E_d).
            let keep = 1.0 - theory::impact_energy_dissipated_pct(omega, sigma) / 100.0;
            if keep <= 1e-12 {
                1.0
            } else {
                zeta + theory::equivalent_damping_4_13(-keep.ln())
            }
        }
    };
    ResidualPoint {
        sigma,
        zeta,
        decay_ratio_per_cycle: ratio,
        zeta_eq,
        zeta_eq_theory,
        peaks: peaks.len(),
    }
}

// ---------------------------------------------------------------------------------------
// Impact

/// One point of the impact study (eq. 4.38, figs 4.18-4.21).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImpactPoint {
    pub omega: f64,
    pub sigma: f64,
    pub mu: f64,
    /// Energy dissipated by the first impact, % of the energy before it (simulated).
    pub energy_dissipated_pct: f64,
    /// (4.38)
    pub energy_dissipated_pct_theory: f64,
    /// Peak |v| of the primary after the first impact, relative to the release amplitude.
    pub amplitude_after: f64,
}

struct ReconnectAtZero {
    released: bool,
}

impl Watch for ReconnectAtZero {
    fn guards(&self, o: &Observation, g: &mut [f64; 4]) -> usize {
        g[0] = if self.released { o.v } else { 1.0 };
        1
    }
    fn crossed(&mut self, _: usize, o: &Observation, s: &mut Schedule) {
        // The law reconnects when the primary passes its equilibrium (4.29).
        self.released = false;
        s.at(o.t, 1.0);
    }
}

/// Releases the compound rig at its maximum displacement and reconnects when the primary
/// passes zero (4.22-4.32); the clamp happens when the masses coincide.
pub fn impact_point(omega: f64, sigma: f64) -> ImpactPoint {
    let p = RigParams::normalised(sigma, 0.0).with_compound_omega(omega, 0.0);
    let mu = p.compound.expect("compound").mu;
    let mut plant = Plant::new(p, Pulse::None, 0.0, 1.0);
    plant.set_state(1.0, 0.0);
    let e0 = plant.observe().energy;
    plant.schedule().at(0.0, 0.0);
    plant.set_max_section(1.0 / (4000.0 * omega.max(1.0)));
    let mut w = ReconnectAtZero { released: true };
    let mut t = 0.0;
    while plant.stats().impacts == 0 && t < 20.0 {
        t += 0.25;
        plant.advance_watched(t, &mut w);
    }
    let pct = if plant.stats().impacts > 0 {
        100.0 * plant.stats().impact_energy_j / e0
    } else {
        f64::NAN
    };
    // Free vibration of the clamped rig afterwards: amplitude from its energy.
    let e_after = plant.observe().energy;
    ImpactPoint {
        omega,
        sigma,
        mu,
        energy_dissipated_pct: pct,
        energy_dissipated_pct_theory: theory::impact_energy_dissipated_pct(omega, sigma),
        amplitude_after: (e_after / e0).max(0.0).sqrt(),
    }
}

// ---------------------------------------------------------------------------------------
// Delay stability

/// Amplitude ratio per cycle of the undamped simple rig under the on-off law (4.3) when
/// every switch is applied `delay_over_tm · T_m` late (App. D). Measured once the motion has
/// settled into its self-similar pattern (cycles 3 to 8).
pub fn delayed_decay_ratio(sigma: f64, delay_over_tm: f64) -> f64 {
    let p = RigParams::normalised(sigma, 0.0);
    let rec = residual_run(
        p,
        ResidualForm::DispVel,
        delay_over_tm * p.mean_period(),
        9.0,
    );
    let peaks = &rec.positive_peaks;
    if peaks.len() < 6 {
        return f64::NAN;
    }
    let a = peaks[2].1;
    let b = peaks[peaks.len() - 1].1;
    (b / a).powf(1.0 / (peaks.len() - 3) as f64)
}

/// Rigs whose studies are kept ([`Memo`]).
const MEMO_ENTRIES: usize = 1024;

/// Words of [`rig_key`].
const RIG_KEY: usize = 12;

/// The bits of every field of a rig, for [`Memo`]: the mass, stiffnesses and dampers, the
/// coil (a tag, then L, R and the supply, zero for an ideal one) and the compound model (a
/// tag, then μ and the secondary's damper).
fn rig_key(p: &RigParams) -> [u64; RIG_KEY] {
    let (coil, l, r, v) = match p.coil {
        CoilParams::Ideal => (0, 0.0, 0.0, 0.0),
        CoilParams::Rl {
            inductance_h,
            resistance_ohm,
            supply_v,
        } => (1, inductance_h, resistance_ohm, supply_v),
    };
    let (compound, mu, c2) = p
        .compound
        .map_or((0, 0.0, 0.0), |c| (1, c.mu, c.c_secondary_nspm));
    [
        p.mass_kg.to_bits(),
        p.k_on_npm.to_bits(),
        p.k_off_npm.to_bits(),
        p.c_on_nspm.to_bits(),
        p.c_off_nspm.to_bits(),
        coil,
        l.to_bits(),
        r.to_bits(),
        v.to_bits(),
        compound,
        mu.to_bits(),
        c2.to_bits(),
    ]
}

/// The largest delay (fraction of `T_m`) for which the on-off law still removes energy:
/// the amplitude ratio per cycle reaches 1 (fig. E2). Bisection to 1e-5 T_m, once per σ
/// and process ([`Memo`]).
pub fn max_stable_delay_over_tm(sigma: f64) -> f64 {
    static KNOWN: Memo<1, MEMO_ENTRIES> = Memo::new();
    KNOWN.get_or([sigma.to_bits()], || bisect_stable_delay(sigma))
}

fn bisect_stable_delay(sigma: f64) -> f64 {
    let (mut lo, mut hi) = (0.0, 0.25);
    if delayed_decay_ratio(sigma, hi) < 1.0 {
        return hi;
    }
    while hi - lo > 1e-5 {
        let mid = 0.5 * (lo + hi);
        if delayed_decay_ratio(sigma, mid) < 1.0 {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

// ---------------------------------------------------------------------------------------
// Sustained base forcing (beyond the thesis: it studies shock and free vibration)

/// Steady-state amplitude of the relative displacement of the passive simple rig (coils
/// `on` or off) under the base acceleration `A sin ωt`: from `m z̈ + c ż + k z = −m ξ̈`,
/// `|z| = m A / √((k − m ω²)² + (c ω)²)`, m.
pub fn passive_amplitude(p: &RigParams, on: bool, f_hz: f64, accel_mps2: f64) -> f64 {
    let (k, c) = p.k_c(on);
    let w = 2.0 * std::f64::consts::PI * f_hz;
    let m = p.mass_kg;
    m * accel_mps2 / ((k - m * w * w).powi(2) + (c * w).powi(2)).sqrt()
}

/// Steady-state amplitude of the relative displacement of the simple rig switched by the
/// on-off law (4.3) on the exact relative state, without delay, under `A sin ωt`, m.
///
/// The switched rig is piecewise linear with both switching surfaces (`z = 0`, `ż = 0`)
/// through the origin, so its response is homogeneous in `A`: the ratio to the passive
/// response depends on the frequency only. Simulated with the exact propagator of each
/// section, the law decided every `1/(400 f_max)` (as a controller sampling at 7-20 kHz
/// would), from rest until the slowest section has settled (`6/(ζ ω)`, at least 40 forcing
/// cycles); the amplitude is the largest `|z|` over the last 10 cycles.
pub fn switched_amplitude(p: &RigParams, f_hz: f64, accel_mps2: f64) -> f64 {
    // NaN for a frequency that is not one (and so at most 200 forcing cycles of 400 steps).
    if !(f_hz.is_finite() && f_hz > 0.0) {
        return f64::NAN;
    }
    let w = 2.0 * std::f64::consts::PI * f_hz;
    let h = 1.0 / (400.0 * f_hz.max(p.f_on_hz()));
    let zeta_min = p.zeta_on().min(p.zeta_off()).max(1e-3);
    let settle = (6.0 / (zeta_min * p.omega_off())).min(200.0 / f_hz);
    let cycles = (settle * f_hz).max(40.0).ceil();
    let n = (cycles / f_hz / h).ceil() as usize;
    let watch_from = n.saturating_sub((10.0 / f_hz / h) as usize);
    let props = [false, true].map(|on| {
        let (k, c) = p.k_c(on);
        Propagator::new(k, c, p.mass_kg, h)
    });
    let mut x = nalgebra::Vector2::zeros();
    let mut amp: f64 = 0.0;
    for i in 0..n {
        let (t0, t1) = (i as f64 * h, (i + 1) as f64 * h);
        let (u0, u1) = (accel_mps2 * (w * t0).sin(), accel_mps2 * (w * t1).sin());
        let on = crate::laws::residual_law(ResidualForm::DispVel, x[0], x[1], 0.0);
        x = props[on as usize].step(x, u0, u1);
        if i >= watch_from {
            amp = amp.max(x[0].abs());
        }
    }
    amp
}

/// The switched rig's response over the passive stiff rig's at `f_hz` (amplitude-free, see
/// [`switched_amplitude`]): below 1 the law helps, above 1 it makes the rig worse.
pub fn switching_gain(p: &RigParams, f_hz: f64) -> f64 {
    switched_amplitude(p, f_hz, 1.0) / passive_amplitude(p, true, f_hz, 1.0)
}

/// The lowest frequency above which the on-off law never makes the simple rig worse than
/// held stiff under a sine base acceleration, Hz: the switched rig's mean resonance lies
/// between `f_off` and `f_on` (4.6), so below it switching raises the response towards the
/// soft rig's resonance; above, it adds the law's damping to the stiff rig's.
///
/// Found by a scan from `0.8 f_off` to `1.5 f_on` (24 geometric steps) for the highest
/// frequency where the gain exceeds 1, then bisection to 0.1 %. Costs about 5 ms, once per
/// rig and process ([`Memo`]).
pub fn switching_crossover_hz(p: &RigParams) -> f64 {
    static KNOWN: Memo<RIG_KEY, MEMO_ENTRIES> = Memo::new();
    KNOWN.get_or(rig_key(p), || scan_crossover_hz(p))
}

fn scan_crossover_hz(p: &RigParams) -> f64 {
    let (lo, hi) = (0.8 * p.omega_off(), 1.5 * p.omega_on());
    let (lo, hi) = (lo / std::f64::consts::TAU, hi / std::f64::consts::TAU);
    const N: usize = 24;
    let f_at = |i: usize| lo * (hi / lo).powf(i as f64 / N as f64);
    let Some(last_worse) = (0..=N).rev().find(|&i| switching_gain(p, f_at(i)) > 1.0) else {
        return lo;
    };
    if last_worse == N {
        return hi;
    }
    let (mut a, mut b) = (f_at(last_worse), f_at(last_worse + 1));
    while b / a - 1.0 > 1e-3 {
        let mid = (a * b).sqrt();
        if switching_gain(p, mid) > 1.0 {
            a = mid;
        } else {
            b = mid;
        }
    }
    b
}

/// The frequency above `f_on` where the law's benefit under a sine forcing falls to
/// `1 − gain` (the switched response reaches `gain` times the stiff rig's), Hz: far above
/// the resonances both states follow the base alike and switching gains nothing, while the
/// real law, switching four times a period with a minimum dwell, hysteresis and a delay,
/// loses the last few percent. Scan from `f_on` to `8 f_on`, then bisection to 0.1 %, once
/// per rig, gain and process ([`Memo`]).
pub fn switching_upper_hz(p: &RigParams, gain: f64) -> f64 {
    static KNOWN: Memo<{ RIG_KEY + 1 }, MEMO_ENTRIES> = Memo::new();
    let mut key = [0; RIG_KEY + 1];
    key[..RIG_KEY].copy_from_slice(&rig_key(p));
    key[RIG_KEY] = gain.to_bits();
    KNOWN.get_or(key, || scan_upper_hz(p, gain))
}

fn scan_upper_hz(p: &RigParams, gain: f64) -> f64 {
    let f_on = p.f_on_hz();
    const N: usize = 24;
    let f_at = |i: usize| f_on * 8f64.powf(i as f64 / N as f64);
    let Some(first) = (0..=N).find(|&i| switching_gain(p, f_at(i)) >= gain) else {
        return f_at(N);
    };
    if first == 0 {
        return f_on;
    }
    let (mut a, mut b) = (f_at(first - 1), f_at(first));
    while b / a - 1.0 > 1e-3 {
        let mid = (a * b).sqrt();
        if switching_gain(p, mid) < gain {
            a = mid;
        } else {
            b = mid;
        }
    }
    a
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_kept_study_is_the_computation_bit_for_bit() {
        let p = Preset::Nylon12V.params();
        for _ in 0..2 {
            assert_eq!(
                max_stable_delay_over_tm(0.484).to_bits(),
                bisect_stable_delay(0.484).to_bits()
            );
            assert_eq!(
                switching_crossover_hz(&p).to_bits(),
                scan_crossover_hz(&p).to_bits()
            );
            assert_eq!(
                switching_upper_hz(&p, 0.97).to_bits(),
                scan_upper_hz(&p, 0.97).to_bits()
            );
        }
        // Another rig is another entry, not the first one's value.
        let q = Preset::Titanium18V.params();
        assert_eq!(
            switching_crossover_hz(&q).to_bits(),
            scan_crossover_hz(&q).to_bits()
        );
        assert_ne!(switching_crossover_hz(&q), switching_crossover_hz(&p));
        assert_ne!(rig_key(&p), rig_key(&p.with_compound_omega(3.0, 0.05)));
    }

    #[test]
    fn srs_matches_closed_forms_and_reference_table() {
        // shock-analysis-references §3 (undamped): primary / residual / maximax.
        let table = [
            (Shape::HalfSine, 0.2, 0.4529, 0.7705, 0.7705),
            (Shape::HalfSine, 0.8, 1.7683, 1.6595, 1.7683),
            (Shape::HalfSine, 2.0, 1.2681, 0.5333, 1.2681),
            (Shape::VersedSine, 0.5, 1.3333, 1.3333, 1.3333),
            (
                Shape::VersedSine,
                1.0,
                1.7051,
                std::f64::consts::FRAC_PI_2,
                1.7051,
            ),
            (Shape::VersedSine, 1.5, 1.5625, 0.8000, 1.5625),
            (Shape::Rectangular, 0.1, 0.1910, 0.6180, 0.6180),
            (Shape::Rectangular, 0.8, 2.0000, 1.1756, 2.0000),
        ];
        for (shape, r, pri, res, mm) in table {
            let pt = srs_point(shape, r, 0.0);
            assert!(
                (pt.primary - pri).abs() < 1e-3,
                "{shape:?} r={r}: primary {}",
                pt.primary
            );
            assert!(
                (pt.residual - res).abs() < 1e-3,
                "{shape:?} r={r}: residual {}",
                pt.residual
            );
            assert!(
                (pt.maximax - mm).abs() < 1e-3,
                "{shape:?} r={r}: maximax {}",
                pt.maximax
            );
            // and the residual closed form itself
            let closed = theory::srs_residual_undamped(shape, r);
            assert!((pt.residual - closed).abs() < 1e-4, "{shape:?} r={r}");
        }
    }

    #[test]
    fn srs_damped_maximax_peaks() {
        // §3: ζ = 0.05 maximax peaks: half-sine 1.6516 @ 0.825, versed sine 1.5957 @ 1.02.
        let hs = srs_point(Shape::HalfSine, 0.825, 0.05).maximax;
        let vs = srs_point(Shape::VersedSine, 1.02, 0.05).maximax;
        assert!((hs - 1.6516).abs() < 1e-3, "{hs}");
        assert!((vs - 1.5957).abs() < 1e-3, "{vs}");
    }

    #[test]
    fn shock_stage_reduces_short_pulses_and_amplifies_long_ones() {
        // Fig. 3.6: σ = 0.5, τ/T = 0.25 lowers the absolute displacement by about 40 %.
        let pt = shock_point(Model::Simple, 0.5, 0.25, 0.0, 0.0, 0.0, Damping::Fixed(0.0));
        assert!(
            (pt.abs_disp_ratio - 0.60).abs() < 0.05,
            "abs disp ratio {}",
            pt.abs_disp_ratio
        );
        assert!(pt.abs_accel_ratio < 0.7, "{}", pt.abs_accel_ratio);
        // τ/T = 2: a moderate σ amplifies it.
        let long = shock_point(Model::Simple, 0.5, 2.0, 0.0, 0.0, 0.0, Damping::Fixed(0.0));
        assert!(long.abs_disp_ratio > 1.0, "{}", long.abs_disp_ratio);
        // Zero σ changes nothing.
        let none = shock_point(Model::Simple, 0.0, 0.25, 0.0, 0.0, 0.0, Damping::Fixed(0.0));
        assert!((none.abs_disp_ratio - 1.0).abs() < 1e-9);
    }

    #[test]
    fn residual_law_decays_by_one_minus_sigma() {
        for sigma in [0.2, 0.5, 0.8] {
            let pt = residual_point(Model::Simple, sigma, 0.0, 0.0);
            assert!(
                (pt.decay_ratio_per_cycle - (1.0 - sigma)).abs() < 1e-6,
                "σ={sigma}: {}",
                pt.decay_ratio_per_cycle
            );
            assert!((pt.zeta_eq - theory::zeta_eq(sigma)).abs() < 1e-3);
            assert!((pt.zeta_eq - pt.zeta_eq_theory).abs() < 1e-3);
        }
    }

    #[test]
    fn residual_law_with_light_damping_tends_to_zeta_plus_sigma_over_2pi() {
        // Fig. 4.13: for small σ and light damping, ζ_eq ≈ ζ + σ/2π.
        let (sigma, zeta) = (0.1, 0.01);
        let pt = residual_point(Model::Simple, sigma, zeta, 0.0);
        let asym = zeta + theory::zeta_eq_asymptote(sigma);
        assert!(
            (pt.zeta_eq - asym).abs() < 0.1 * asym,
            "{} vs {asym}",
            pt.zeta_eq
        );
    }

    #[test]
    fn impact_energy_matches_4_38() {
        for (omega, sigma) in [(3.0, 0.5), (3.0, 0.3), (5.0, 0.6), (7.0, 0.8), (7.0, 0.875)] {
            let pt = impact_point(omega, sigma);
            assert!(
                (pt.energy_dissipated_pct - pt.energy_dissipated_pct_theory).abs() < 1e-4,
                "Ω={omega} σ={sigma}: {} vs {}",
                pt.energy_dissipated_pct,
                pt.energy_dissipated_pct_theory
            );
        }
        // App. E: Ω = 3, μ = 0.25, σ = 0.75: the first impact stops the motion.
        let opt = impact_point(3.0, 0.75);
        assert!((opt.mu - 0.25).abs() < 1e-12);
        assert!((opt.energy_dissipated_pct - 100.0).abs() < 1e-4);
        assert!(opt.amplitude_after < 1e-3);
    }

    #[test]
    fn compound_residual_optimum_stops_in_one_impact() {
        let pt = residual_point(Model::Compound, 0.75, 0.0, 3.0);
        assert_eq!(pt.zeta_eq, 1.0);
        let pt = residual_point(Model::Compound, 0.5, 0.0, 3.0);
        assert!((pt.zeta_eq - pt.zeta_eq_theory).abs() < 1e-3, "{pt:?}");
    }
}

#[cfg(test)]
mod delay_tests {
    use super::*;

    #[test]
    fn delay_stability_limit() {
        // Fig. E2 gives 0.1176 T_m for σ = 0.5. With the delay on both switches the exact
        // simulation (and an independent fixed-step RK4 check) puts the neutral point at
        // 0.1084 T_m; at 0.1176 T_m the amplitude grows 4 % per half cycle. See docs/physics.md.
        let limit = max_stable_delay_over_tm(0.5);
        assert!((limit - 0.1084).abs() < 5e-4, "{limit}");
        assert!(delayed_decay_ratio(0.5, 0.0) < 0.5 + 1e-9);
        assert!(delayed_decay_ratio(0.5, limit - 0.005) < 1.0);
        assert!(delayed_decay_ratio(0.5, limit + 0.005) > 1.0);
        assert!(delayed_decay_ratio(0.5, 0.1176) > 1.05);
        // As σ increases, smaller delays are permitted (App. D).
        let (a, b) = (max_stable_delay_over_tm(0.2), max_stable_delay_over_tm(0.8));
        assert!(a > limit && limit > b, "{a} {limit} {b}");
    }
}

#[cfg(test)]
mod regression_tests {
    use super::*;

    #[test]
    fn heavy_damping_in_the_off_state_never_inverts_the_law() {
        // ζ_off = ζ/√(1−σ) = 0.5 here: once, a lost crossing turned the ideal law into its
        // inverse (E4) and the amplitude grew ×5 per cycle.
        for sigma in [0.94, 0.96, 0.9600000000000001, 0.98] {
            let pt = residual_point(Model::Simple, sigma, 0.1, 0.0);
            assert!(pt.decay_ratio_per_cycle < 0.02, "σ={sigma}: {pt:?}");
            assert!(pt.zeta_eq > pt.zeta_eq_theory * 0.9, "σ={sigma}: {pt:?}");
        }
    }
    #[test]
    fn the_switched_rig_is_homogeneous_and_the_passive_one_is_its_closed_form() {
        let p = Preset::Nylon12V.params();
        // Passive: the closed form against the exact propagator driven to steady state.
        let f = 20.0;
        let (k, c) = p.k_c(true);
        let h = 1.0 / (400.0 * f);
        let prop = Propagator::new(k, c, p.mass_kg, h);
        let w = std::f64::consts::TAU * f;
        let mut x = nalgebra::Vector2::zeros();
        let mut amp: f64 = 0.0;
        for i in 0..(400 * 200) {
            let t = i as f64 * h;
            x = prop.step(x, 0.6 * (w * t).sin(), 0.6 * (w * (t + h)).sin());
            if i > 400 * 190 {
                amp = amp.max(x[0].abs());
            }
        }
        let closed = passive_amplitude(&p, true, f, 0.6);
        assert!((amp / closed - 1.0).abs() < 1e-3, "{amp} vs {closed}");
        // The switched rig scales with the amplitude (switching surfaces through the origin).
        let a1 = switched_amplitude(&p, 17.75, 0.2);
        let a2 = switched_amplitude(&p, 17.75, 0.6);
        assert!((a2 / a1 - 3.0).abs() < 1e-6, "{a1} {a2}");
    }

    #[test]
    fn switching_helps_above_the_crossover_and_hurts_below_it() {
        for preset in Preset::ALL {
            let p = preset.params();
            let fx = switching_crossover_hz(&p);
            let (f_off, f_on) = (p.omega_off() / std::f64::consts::TAU, p.f_on_hz());
            // Between the two resonances, above the mean one (4.6).
            let f_m = 1.0 / p.mean_period();
            assert!(fx > f_m && fx < f_on, "{preset:?}: {fx} vs {f_m}..{f_on}");
            assert!(switching_gain(&p, 0.97 * fx) > 1.0, "{preset:?}");
            for r in [1.01, 1.1, 1.5, 2.5] {
                assert!(switching_gain(&p, r * fx) < 1.0, "{preset:?} at {r} fx");
            }
            // At the soft rig's resonance the law is worse than stiff (1.34-1.82×), at the
            // stiff rig's resonance better (0.19-0.51×).
            assert!(switching_gain(&p, f_off) > 1.3, "{preset:?}");
            assert!(switching_gain(&p, f_on) < 0.55, "{preset:?}");
            // The benefit fades above f_on: 10 % left at 1.7-1.9 f_on.
            let fu = switching_upper_hz(&p, 0.9);
            assert!(fu > 1.5 * f_on && fu < 2.2 * f_on, "{preset:?}: {fu}");
            assert!(switching_gain(&p, 0.99 * fu) < 0.9 && switching_gain(&p, 1.01 * fu) > 0.9);
        }
    }
}
