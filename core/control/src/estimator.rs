//! Estimation of the mass's motion from the two accelerometers.
//!
//! - [`LeakyIntegrator`]: the rig's analogue approach, integration with a high-pass corner so
//!   offsets and noise cannot make it drift away; it is what the `ẍ·ẋ` form of the law (6.3)
//!   was designed around (one integration).
//! - [`Observer`]: a steady-state Kalman filter on the rig model with the known piecewise
//!   stiffness. In relative coordinates the mass accelerometer measures the spring and damper
//!   force, `v̈ = −(k z + c ż)/m`, so the relative displacement is observed directly rather
//!   than integrated twice: no drift, and far less noise than double integration.
//!
//! Everything here is allocation-free after construction.

use nalgebra::{Matrix2, Matrix3, RowVector2, RowVector3, Vector2, Vector3};
use rig_model::RigParams;
use rig_model::propagator::Propagator;

use crate::config::{Config, EstimatorKind};
use crate::monitor::energy;

/// Largest gap over which the estimate is carried on by prediction; beyond it is reset.
const MAX_PREDICTED_GAP: u64 = 1000;

/// The discrete pole `e^(−ω_c·dt)` of a first-order section with corner `corner_hz`.
fn pole(corner_hz: f64, dt: f64) -> f64 {
    (-2.0 * std::f64::consts::PI * corner_hz * dt).exp()
}

/// First-order leaky integrator `y' = x − ω_c y`, discretised with the trapezoidal rule.
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
pub struct LeakyIntegrator {
    leak: f64,
    half_dt: f64,
    y: f64,
    x_prev: f64,
}

impl LeakyIntegrator {
    pub fn new(corner_hz: f64, dt: f64) -> Self {
        Self {
            leak: pole(corner_hz, dt),
            half_dt: 0.5 * dt,
            y: 0.0,
            x_prev: 0.0,
        }
    }

    #[inline]
    pub fn step(&mut self, x: f64) -> f64 {
        self.y = self.leak * self.y + self.half_dt * (x + self.x_prev);
        self.x_prev = x;
        self.y
    }

    pub fn value(&self) -> f64 {
        self.y
    }

    /// The integral is `y` from now on.
    pub fn set(&mut self, y: f64) {
        self.y = y;
    }

    pub fn reset(&mut self) {
        self.y = 0.0;
        self.x_prev = 0.0;
    }
}

/// First-order high-pass `y' = x' − ω_c y` (the AC coupling in front of an analogue
/// integrator), discretised with the same pole as [`LeakyIntegrator`].
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
pub struct HighPass {
    pole: f64,
    y: f64,
    x_prev: f64,
}

impl HighPass {
    pub fn new(corner_hz: f64, dt: f64) -> Self {
        Self {
            pole: pole(corner_hz, dt),
            y: 0.0,
            x_prev: 0.0,
        }
    }

    /// `p` of `y[n] = p (y[n−1] + x[n] − x[n−1])`.
    pub fn pole(&self) -> f64 {
        self.pole
    }

    #[inline]
    pub fn step(&mut self, x: f64) -> f64 {
        self.y = self.pole * (self.y + x - self.x_prev);
        self.x_prev = x;
        self.y
    }

    pub fn reset(&mut self) {
        self.y = 0.0;
        self.x_prev = 0.0;
    }
}

/// First-order low-pass `y' = ω_c (x − y)`, discretised with an exact pole.
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
pub struct LowPass {
    pole: f64,
    y: f64,
}

impl LowPass {
    pub fn new(corner_hz: f64, dt: f64) -> Self {
        Self {
            pole: pole(corner_hz, dt),
            y: 0.0,
        }
    }

    #[inline]
    pub fn step(&mut self, x: f64) -> f64 {
        self.y = self.pole * self.y + (1.0 - self.pole) * x;
        self.y
    }

    /// Output variance over input variance for white noise: `(1 − p)/(1 + p)`.
    pub fn noise_share(&self) -> f64 {
        (1.0 - self.pole) / (1.0 + self.pole)
    }

    pub fn reset(&mut self) {
        self.y = 0.0;
    }
}

/// Velocity and displacement from an acceleration, by two leaky integrators.
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
pub struct DoubleIntegrator {
    pub vel: LeakyIntegrator,
    pub disp: LeakyIntegrator,
}

impl DoubleIntegrator {
    pub fn new(corner_hz: f64, dt: f64) -> Self {
        Self {
            vel: LeakyIntegrator::new(corner_hz, dt),
            disp: LeakyIntegrator::new(corner_hz, dt),
        }
    }

    /// Returns (displacement, velocity).
    #[inline]
    pub fn step(&mut self, accel: f64) -> (f64, f64) {
        let v = self.vel.step(accel);
        (self.disp.step(v), v)
    }

    pub fn reset(&mut self) {
        self.vel.reset();
        self.disp.reset();
    }
}

/// One state of the observer: the section's discretisation, its steady-state gain and the
/// posterior covariance the gain leaves, and what the time-varying filter needs: the
/// process noise (with the base channel measured, and clipped) and the measurement's.
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
struct ObserverState {
    prop: Propagator,
    h: RowVector2<f64>,
    gain: Vector2<f64>,
    posterior: Matrix2<f64>,
    q: Matrix2<f64>,
    r: f64,
}

/// The filter through a clip: the state augmented with the base acceleration `u`, unknown
/// while the base channel clips (a random walk the mass channel's spring force reveals:
/// `z̈ = −(k z + c ż)/m − u`), known while it measures; the covariance of all three.
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
struct Augmented {
    u: f64,
    p: Matrix3<f64>,
}

/// How the augmented filter's input moves and starts, m/s².
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
struct InputModel {
    /// Standard deviation of the input's change per sample while it is unknown: a signal of
    /// the full scale's amplitude at ten times the rig's frequency, `a_fs·2π·10 f_on·dt`
    /// (a shock's content is near f_on; a slower walk lags the input through a long clip
    /// and leaves the base's velocity off when the pulse ends, a faster one passes the mass
    /// channel's noise into it).
    walk: f64,
    /// Its standard deviation when a clip starts: the full scale (the reading says the
    /// input is past the rail; by how much, as much again, the assumption of the
    /// ride-through bound, [`crate::health::clip_bound_s`]).
    start: f64,
    /// The base channel's noise, when it measures.
    measured: f64,
}

/// Sensor noise the estimator is tuned for, m/s² rms per sample.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Noise {
    pub base_mps2: f64,
    pub mass_mps2: f64,
}

impl Noise {
    /// The configured assumption (`estimator.accel_noise_mps2` on both channels).
    pub fn configured(cfg: &Config) -> Self {
        let a = cfg.estimator.accel_noise_mps2;
        Self {
            base_mps2: a,
            mass_mps2: a,
        }
    }
}

/// Steady-state Kalman filter for `[z, ż]` with the base acceleration as input.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Observer {
    on: ObserverState,
    off: ObserverState,
    /// The covariance of the time-varying filter while it runs: through a clip and until it
    /// has come back to the steady state. While the base channel clips its reading is only
    /// a bound, the input beyond the rail unknown, of the order of the full scale (as much
    /// again: the assumption of the ride-through bound, [`crate::health::clip_bound_s`]):
    /// process noise of that size, so the filter leans on the mass channel instead of its
    /// model; while the mass channel clips the model
    /// alone carries the state and the covariance grows. Each sample's gain follows from
    /// the covariance it has (a one-sample clip moves it little, a long one a lot), which
    /// steady-state gains for a clip could not do.
    augmented: Option<Augmented>,
    input: InputModel,
    x: Vector2<f64>,
    u_prev: f64,
}

impl Observer {
    pub fn new(cfg: &Config, dt: f64) -> Self {
        Self::with_noise(cfg, dt, Noise::configured(cfg))
    }

    /// An observer tuned for the given sensor noise.
    pub fn with_noise(cfg: &Config, dt: f64, noise: Noise) -> Self {
        let r = cfg.rig.params();
        let e = &cfg.estimator;
        let full_scale = cfg.calibration_base.full_scale_mps2();
        let make = |on: bool| {
            let (k, c) = r.k_c(on);
            let m = r.mass_kg;
            let prop = Propagator::new(k, c, m, dt);
            let h = RowVector2::new(-k / m, -c / m);
            // Process noise: base-accelerometer noise entering as the input and an
            // unmodelled force per unit mass, both as accelerations held over a step.
            let g = prop.gamma0 + prop.gamma1;
            let q_acc = noise.base_mps2.powi(2) + e.model_noise_mps2.powi(2);
            let q = g * g.transpose() * q_acc;
            let rr = noise.mass_mps2.powi(2).max(1e-12);
            let (gain, posterior) = steady_state_gain(&prop.phi, &h, &q, rr);
            ObserverState {
                prop,
                h,
                gain,
                posterior,
                q,
                r: rr,
            }
        };
        Self {
            on: make(true),
            off: make(false),
            augmented: None,
            input: InputModel {
                walk: full_scale * std::f64::consts::TAU * 10.0 * r.f_on_hz() * dt,
                start: full_scale,
                measured: noise.base_mps2,
            },
            x: Vector2::zeros(),
            u_prev: 0.0,
        }
    }

    /// A step of the augmented filter: from the covariance in force (the steady posterior
    /// and the input's start when the filter was steady), `u` the input's reading (its guess
    /// while the base channel clips), `y` the mass channel's (`None`: clipped).
    #[inline]
    fn step_augmented(
        &mut self,
        u: f64,
        y: Option<f64>,
        base_clipped: bool,
        coil_on: bool,
    ) -> (f64, f64) {
        let s = if coil_on { &self.on } else { &self.off };
        let im = self.input;
        let mut a = self.augmented.take().unwrap_or_else(|| {
            let mut p = Matrix3::zeros();
            p.fixed_view_mut::<2, 2>(0, 0).copy_from(&s.posterior);
            p[(2, 2)] = im.start.powi(2);
            Augmented { u, p }
        });
        // The input: its own state while the base clips; measured otherwise (its reading,
        // with the channel's noise, and no correlation left with the motion).
        let walk = if base_clipped {
            im.walk.powi(2)
        } else {
            a.u = u;
            for i in 0..2 {
                a.p[(i, 2)] = 0.0;
                a.p[(2, i)] = 0.0;
            }
            a.p[(2, 2)] = im.measured.powi(2);
            0.0
        };
        // x' = Φ x + Γ0 u_prev + Γ1 u, u' = u (+ walk): the held input's two terms, the
        // last estimate known, this one the state (so only Γ1 couples it in F).
        let mut f = Matrix3::identity();
        f.fixed_view_mut::<2, 2>(0, 0).copy_from(&s.prop.phi);
        f.fixed_view_mut::<2, 1>(0, 2).copy_from(&s.prop.gamma1);
        let mut q = Matrix3::zeros();
        q.fixed_view_mut::<2, 2>(0, 0).copy_from(&s.q);
        q[(2, 2)] = walk;
        let x = s.prop.step(self.x, self.u_prev, a.u);
        let mut x3 = Vector3::new(x[0], x[1], a.u);
        let mut p = f * a.p * f.transpose() + q;
        if let Some(y) = y {
            let h = RowVector3::new(s.h[0], s.h[1], 0.0);
            let sv = (h * p * h.transpose())[0] + s.r;
            let k = p * h.transpose() / sv;
            x3 += k * (y - (h * x3)[0]);
            p = (Matrix3::identity() - k * h) * p;
        }
        self.x = Vector2::new(x3[0], x3[1]);
        a.u = x3[2];
        a.p = p;
        self.u_prev = a.u;
        // Back at the steady state (within 5 % on both variances, the base measured): the
        // steady gains again.
        let close =
            |i: usize| (p[(i, i)] - s.posterior[(i, i)]).abs() <= 0.05 * s.posterior[(i, i)];
        if base_clipped || y.is_none() || !(close(0) && close(1)) {
            self.augmented = Some(a);
        }
        (self.x[0], self.x[1])
    }

    /// [`Observer::step`] while the base channel clips (`u` the input made of it): the
    /// augmented filter estimates the input from the mass channel.
    #[inline]
    pub fn step_input_clipped(&mut self, u: f64, y: f64, coil_on: bool) -> (f64, f64) {
        self.step_augmented(u, Some(y), true, coil_on)
    }

    /// Prediction while the mass channel clips: the model carries the state on, and the
    /// covariance grows (with the input's if the base channel clips too).
    #[inline]
    pub fn predict_clipped(&mut self, u: f64, base_clipped: bool, coil_on: bool) -> (f64, f64) {
        self.step_augmented(u, None, base_clipped, coil_on)
    }

    /// Whether the filter is through a clip or the recovery after one (the augmented,
    /// time-varying filter runs).
    #[inline]
    pub fn recovering(&self) -> bool {
        self.augmented.is_some()
    }

    /// The base acceleration as the filter has it: estimated from the mass channel through
    /// a clip of the base channel, the input given otherwise.
    #[inline]
    pub fn input(&self) -> f64 {
        self.u_prev
    }

    /// Whether the estimate is still far less certain than at the steady state (the
    /// velocity's variance more than four times it, a standard deviation twice): after a
    /// clip, until the mass channel has brought it back.
    #[inline]
    pub fn uncertain(&self) -> bool {
        self.augmented.is_some_and(|a| {
            let steady = self.on.posterior[(1, 1)].max(self.off.posterior[(1, 1)]);
            a.p[(1, 1)] > 4.0 * steady
        })
    }

    /// One sample: base acceleration `u` (the input), mass acceleration `y` (measured),
    /// coil state acting on the rig. Returns `(z, ż)`.
    #[inline]
    pub fn step(&mut self, u: f64, y: f64, coil_on: bool) -> (f64, f64) {
        if self.augmented.is_some() {
            return self.step_augmented(u, Some(y), false, coil_on);
        }
        let s = if coil_on { &self.on } else { &self.off };
        let prior = s.prop.step(self.x, self.u_prev, u);
        let innovation = y - (s.h * prior)[0];
        self.x = prior + s.gain * innovation;
        self.u_prev = u;
        (self.x[0], self.x[1])
    }

    /// Prediction only (the sample was rejected): the model carries the state on.
    #[inline]
    pub fn predict(&mut self, u: f64, coil_on: bool) -> (f64, f64) {
        let s = if coil_on { &self.on } else { &self.off };
        self.x = s.prop.step(self.x, self.u_prev, u);
        self.u_prev = u;
        (self.x[0], self.x[1])
    }

    /// The measured acceleration the model expects for the current state.
    pub fn expected_accel(&self, coil_on: bool) -> f64 {
        let s = if coil_on { &self.on } else { &self.off };
        (s.h * self.x)[0]
    }

    pub fn gain(&self, coil_on: bool) -> Vector2<f64> {
        if coil_on { self.on.gain } else { self.off.gain }
    }

    /// Standard deviations of the estimate `(z, ż)` the filter leaves at rest (its
    /// steady-state posterior covariance, the worse of the two states).
    pub fn estimate_std(&self) -> (f64, f64) {
        let p = |s: &ObserverState, i: usize| s.posterior[(i, i)].max(0.0).sqrt();
        (
            p(&self.on, 0).max(p(&self.off, 0)),
            p(&self.on, 1).max(p(&self.off, 1)),
        )
    }

    pub fn reset(&mut self) {
        self.x = Vector2::zeros();
        self.u_prev = 0.0;
        self.augmented = None;
    }
}

/// Iterates the Riccati equation to the steady-state Kalman gain; returns it with the
/// posterior covariance.
fn steady_state_gain(
    phi: &Matrix2<f64>,
    h: &RowVector2<f64>,
    q: &Matrix2<f64>,
    r: f64,
) -> (Vector2<f64>, Matrix2<f64>) {
    let mut p = *q;
    let mut gain = Vector2::zeros();
    for _ in 0..20_000 {
        let prior = phi * p * phi.transpose() + q;
        let s = (h * prior * h.transpose())[0] + r;
        let k = prior * h.transpose() / s;
        let next = (Matrix2::identity() - k * h) * prior;
        let done = (k - gain).norm() <= 1e-14 * k.norm();
        p = next;
        gain = k;
        if done {
            break;
        }
    }
    (gain, p)
}

/// What the controller knows of the motion at one sample.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Estimate {
    /// Relative displacement `z = v − ξ`, m.
    pub z: f64,
    /// The same as the motion's own integral, for the rattle-space check: the integrator
    /// kind's `z` reads a force on the mass (a tap) as spring travel, its double integral
    /// does not.
    pub z_travel: f64,
    /// Relative velocity `ż`, m/s.
    pub zd: f64,
    /// Absolute mass displacement `v`, m.
    pub v: f64,
    /// Absolute mass velocity `v̇`, m/s.
    pub vd: f64,
    /// Base displacement `ξ`, m.
    pub xi: f64,
    /// Base velocity `ξ̇`, m/s.
    pub xid: f64,
    /// Conditioned accelerations, m/s².
    pub base_accel: f64,
    pub mass_accel: f64,
}

impl Estimate {
    /// At rest, before any sample.
    pub const ZERO: Self = Self {
        z: 0.0,
        z_travel: 0.0,
        zd: 0.0,
        v: 0.0,
        vd: 0.0,
        xi: 0.0,
        xid: 0.0,
        base_accel: 0.0,
        mass_accel: 0.0,
    };

    /// Vibration amplitude `√(z² + (ż/ω)²)` at angular frequency `omega`, m.
    #[inline]
    pub fn amplitude(&self, omega: f64) -> f64 {
        (self.z * self.z + self.zd * self.zd / (omega * omega)).sqrt()
    }
}

/// The vibration at one sample, under the stiffness acting.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Motion {
    /// ω of the stiffness acting, rad/s.
    pub omega: f64,
    /// [`Estimate::amplitude`] at that ω, m.
    pub amp: f64,
    /// [`energy`] `V` (App. D), J.
    pub energy: f64,
}

/// The rig's two springs as the motion needs them: `k` and `ω = √(k/m)` of each coil
/// state, computed once per configuration rather than per sample.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Springs {
    mass_kg: f64,
    /// Indexed by the coil state: [off, on].
    k: [f64; 2],
    omega: [f64; 2],
}

impl Springs {
    pub fn new(rig: &RigParams) -> Self {
        let m = rig.mass_kg;
        let (k_off, k_on) = (rig.k_c(false).0, rig.k_c(true).0);
        Self {
            mass_kg: m,
            k: [k_off, k_on],
            omega: [(k_off / m).sqrt(), (k_on / m).sqrt()],
        }
    }

    /// The motion of the estimate with the coils `on` (the stiffness acting).
    #[inline]
    pub fn motion(&self, est: &Estimate, on: bool) -> Motion {
        let (k, omega) = (self.k[on as usize], self.omega[on as usize]);
        Motion {
            omega,
            amp: est.amplitude(omega),
            energy: energy(self.mass_kg, k, est.z, est.zd),
        }
    }
}

/// The estimator of the pipeline: the selected mass estimator plus the base integrators.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Estimator {
    kind: EstimatorKind,
    observer: Observer,
    mass: DoubleIntegrator,
    base: DoubleIntegrator,
    /// Integrator kind: the relative velocity from the relative acceleration, AC-coupled
    /// and integrated once (the rig's circuit, App. F), so that an offset left by the
    /// auto-zero decays instead of integrating into a velocity.
    rel_hp: HighPass,
    rel_vel: LeakyIntegrator,
    /// Integrator kind: the mass acceleration low-passed at ten times the rig's frequency
    /// (the circuit's own bandwidth; 4-5° of lag at the rig, against a quarter of the
    /// white noise).
    accel_lp: LowPass,
    /// (k, c) of each coil state and the mass, for the spring-force displacement.
    k_c_on: (f64, f64),
    k_c_off: (f64, f64),
    mass_kg: f64,
    last: Estimate,
    noise: Noise,
    dt: f64,
    highpass_hz: f64,
}

impl Estimator {
    /// The state estimate and the observer's state are numbers.
    pub fn is_finite(&self) -> bool {
        let e = &self.last;
        self.observer.x.iter().all(|v| v.is_finite())
            && [
                e.z,
                e.zd,
                e.v,
                e.vd,
                e.xi,
                e.xid,
                e.base_accel,
                e.mass_accel,
            ]
            .iter()
            .all(|v| v.is_finite())
    }

    pub fn new(cfg: &Config, dt: f64) -> Self {
        Self::with_noise(cfg, dt, Noise::configured(cfg))
    }

    /// An estimator tuned for the given (measured) sensor noise.
    pub fn with_noise(cfg: &Config, dt: f64, noise: Noise) -> Self {
        let hp = cfg.estimator.highpass_hz;
        let rig = cfg.rig.params();
        Self {
            kind: cfg.estimator.kind,
            observer: Observer::with_noise(cfg, dt, noise),
            mass: DoubleIntegrator::new(hp, dt),
            base: DoubleIntegrator::new(hp, dt),
            rel_hp: HighPass::new(hp, dt),
            rel_vel: LeakyIntegrator::new(hp, dt),
            accel_lp: LowPass::new(10.0 * rig.f_on_hz(), dt),
            k_c_on: rig.k_c(true),
            k_c_off: rig.k_c(false),
            mass_kg: rig.mass_kg,
            last: Estimate::default(),
            noise,
            dt,
            highpass_hz: hp,
        }
    }

    /// Whether the last estimate is as good as a measured one: not a prediction grown
    /// uncertain through a clip (the velocity's standard deviation past twice its steady
    /// value), nor the recovery after one. A clip of the mass channel alone leaves the
    /// model's prediction good for a long while (the input is measured); one of both
    /// channels, or of the base with the mass, grows the uncertainty fast.
    #[inline]
    pub fn measured(&self) -> bool {
        !self.observer.uncertain()
    }

    /// Standard deviation of [`Estimate::amplitude`] at rest for the tuned sensor noise,
    /// at angular frequency `omega`, m.
    pub fn amplitude_noise(&self, omega: f64) -> f64 {
        let w2 = omega * omega;
        match self.kind {
            EstimatorKind::Observer => {
                let (sz, szd) = self.observer.estimate_std();
                (sz * sz + szd * szd / w2).sqrt()
            }
            EstimatorKind::Integrator => {
                // Displacement: the mass channel's white noise through the spring force,
                // (m/k)·σ; velocity: the leaky integral of both channels' noise, variance
                // σ²·dt/(2 ω_c) (a first-order low-pass of white noise).
                let s2 = self.noise.base_mps2.powi(2) + self.noise.mass_mps2.powi(2);
                let wc = 2.0 * std::f64::consts::PI * self.highpass_hz;
                let var_v = s2 * self.dt / (2.0 * wc);
                let var_z = (self.noise.mass_mps2 / w2).powi(2) * self.accel_lp.noise_share();
                (var_z + var_v / w2).sqrt()
            }
        }
    }

    /// One valid sample (offsets already removed).
    #[inline]
    pub fn update(&mut self, base_accel: f64, mass_accel: f64, coil_on: bool) -> Estimate {
        self.update_partial(base_accel, None, Some(mass_accel), coil_on)
    }

    /// One sample whose channels may be clipped. A clipped base channel: `base_accel` is its
    /// reading (the estimate reports it: a shock stage judges the pulse by it, and a rail
    /// is past any onset threshold), `base_input` the input the pipeline makes of it
    /// ([`crate::health::ChannelWatch::clipped_value`]) for the observer, with its gains for
    /// an input known only to a full scale ([`Observer::step_input_clipped`]), and the
    /// base's motion from the mass's while the mass channel measures. A clipped mass channel (`None`): the observer runs
    /// on its model without the measurement update, and the integrators take the
    /// acceleration the model predicts for the mass.
    #[inline]
    pub fn update_partial(
        &mut self,
        base_accel: f64,
        base_input: Option<f64>,
        mass_accel: Option<f64>,
        coil_on: bool,
    ) -> Estimate {
        let base_clipped = base_input.is_some();
        let reading = base_accel;
        let base_accel = base_input.unwrap_or(base_accel);
        let (z, zd) = match mass_accel {
            Some(y) if base_clipped => self.observer.step_input_clipped(base_accel, y, coil_on),
            Some(y) => self.observer.step(base_accel, y, coil_on),
            None => self
                .observer
                .predict_clipped(base_accel, base_clipped, coil_on),
        };
        // Through a clip of the base channel its acceleration is the one the observer found
        // from the mass channel's spring force.
        let base_accel = if base_clipped {
            self.observer.input()
        } else {
            base_accel
        };
        let (mut xi, mut xid) = self.base.step(base_accel);
        let measured = mass_accel.is_some();
        let mass_accel = mass_accel.unwrap_or_else(|| self.observer.expected_accel(coil_on));
        let (v, vd) = self.mass.step(mass_accel);
        if measured && (base_clipped || self.observer.recovering()) {
            // The base's motion without its channel, from the mass's: its own motion (its
            // channel, integrated) less the relative motion the observer holds to it,
            // ξ = v − z; and on through the observer's recovery after the clip, while its ż
            // converges back. The base integrator goes on from there, so that the shock
            // stage's end (the base velocity back near rest) is not thrown by what the rail
            // hid.
            xi = v - z;
            xid = vd - zd;
            self.base.vel.set(xid);
            self.base.disp.set(xi);
        }
        let (v, vd, z, zd, z_travel) = match self.kind {
            EstimatorKind::Observer => (z + xi, zd + xid, z, zd, z),
            EstimatorKind::Integrator => {
                let zd = self.rel_vel.step(self.rel_hp.step(mass_accel - base_accel));
                // The displacement from the spring force the mass accelerometer measures,
                // m·v̈ = −(k z + c ż): no second integration, hence no drift (the circuit
                // of 6.3 used the acceleration itself in place of the displacement).
                let (k, c) = if coil_on { self.k_c_on } else { self.k_c_off };
                let a = self.accel_lp.step(mass_accel);
                let z = -(self.mass_kg * a + c * zd) / k;
                (v, vd, z, zd, v - xi)
            }
        };
        let e = Estimate {
            z,
            z_travel,
            zd,
            v,
            vd,
            xi,
            xid,
            base_accel: reading,
            mass_accel,
        };
        self.last = e;
        e
    }

    /// A rejected sample: the observer predicts, the integrators hold.
    #[inline]
    pub fn hold(&mut self, coil_on: bool) -> Estimate {
        let (z, zd) = self.observer.predict(0.0, coil_on);
        if self.kind == EstimatorKind::Observer {
            self.last.z = z;
            self.last.z_travel = z;
            self.last.zd = zd;
            self.last.v = z + self.last.xi;
            self.last.vd = zd + self.last.xid;
        }
        self.last
    }

    /// `gap` samples were lost: the estimate is carried on by the model over a short gap
    /// (as for rejected samples), and restarted after a long one. Returns whether it was
    /// carried on.
    pub fn bridge(&mut self, gap: u64, coil_on: bool) -> bool {
        if gap > MAX_PREDICTED_GAP {
            self.reset();
            return false;
        }
        for _ in 0..gap {
            self.hold(coil_on);
        }
        true
    }

    /// Restarts the integrators from rest (at a shock onset the rig was at rest, so the
    /// integration error accumulated before cannot bias the pulse's displacement). Both
    /// channels together: `z = v − ξ` needs the same history in both.
    pub fn reset_integrators(&mut self) {
        self.base.reset();
        self.mass.reset();
        self.rel_hp.reset();
        self.rel_vel.reset();
        self.accel_lp.reset();
    }

    pub fn reset(&mut self) {
        self.observer.reset();
        self.reset_integrators();
        self.last = Estimate::default();
    }

    pub fn last(&self) -> Estimate {
        self.last
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rig_model::sensor::Rng;

    fn config() -> Config {
        Config::default()
    }

    #[test]
    fn leaky_integrator_of_a_sine_has_the_expected_gain_and_small_phase_lead() {
        let dt = 1e-4;
        let f = 17.75;
        let w = 2.0 * std::f64::consts::PI * f;
        let mut li = LeakyIntegrator::new(0.5, dt);
        let mut max_err: f64 = 0.0;
        for i in 0..200_000 {
            let t = i as f64 * dt;
            let y = li.step((w * t).cos());
            if t > 15.0 {
                // ∫cos = sin/ω; a 0.5 Hz corner at 17.75 Hz changes it by < 0.1 %.
                max_err = max_err.max((y - (w * t).sin() / w).abs() * w);
            }
        }
        assert!(max_err < 0.03, "{max_err}");
    }

    #[test]
    fn observer_tracks_a_free_vibration_with_noise() {
        let cfg = config();
        let dt = 1e-4;
        let mut obs = Observer::new(&cfg, dt);
        let (k, c) = cfg.rig.params().k_c(true);
        let m = cfg.rig.mass_kg;
        let prop = Propagator::new(k, c, m, dt);
        let mut x = Vector2::new(1e-3, 0.0);
        let mut rng = Rng::new(7);
        let noise = 0.03;
        let mut worst: f64 = 0.0;
        for i in 0..20_000 {
            x = prop.step(x, 0.0, 0.0);
            let accel = -(k * x[0] + c * x[1]) / m + noise * rng.gaussian();
            let base = noise * rng.gaussian();
            let (z, _) = obs.step(base, accel, true);
            if i > 500 {
                worst = worst.max((z - x[0]).abs());
            }
        }
        // The spring force is measured directly: the error stays within a few µm (the
        // accelerometer noise is (m/k)·0.03 m/s² ≈ 2.4 µm per sample, filtered).
        assert!(worst < 5e-6, "worst error {worst}");
    }

    #[test]
    fn a_short_gap_is_bridged_by_the_model_and_a_long_one_restarts() {
        let cfg = config();
        let mut est = Estimator::new(&cfg, 1e-4);
        // A deflected spring: the mass accelerometer reads its force.
        for _ in 0..2000 {
            est.update(0.0, -12.4, true);
        }
        let before = est.last();
        assert!(before.z > 5e-4, "{before:?}");
        assert!(est.bridge(10, true));
        assert_ne!(est.last(), before, "carried on by the model");
        assert!(!est.bridge(1001, true));
        assert_eq!(est.last(), Estimate::ZERO);
    }

    #[test]
    fn the_motion_has_the_amplitude_and_energy_of_the_stiffness_acting() {
        let rig = config().rig.params();
        let est = Estimate {
            z: 1e-3,
            ..Default::default()
        };
        let springs = Springs::new(&rig);
        let on = springs.motion(&est, true);
        let off = springs.motion(&est, false);
        assert!((on.amp - 1e-3).abs() < 1e-15);
        assert_eq!(on.omega, rig.omega_on());
        assert_eq!(off.omega, rig.omega_off());
        assert!(on.energy > off.energy, "the stiffer spring holds more");
    }

    /// A mass channel clipped for a tenth of a period: the model carries the free vibration
    /// on, and the estimate is as good as the unclipped one's when the channel is back.
    #[test]
    fn a_clipped_mass_channel_is_carried_on_by_the_model() {
        let cfg = config();
        let dt = 1e-4;
        let (k, c) = cfg.rig.params().k_c(true);
        let m = cfg.rig.mass_kg;
        let prop = Propagator::new(k, c, m, dt);
        let mut x = Vector2::new(2e-3, 0.0);
        let mut est = Estimator::new(&cfg, dt);
        let mut worst: f64 = 0.0;
        for i in 0..6000 {
            x = prop.step(x, 0.0, 0.0);
            let accel = -(k * x[0] + c * x[1]) / m;
            let clipped = (3000..3056).contains(&i);
            let e = est.update_partial(0.0, None, (!clipped).then_some(accel), true);
            if i > 1000 {
                worst = worst.max((e.z - x[0]).abs());
            }
            if clipped {
                assert!((e.mass_accel - accel).abs() < 0.01 * accel.abs().max(1.0));
            }
        }
        assert!(worst < 2e-6, "worst error {worst}");
    }

    /// Through a clip of the base channel the augmented filter finds the input from the mass
    /// channel: a base reading 4.5 m/s² short of the truth for 10 ms leaves the steady-state
    /// filter 25 µm and 0.015 m/s off, the augmented one 28 nm and 1.8·10⁻⁴ m/s (its first
    /// samples, while it learns the input), with the input found to 1 %.
    #[test]
    fn a_clipped_base_input_is_corrected_by_the_mass_channel() {
        let cfg = config();
        let dt = 1e-4;
        let (k, c) = cfg.rig.params().k_c(true);
        let m = cfg.rig.mass_kg;
        let prop = Propagator::new(k, c, m, dt);
        let mut worst = [(0.0f64, 0.0f64); 2];
        let mut input = 0.0;
        for clipped in [false, true] {
            let mut x = Vector2::new(0.0, 0.0);
            let mut est = Estimator::new(&cfg, dt);
            for _ in 0..100 {
                x = prop.step(x, 10.0, 10.0);
                let accel = -(k * x[0] + c * x[1]) / m;
                let e = est.update_partial(5.5, clipped.then_some(5.5), Some(accel), true);
                let w = &mut worst[clipped as usize];
                *w = (w.0.max((e.z - x[0]).abs()), w.1.max((e.zd - x[1]).abs()));
            }
            input = est.observer.input();
        }
        assert!(worst[0].0 > 1e-5 && worst[0].1 > 0.01, "{worst:?}");
        assert!(worst[1].0 < 5e-8 && worst[1].1 < 3e-4, "{worst:?}");
        assert!((input - 10.0).abs() < 0.1, "input {input}");
    }

    #[test]
    fn gains_are_finite_and_differ_by_state() {
        let obs = Observer::new(&config(), 1e-4);
        let (a, b) = (obs.gain(true), obs.gain(false));
        assert!(a.iter().all(|v| v.is_finite()) && b.iter().all(|v| v.is_finite()));
        assert!((a - b).norm() > 0.0);
    }
}
