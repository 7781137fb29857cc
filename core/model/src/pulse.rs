//! Base excitations: the thesis's pulses, the shaker pulses of chapter 6 and recorded data.
//!
//! Every pulse gives the base displacement, velocity and acceleration at a time measured from
//! its onset, consistently (velocity is the exact integral of the acceleration), so the
//! relative-coordinate integrator and the absolute responses agree.

use std::f64::consts::PI;

use crate::propagator::Propagator;

/// Base motion at one instant.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct BaseMotion {
    /// ξ, m
    pub disp_m: f64,
    /// ξ̇, m/s
    pub vel_mps: f64,
    /// ξ̈, m/s²
    pub accel_mps2: f64,
}

/// Shape of an analytic acceleration pulse on `0 ≤ t ≤ τ`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Shape {
    /// `½(1 − cos 2πt/τ)` (3.2)
    VersedSine,
    /// `sin πt/τ` (2.10)
    HalfSine,
    /// `1` (2.8)
    Rectangular,
}

impl Shape {
    pub fn parse(name: &str) -> Option<Self> {
        match name {
            "versed-sine" => Some(Shape::VersedSine),
            "half-sine" => Some(Shape::HalfSine),
            "rectangular" => Some(Shape::Rectangular),
            _ => None,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Shape::VersedSine => "versed-sine",
            Shape::HalfSine => "half-sine",
            Shape::Rectangular => "rectangular",
        }
    }
}

/// A base excitation, evaluated at the time since its onset.
#[derive(Debug, Clone, PartialEq)]
pub enum Pulse {
    /// The base stays at rest.
    None,
    /// Base displacement `ξ = ξc/2 (1 − cos 2πt/τ)` on `0 ≤ t ≤ τ` (3.2): the pulse of the
    /// chapter-3 studies. Smooth velocity, acceleration jumps at both ends.
    VersedSine { amplitude_m: f64, tau_s: f64 },
    /// Base acceleration pulse `A·shape(t)` (the shock-machine and SRS convention). The base
    /// keeps the velocity it gained.
    Acceleration {
        shape: Shape,
        amplitude_mps2: f64,
        tau_s: f64,
    },
    /// The mass starts with this absolute velocity; the base stays at rest (an impulse
    /// `I = m v̇₀`, 2.7).
    Impulse { velocity_mps: f64 },
    /// A tap on the mass: a half-sine force `F(t) = m·(π Δv/2w)·sin(πt/w)` over `w` (a
    /// hammer's contact, about 1 ms), giving the mass the velocity `Δv`; the base stays at
    /// rest. Unlike [`Pulse::Impulse`], the mass accelerometer records the tap.
    Hammer { velocity_mps: f64, width_s: f64 },
    /// Tabulated base acceleration, linear between samples, integrated exactly.
    Tabulated(Tabulated),
}

impl Pulse {
    /// Base motion at time `t` since onset. At a discontinuity of the acceleration
    /// (pulse start and end), this is the value just after `t`.
    pub fn at(&self, t: f64) -> BaseMotion {
        self.eval(t, false)
    }

    /// Base motion just before `t` (the left limit of the acceleration).
    pub fn at_left(&self, t: f64) -> BaseMotion {
        self.eval(t, true)
    }

    fn eval(&self, t: f64, left: bool) -> BaseMotion {
        let inside = |tau: f64| {
            if left {
                t > 0.0 && t <= tau
            } else {
                (0.0..tau).contains(&t)
            }
        };
        match *self {
            Pulse::None | Pulse::Impulse { .. } | Pulse::Hammer { .. } => BaseMotion::default(),
            Pulse::VersedSine { amplitude_m, tau_s } => {
                if inside(tau_s) {
                    let w = 2.0 * PI / tau_s;
                    let a = 0.5 * amplitude_m;
                    BaseMotion {
                        disp_m: a * (1.0 - (w * t).cos()),
                        vel_mps: a * w * (w * t).sin(),
                        accel_mps2: a * w * w * (w * t).cos(),
                    }
                } else {
                    BaseMotion::default()
                }
            }
            Pulse::Acceleration {
                shape,
                amplitude_mps2: a,
                tau_s: tau,
            } => {
                if t < 0.0 || (t == 0.0 && left) {
                    return BaseMotion::default();
                }
                let (disp, vel) = shape_integrals(shape, a, tau, t.min(tau));
                let accel = if inside(tau) {
                    a * shape_value(shape, t, tau)
                } else {
                    0.0
                };
                if t > tau {
                    let (_, v_end) = shape_integrals(shape, a, tau, tau);
                    BaseMotion {
                        disp_m: disp + v_end * (t - tau),
                        vel_mps: v_end,
                        accel_mps2: 0.0,
                    }
                } else {
                    BaseMotion {
                        disp_m: disp,
                        vel_mps: vel,
                        accel_mps2: accel,
                    }
                }
            }
            Pulse::Tabulated(ref tab) => tab.at(t),
        }
    }

    /// Initial absolute velocity of the mass (non-zero only for [`Pulse::Impulse`]).
    pub fn initial_mass_velocity(&self) -> f64 {
        match *self {
            Pulse::Impulse { velocity_mps } => velocity_mps,
            _ => 0.0,
        }
    }

    /// External force on the mass per unit (total) mass at time `t` since onset, m/s²
    /// (non-zero only for [`Pulse::Hammer`]).
    pub fn mass_force_per_kg(&self, t: f64) -> f64 {
        match *self {
            Pulse::Hammer {
                velocity_mps,
                width_s,
            } if (0.0..=width_s).contains(&t) => {
                PI * velocity_mps / (2.0 * width_s) * (PI * t / width_s).sin()
            }
            _ => 0.0,
        }
    }

    /// Duration `τ` over which the pulse acts, s (0 for an impulse or no pulse). For the
    /// shaker pulses this is the effective duration, half the shaker period (6.2.2).
    pub fn duration(&self) -> f64 {
        match *self {
            Pulse::None | Pulse::Impulse { .. } => 0.0,
            Pulse::Hammer { width_s, .. } => width_s,
            Pulse::VersedSine { tau_s, .. } | Pulse::Acceleration { tau_s, .. } => tau_s,
            Pulse::Tabulated(ref t) => t.effective_duration_s,
        }
    }

    /// Times since onset where the acceleration may jump (the integrator steps onto them).
    pub fn breakpoints(&self) -> [f64; 2] {
        match *self {
            Pulse::None | Pulse::Impulse { .. } => [0.0, 0.0],
            Pulse::Hammer { width_s, .. } => [0.0, width_s],
            Pulse::VersedSine { tau_s, .. } | Pulse::Acceleration { tau_s, .. } => [0.0, tau_s],
            Pulse::Tabulated(ref t) => [0.0, t.end_s()],
        }
    }

    /// Peak |ξ| (the `ξc` of the normalisation in 3.3.2), m.
    pub fn peak_disp(&self) -> f64 {
        match *self {
            Pulse::VersedSine { amplitude_m, .. } => amplitude_m.abs(),
            Pulse::Tabulated(ref t) => t.peak_disp,
            Pulse::Acceleration { .. } => {
                // Grows without bound after the pulse; report the value at its end.
                self.at(self.duration()).disp_m.abs()
            }
            _ => 0.0,
        }
    }

    /// Peak |ξ̈| (the `ξ̈c` of the normalisation in 3.3.2), m/s².
    pub fn peak_accel(&self) -> f64 {
        match *self {
            Pulse::VersedSine { amplitude_m, tau_s } => {
                0.5 * amplitude_m.abs() * (2.0 * PI / tau_s).powi(2)
            }
            Pulse::Acceleration { amplitude_mps2, .. } => amplitude_mps2.abs(),
            Pulse::Tabulated(ref t) => t.peak_accel,
            _ => 0.0,
        }
    }

    /// Time after which the base is at rest or moves uniformly, s since onset.
    pub fn end_s(&self) -> f64 {
        self.breakpoints()[1]
    }
}

fn shape_value(shape: Shape, t: f64, tau: f64) -> f64 {
    match shape {
        Shape::VersedSine => 0.5 * (1.0 - (2.0 * PI * t / tau).cos()),
        Shape::HalfSine => (PI * t / tau).sin(),
        Shape::Rectangular => 1.0,
    }
}

/// (displacement, velocity) at `0 ≤ t ≤ τ` of an acceleration pulse starting from rest.
fn shape_integrals(shape: Shape, a: f64, tau: f64, t: f64) -> (f64, f64) {
    match shape {
        Shape::Rectangular => (0.5 * a * t * t, a * t),
        Shape::HalfSine => {
            let w = PI / tau;
            (
                a / w * (t - (w * t).sin() / w),
                a / w * (1.0 - (w * t).cos()),
            )
        }
        Shape::VersedSine => {
            let w = 2.0 * PI / tau;
            (
                0.5 * a * (0.5 * t * t + ((w * t).cos() - 1.0) / (w * w)),
                0.5 * a * (t - (w * t).sin() / w),
            )
        }
    }
}

/// A tabulated base acceleration with its exact integrals.
///
/// Between samples the acceleration is linear, so velocity and displacement are the exact
/// quadratic and cubic integrals: consistent to rounding, whatever the sample spacing.
#[derive(Debug, Clone, PartialEq)]
pub struct Tabulated {
    pub dt_s: f64,
    pub accel: Vec<f64>,
    vel: Vec<f64>,
    disp: Vec<f64>,
    /// The τ reported by [`Pulse::duration`], s.
    pub effective_duration_s: f64,
    pub peak_accel: f64,
    pub peak_disp: f64,
}

impl Tabulated {
    /// From uniformly sampled base acceleration (m/s²) starting at the onset.
    ///
    /// With `zero_final_velocity`, a constant is removed from the record so that the base
    /// ends at rest: a recorded shock with a small accelerometer offset would otherwise make
    /// the base drift away after the pulse.
    pub fn from_accel(
        dt_s: f64,
        mut accel: Vec<f64>,
        effective_duration_s: f64,
        zero_final_velocity: bool,
    ) -> Self {
        if zero_final_velocity && accel.len() > 1 {
            // Trapezoidal integral equals the exact integral of the linear interpolant.
            let n = accel.len();
            let integral: f64 = accel.windows(2).map(|w| 0.5 * (w[0] + w[1]) * dt_s).sum();
            let span = (n - 1) as f64 * dt_s;
            let offset = integral / span;
            for a in &mut accel {
                *a -= offset;
            }
        }
        let n = accel.len();
        let mut vel = vec![0.0; n];
        let mut disp = vec![0.0; n];
        for i in 1..n {
            let (a0, a1, h) = (accel[i - 1], accel[i], dt_s);
            vel[i] = vel[i - 1] + 0.5 * h * (a0 + a1);
            disp[i] = disp[i - 1] + h * vel[i - 1] + h * h * (2.0 * a0 + a1) / 6.0;
        }
        let peak_accel = accel.iter().fold(0.0f64, |m, a| m.max(a.abs()));
        let peak_disp = disp.iter().fold(0.0f64, |m, d| m.max(d.abs()));
        Self {
            dt_s,
            accel,
            vel,
            disp,
            effective_duration_s,
            peak_accel,
            peak_disp,
        }
    }

    pub fn end_s(&self) -> f64 {
        self.dt_s * (self.accel.len().saturating_sub(1)) as f64
    }

    /// Whether the base motion is finite at every time up to twice the record's length:
    /// huge accelerations or time steps overflow the integrals, or a term of the cubic
    /// between two samples (a slope of 1e306 m/s² over 0.1 ms is ∞, and ∞·0 a NaN at the
    /// sample itself), and a NaN would also hide from the peaks, which skip it. Each term is
    /// kept below 1e300, so that the four of [`Self::at`] cannot overflow when added.
    pub fn is_finite(&self) -> bool {
        const LIMIT: f64 = 1e300;
        let small = |x: f64| x.abs() < LIMIT; // false for NaN
        let (h, n) = (self.dt_s, self.accel.len());
        let values = self.accel.iter().chain(&self.vel).chain(&self.disp);
        let steps = (1..n).all(|i| {
            let (a0, a1) = (self.accel[i - 1], self.accel[i]);
            let slope = (a1 - a0) / h;
            small(self.vel[i - 1] * h) && small(a0 * h * h) && small(slope * h * h * h)
        });
        let after = n == 0 || small(self.vel[n - 1] * self.end_s());
        small(h) && values.copied().all(small) && steps && after
    }

    fn at(&self, t: f64) -> BaseMotion {
        let n = self.accel.len();
        if t < 0.0 || n == 0 {
            return BaseMotion::default();
        }
        let end = self.end_s();
        if t >= end {
            let (x, v) = (self.disp[n - 1], self.vel[n - 1]);
            return BaseMotion {
                disp_m: x + v * (t - end),
                vel_mps: v,
                accel_mps2: 0.0,
            };
        }
        let i = ((t / self.dt_s) as usize).min(n - 2);
        let s = t - i as f64 * self.dt_s;
        let h = self.dt_s;
        let (a0, a1) = (self.accel[i], self.accel[i + 1]);
        let slope = (a1 - a0) / h;
        BaseMotion {
            disp_m: self.disp[i] + self.vel[i] * s + 0.5 * a0 * s * s + slope * s * s * s / 6.0,
            vel_mps: self.vel[i] + a0 * s + 0.5 * slope * s * s,
            accel_mps2: a0 + slope * s,
        }
    }

    /// Scales the record so that its peak acceleration is `peak_mps2`.
    pub fn scaled_to_peak(mut self, peak_mps2: f64) -> Self {
        if self.peak_accel > 0.0 {
            let f = peak_mps2 / self.peak_accel;
            for v in self
                .accel
                .iter_mut()
                .chain(self.vel.iter_mut())
                .chain(self.disp.iter_mut())
            {
                *v *= f;
            }
            self.peak_accel *= f.abs();
            self.peak_disp *= f.abs();
        }
        self
    }
}

/// The shaker of 6.2: a damped SDOF (natural frequency `f_s`, damping `ζ_s`) driven by short
/// half-sine force pulses. Returns its table acceleration, tabulated until it has decayed.
fn shaker_response(
    f_s: f64,
    zeta_s: f64,
    impulses: &[(f64, f64)],
    width_s: f64,
) -> Vec<(f64, f64)> {
    let w = 2.0 * PI * f_s;
    let dt = (width_s / 200.0).min(1.0 / (f_s * 2000.0));
    // x'' + 2ζw x' + w² x = F(t)/M, written as the propagator's form with u = -F/M.
    let prop = Propagator::new(w * w, 2.0 * zeta_s * w, 1.0, dt);
    let force = |t: f64| -> f64 {
        impulses
            .iter()
            .map(|&(t0, a)| {
                let s = t - t0;
                if (0.0..=width_s).contains(&s) {
                    a * (PI * s / width_s).sin()
                } else {
                    0.0
                }
            })
            .sum()
    };
    let last = impulses.iter().map(|i| i.0).fold(0.0, f64::max) + width_s;
    // Run until the free decay is below 1e-5 of its start: e^{-ζ w t} = 1e-5.
    let decay_s = (1e-5f64).ln().abs() / (zeta_s.max(1e-3) * w);
    let n = ((last + decay_s.min(40.0 / f_s)) / dt).ceil() as usize;
    let mut x = nalgebra::Vector2::zeros();
    let mut out = Vec::with_capacity(n + 1);
    for i in 0..=n {
        let t = i as f64 * dt;
        let f = force(t);
        let accel = f - 2.0 * zeta_s * w * x[1] - w * w * x[0];
        out.push((t, accel));
        x = prop.step(x, -f, -force(t + dt));
    }
    out
}

/// Damping of the shaker that makes the second impulse 77 % of the first (6.1, 6.2.2):
/// `B/A = e^{−ζ ω t0}` with `t0` half the damped period.
pub const SHAKER_ZETA: f64 = 0.0832;

/// The decaying-sinusoid base acceleration of 6.2.1: the shaker's response to one short
/// impulse. `tau_s` is the effective duration (half the shaker period), so `f_s = 1/(2τ)`.
pub fn decaying_sine(amplitude_mps2: f64, tau_s: f64, zeta_s: f64) -> Pulse {
    let f_s = 1.0 / (2.0 * tau_s);
    let resp = shaker_response(f_s, zeta_s, &[(0.0, 1.0)], tau_s / 5.0);
    tabulate(resp, tau_s, amplitude_mps2)
}

/// The two-impulse shaker pulse of 6.2.2: a second impulse at half the shaker's damped
/// period, scaled by `e^{−ζ ω t0}` (6.1) so that it cancels the first one's ringing (77 % for
/// the thesis's shaker). Impulses are `τ/5` long (5 ms for τ = 25 ms, as in the thesis).
pub fn shaker_pulse(amplitude_mps2: f64, tau_s: f64, zeta_s: f64) -> Pulse {
    let f_s = 1.0 / (2.0 * tau_s);
    let drive = ShakerDrive::matched_to(f_s, zeta_s, tau_s / 5.0);
    driven(amplitude_mps2, f_s, zeta_s, &drive, tau_s)
}

/// The thesis's shaker as a damped SDOF (6.2): the Derritron VP4 with the rig on its table,
/// about 20 Hz (6.2, "the frequency of the shaker plus the mass of the rig"), with the damping
/// that makes the 77 % second pulse of 6.2.2 cancel its ringing (6.1). Mass added to the
/// table lowers the frequency and the damping ratio alike (`k`, `c` fixed:
/// `f ∝ 1/√M`, `ζ = c/(2√(kM)) ∝ 1/√M`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Shaker {
    /// Natural frequency with nothing added, Hz.
    pub unloaded_hz: f64,
    /// Damping ratio with nothing added.
    pub unloaded_zeta: f64,
    /// Moving mass with nothing added (armature, table, rig), kg.
    pub moving_mass_kg: f64,
    /// Mass added to the table, kg (6.2.2: 1 kg and 2 kg for the longer pulses).
    pub added_mass_kg: f64,
}

impl Shaker {
    /// The thesis's: 20 Hz and ζ 0.0832 unloaded. The moving mass, 2.2 kg, is fitted to the
    /// two longer pulses of 6.2.2 (an effective duration of half the shaker's period: 30 ms
    /// with 1 kg, 35 ms with 2 kg); it gives 30.2 and 34.6 ms.
    pub const THESIS: Shaker = Shaker {
        unloaded_hz: 20.0,
        unloaded_zeta: SHAKER_ZETA,
        moving_mass_kg: 2.2,
        added_mass_kg: 0.0,
    };

    pub fn with_added_mass(self, added_mass_kg: f64) -> Self {
        Self {
            added_mass_kg,
            ..self
        }
    }

    fn scale(&self) -> f64 {
        (self.moving_mass_kg / (self.moving_mass_kg + self.added_mass_kg)).sqrt()
    }

    /// Natural frequency of the loaded shaker, Hz.
    pub fn natural_hz(&self) -> f64 {
        self.unloaded_hz * self.scale()
    }

    /// Damping ratio of the loaded shaker.
    pub fn zeta(&self) -> f64 {
        self.unloaded_zeta * self.scale()
    }

    /// Half the loaded shaker's undamped period, s: the effective pulse duration of 6.2.2.
    pub fn effective_duration_s(&self) -> f64 {
        0.5 / self.natural_hz()
    }

    /// The checks of a shaker a user gives.
    pub fn validate(&self) -> Result<(), String> {
        let ok = self.unloaded_hz > 0.0
            && self.unloaded_hz <= 1000.0
            && (0.0..1.0).contains(&self.unloaded_zeta)
            && self.moving_mass_kg > 0.0
            && self.moving_mass_kg.is_finite()
            && (0.0..=100.0).contains(&self.added_mass_kg);
        if ok {
            Ok(())
        } else {
            Err(format!(
                "shaker {self:?} is out of range: (0, 1000] Hz, ζ in [0, 1), a moving mass > 0 \
                 and 0-100 kg added"
            ))
        }
    }
}

/// The drive of the thesis's WAV file (6.2.2): two short half-sine pulses, the second a
/// `ratio` of the first, `spacing_s` after it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShakerDrive {
    /// Each pulse's length, s (5 ms).
    pub width_s: f64,
    /// Second pulse over the first, `B/A` (0.77).
    pub ratio: f64,
    /// From the first pulse's start to the second's, s (0.025).
    pub spacing_s: f64,
}

impl ShakerDrive {
    /// The file of 6.2.2, made for the unloaded shaker and played unchanged with 1 kg and
    /// 2 kg added.
    pub const LAB: ShakerDrive = ShakerDrive {
        width_s: 0.005,
        ratio: 0.77,
        spacing_s: 0.025,
    };

    /// The drive that cancels `shaker`'s ringing (6.1): the second pulse half a damped
    /// period after the first, scaled by `e^{−ζ ω t0}`; the lab's pulse width.
    pub fn matched(shaker: &Shaker) -> Self {
        Self::matched_to(shaker.natural_hz(), shaker.zeta(), Self::LAB.width_s)
    }

    /// The matched drive of a shaker of natural frequency `f_s` and damping `zeta_s`, with
    /// pulses `width_s` long.
    fn matched_to(f_s: f64, zeta_s: f64, width_s: f64) -> Self {
        let w = 2.0 * PI * f_s;
        let t0 = PI / (w * (1.0 - zeta_s * zeta_s).sqrt());
        Self {
            width_s,
            ratio: (-zeta_s * w * t0).exp(),
            spacing_s: t0,
        }
    }

    pub fn validate(&self) -> Result<(), String> {
        let ok = self.width_s > 0.0
            && self.width_s <= 0.1
            && (0.0..=2.0).contains(&self.ratio)
            && self.spacing_s >= 0.0
            && self.spacing_s <= 1.0;
        if ok {
            Ok(())
        } else {
            Err(format!(
                "shaker drive {self:?} is out of range: pulses (0, 0.1] s, a ratio in [0, 2], \
                 a spacing in [0, 1] s"
            ))
        }
    }
}

/// The table acceleration of `shaker` played `drive`, scaled to a peak of `amplitude_mps2`:
/// the base motion of the lab's shock tests (6.2.2, 6.3), residual ringing included when the
/// drive does not match the loaded shaker. Its duration (for τ/T) is the shaker's effective
/// duration.
pub fn shaker_driven(amplitude_mps2: f64, shaker: &Shaker, drive: &ShakerDrive) -> Pulse {
    let tau_s = shaker.effective_duration_s();
    driven(
        amplitude_mps2,
        shaker.natural_hz(),
        shaker.zeta(),
        drive,
        tau_s,
    )
}

/// A shaker of `f_s` and `zeta_s` played `drive`, scaled to a peak of `amplitude_mps2`, its
/// duration `tau_s`.
fn driven(amplitude_mps2: f64, f_s: f64, zeta_s: f64, drive: &ShakerDrive, tau_s: f64) -> Pulse {
    let impulses = [(0.0, 1.0), (drive.spacing_s, drive.ratio)];
    let resp = shaker_response(f_s, zeta_s, &impulses, drive.width_s);
    tabulate(resp, tau_s, amplitude_mps2)
}

/// Broadband base acceleration for identification (chapter 5): white Gaussian noise through
/// a second-order Butterworth low-pass at `cutoff_hz` (the thesis analysed 0-200 Hz), scaled
/// to `rms_mps2`, lasting `duration_s`. Reproducible from `seed`.
pub fn broadband(rms_mps2: f64, duration_s: f64, cutoff_hz: f64, seed: u64) -> Pulse {
    let dt = 1.0 / (20.0 * cutoff_hz);
    let n = (duration_s / dt).ceil() as usize + 1;
    let mut rng = crate::sensor::Rng::new(seed);
    // Bilinear-transform Butterworth low-pass, Q = 1/√2.
    let k = (PI * cutoff_hz * dt).tan();
    let q = std::f64::consts::FRAC_1_SQRT_2;
    let norm = 1.0 / (1.0 + k / q + k * k);
    let (b0, b1, b2) = (k * k * norm, 2.0 * k * k * norm, k * k * norm);
    let (a1, a2) = (2.0 * (k * k - 1.0) * norm, (1.0 - k / q + k * k) * norm);
    let (mut x1, mut x2, mut y1, mut y2) = (0.0, 0.0, 0.0, 0.0);
    let mut accel: Vec<f64> = (0..n)
        .map(|_| {
            let x = rng.gaussian();
            let y = b0 * x + b1 * x1 + b2 * x2 - a1 * y1 - a2 * y2;
            x2 = x1;
            x1 = x;
            y2 = y1;
            y1 = y;
            y
        })
        .collect();
    let rms = (accel.iter().map(|a| a * a).sum::<f64>() / n as f64).sqrt();
    if rms > 0.0 {
        for a in &mut accel {
            *a *= rms_mps2 / rms;
        }
    }
    Pulse::Tabulated(Tabulated::from_accel(dt, accel, duration_s, true))
}

/// The smooth ramp of a sustained excitation: `½(1 − cos πt/ramp)` up over the first `ramp_s`,
/// 1 between, and down over the last `ramp_s` of `duration_s`. A shaker controller starts
/// and stops a test this way so that no step of acceleration shocks the table.
fn ramp(t: f64, duration_s: f64, ramp_s: f64) -> f64 {
    let edge = t.min(duration_s - t);
    if edge <= 0.0 {
        0.0
    } else if edge < ramp_s {
        0.5 * (1.0 - (PI * edge / ramp_s).cos())
    } else {
        1.0
    }
}

/// Sustained excitations are tabulated this finely: 200 points per cycle of the highest
/// frequency keep the linear interpolation within 1.3e-4 of the amplitude
/// (`(2π/200)²/8`), and never coarser than 0.1 ms.
fn sustained_dt(f_max_hz: f64) -> f64 {
    (1.0 / (200.0 * f_max_hz)).min(1e-4)
}

/// Checks a sustained excitation's frequencies, duration and ramp; the message names the flag.
pub fn check_sustained(freqs_hz: &[f64], duration_s: f64, ramp_s: f64) -> Result<(), String> {
    for &f in freqs_hz {
        if !(f.is_finite() && (0.5..=2000.0).contains(&f)) {
            return Err(format!("frequency {f} Hz is out of range: [0.5, 2000]"));
        }
    }
    if !(ramp_s.is_finite() && ramp_s >= 0.0 && 2.0 * ramp_s <= duration_s) {
        return Err(format!(
            "ramp {ramp_s} s is out of range: [0, half the excitation's {duration_s} s]"
        ));
    }
    Ok(())
}

/// A sine dwell of the base acceleration, `A·r(t)·sin 2πft` over `duration_s` with the
/// ramp `r` of `ramp_s` at both ends: the base ends at rest (the small constant the ramps
/// leave in the velocity is removed, as for a recorded pulse).
pub fn sine(amplitude_mps2: f64, freq_hz: f64, duration_s: f64, ramp_s: f64) -> Pulse {
    let w = 2.0 * PI * freq_hz;
    sustained(amplitude_mps2, freq_hz, duration_s, ramp_s, |t| w * t)
}

/// A logarithmic sweep of the base acceleration from `from_hz` to `to_hz` over `duration_s`
/// (the shaker's usual sweep: equal time per octave), amplitude `A` with the ramps of
/// [`sine`]. Instantaneous frequency `f(t) = f₁ (f₂/f₁)^(t/D)`, phase its integral
/// `2π f₁ D (e^{t ln(f₂/f₁)/D} − 1) / ln(f₂/f₁)`.
pub fn sweep(amplitude_mps2: f64, from_hz: f64, to_hz: f64, duration_s: f64, ramp_s: f64) -> Pulse {
    let l = (to_hz / from_hz).ln();
    let phase = move |t: f64| {
        if l.abs() < 1e-12 {
            2.0 * PI * from_hz * t
        } else {
            2.0 * PI * from_hz * duration_s * ((t * l / duration_s).exp() - 1.0) / l
        }
    };
    sustained(
        amplitude_mps2,
        from_hz.max(to_hz),
        duration_s,
        ramp_s,
        phase,
    )
}

/// The instantaneous frequency of [`sweep`] at `t`, Hz.
pub fn sweep_freq(from_hz: f64, to_hz: f64, duration_s: f64, t: f64) -> f64 {
    from_hz * (to_hz / from_hz).powf((t / duration_s).clamp(0.0, 1.0))
}

fn sustained(
    amplitude: f64,
    f_max_hz: f64,
    duration_s: f64,
    ramp_s: f64,
    phase: impl Fn(f64) -> f64,
) -> Pulse {
    let dt = sustained_dt(f_max_hz);
    let n = (duration_s / dt).ceil() as usize + 1;
    let accel = (0..n)
        .map(|i| {
            let t = i as f64 * dt;
            amplitude * ramp(t, duration_s, ramp_s) * phase(t).sin()
        })
        .collect();
    Pulse::Tabulated(Tabulated::from_accel(dt, accel, duration_s, true))
}

/// Second-impulse amplitude ratio of the shaker pulse for a shaker damping ζ_s (6.1).
pub fn shaker_second_impulse_ratio(zeta_s: f64) -> f64 {
    (-zeta_s * PI / (1.0 - zeta_s * zeta_s).sqrt()).exp()
}

fn tabulate(resp: Vec<(f64, f64)>, tau_s: f64, amplitude: f64) -> Pulse {
    let dt = resp.get(1).map(|r| r.0).unwrap_or(1e-5);
    let accel: Vec<f64> = resp.into_iter().map(|r| r.1).collect();
    // The shaker returns to rest by itself, so no velocity correction is needed.
    Pulse::Tabulated(Tabulated::from_accel(dt, accel, tau_s, false).scaled_to_peak(amplitude))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check_consistency(p: &Pulse, t_end: f64) {
        // Velocity is the integral of acceleration, displacement of velocity.
        let n = 20000;
        let h = t_end / n as f64;
        let (mut v, mut x) = (0.0, 0.0);
        let mut prev = p.at(0.0);
        for i in 1..=n {
            let t = i as f64 * h;
            let cur = p.at_left(t);
            v += 0.5 * h * (prev.accel_mps2 + cur.accel_mps2);
            x += 0.5 * h * (prev.vel_mps + cur.vel_mps);
            prev = p.at(t);
        }
        let end = p.at(t_end);
        let scale = p.peak_accel().max(1e-12) * t_end;
        assert!(
            (end.vel_mps - v).abs() < 1e-5 * scale,
            "{p:?}: v {} vs {v}",
            end.vel_mps
        );
        assert!(
            (end.disp_m - x).abs() < 1e-5 * scale * t_end,
            "{p:?}: x {} vs {x}",
            end.disp_m
        );
    }

    #[test]
    fn analytic_pulses_are_consistent() {
        check_consistency(
            &Pulse::VersedSine {
                amplitude_m: 1e-3,
                tau_s: 0.025,
            },
            0.05,
        );
        for shape in [Shape::VersedSine, Shape::HalfSine, Shape::Rectangular] {
            check_consistency(
                &Pulse::Acceleration {
                    shape,
                    amplitude_mps2: 9.81,
                    tau_s: 0.011,
                },
                0.03,
            );
        }
    }

    #[test]
    fn versed_sine_is_3_2() {
        let p = Pulse::VersedSine {
            amplitude_m: 2.0,
            tau_s: 1.0,
        };
        assert_eq!(p.at(0.5).disp_m, 2.0);
        assert!(p.at(1.0).disp_m.abs() < 1e-15);
        assert_eq!(p.at(1.5), BaseMotion::default());
        assert!((p.peak_accel() - 4.0 * PI * PI).abs() < 1e-12);
        // acceleration jumps at the ends: right limit at 0, left limit at τ
        assert!((p.at(0.0).accel_mps2 - 4.0 * PI * PI).abs() < 1e-9);
        assert!((p.at_left(1.0).accel_mps2 - 4.0 * PI * PI).abs() < 1e-9);
        assert_eq!(p.at(1.0).accel_mps2, 0.0);
    }

    #[test]
    fn shaker_pulse_has_little_residual() {
        let tau = 0.025;
        let single = decaying_sine(10.0, tau, SHAKER_ZETA);
        let double = shaker_pulse(10.0, tau, SHAKER_ZETA);
        let ring = |p: &Pulse| {
            (0..2000)
                .map(|i| p.at(2.5 * tau + i as f64 * 1e-5).accel_mps2.abs())
                .fold(0.0, f64::max)
        };
        // The second impulse cancels the ringing (6.2.2, fig. 6.5).
        assert!(
            ring(&double) < 0.1 * ring(&single),
            "{} {}",
            ring(&double),
            ring(&single)
        );
        assert!((shaker_second_impulse_ratio(SHAKER_ZETA) - 0.77).abs() < 0.005);
        assert!((double.peak_accel() - 10.0).abs() < 1e-9);
        // The shaker table returns to rest.
        let end = double.at(double.end_s() + 1.0);
        assert!(end.vel_mps.abs() < 1e-4 * 10.0 * tau, "{end:?}");
        check_consistency(&double, 0.1);
    }

    /// Largest |ξ̈| of `p` over `[from, to)` s, sampled every 10 µs.
    fn ringing(p: &Pulse, from: f64, to: f64) -> f64 {
        let n = ((to - from) / 1e-5) as usize;
        (0..n)
            .map(|i| p.at(from + i as f64 * 1e-5).accel_mps2.abs())
            .fold(0.0, f64::max)
    }

    #[test]
    fn the_shaker_rings_at_its_loaded_frequency_and_damping() {
        for added in [0.0, 1.0, 2.0] {
            let shaker = Shaker::THESIS.with_added_mass(added);
            let single = ShakerDrive {
                ratio: 0.0,
                ..ShakerDrive::LAB
            };
            let p = shaker_driven(10.0, &shaker, &single);
            // Free ringing after the drive pulse: upward zero crossings one damped period
            // apart, successive positive peaks in the ratio e^{−2πζ/√(1−ζ²)}.
            let dt = 1e-5;
            let a = |t: f64| p.at(t).accel_mps2;
            let mut ups = Vec::new();
            let mut peaks = Vec::new();
            let (mut t, mut best) = (0.01, 0.0f64);
            while t < 0.5 {
                let (a0, a1) = (a(t), a(t + dt));
                if a0 < 0.0 && a1 >= 0.0 {
                    ups.push(t + dt * a0 / (a0 - a1));
                    if best > 0.0 {
                        peaks.push(best);
                    }
                    best = 0.0;
                }
                best = best.max(a1);
                t += dt;
            }
            let fd = (ups.len() - 1) as f64 / (ups[ups.len() - 1] - ups[0]);
            let z = shaker.zeta();
            let want_fd = shaker.natural_hz() * (1.0 - z * z).sqrt();
            assert!(
                (fd / want_fd - 1.0).abs() < 1e-6,
                "{added} kg: {fd} vs {want_fd} Hz"
            );
            let n = peaks.len() - 1;
            let decrement = (peaks[1] / peaks[n]).ln() / (n - 1) as f64;
            let zeta = decrement / (4.0 * PI * PI + decrement * decrement).sqrt();
            assert!((zeta / z - 1.0).abs() < 1e-4, "{added} kg: ζ {zeta} vs {z}");
        }
        // Added mass: 30.2 and 34.6 ms effective durations (the thesis: 30 and 35 ms).
        let tau = |m: f64| Shaker::THESIS.with_added_mass(m).effective_duration_s();
        assert!((tau(0.0) - 0.025).abs() < 1e-12);
        assert!((tau(1.0) - 0.030).abs() < 0.0005, "{}", tau(1.0));
        assert!((tau(2.0) - 0.035).abs() < 0.0005, "{}", tau(2.0));
    }

    #[test]
    fn the_labs_drive_cancels_only_the_unloaded_shakers_ringing() {
        let single = ShakerDrive {
            ratio: 0.0,
            ..ShakerDrive::LAB
        };
        let residual = |shaker: &Shaker, drive: &ShakerDrive| {
            // Ringing after both pulses (and their 5 ms), over that of the first alone: the
            // pulses scale to the same peak, so compare at one drive level.
            let from = drive.spacing_s + drive.width_s + 0.01;
            let a = shaker_driven(1.0, shaker, drive);
            let b = shaker_driven(1.0, shaker, &single);
            let (pa, pb) = (ringing(&a, 0.0, from), ringing(&b, 0.0, from));
            (ringing(&a, from, from + 0.3) / pa) / (ringing(&b, from, from + 0.3) / pb)
        };
        // 6.2.2: 0.77 at 0.025 s leaves the unloaded shaker within 2 % of still (1.0 %: the
        // exact match is 0.769 at 25.09 ms).
        let unloaded = Shaker::THESIS;
        let r = residual(&unloaded, &ShakerDrive::LAB);
        assert!(r < 0.02, "unloaded: {r}");
        // The same file with 1 kg and 2 kg added no longer cancels it; a matched one does.
        for added in [1.0, 2.0] {
            let loaded = unloaded.with_added_mass(added);
            let lab = residual(&loaded, &ShakerDrive::LAB);
            let matched = residual(&loaded, &ShakerDrive::matched(&loaded));
            // 48 % and 76 % of the single pulse's ringing is left.
            assert!(lab > 0.4, "{added} kg, the lab's drive: {lab}");
            assert!(matched < 0.005, "{added} kg, matched: {matched}");
        }
        let m = ShakerDrive::matched(&unloaded);
        assert!(
            (m.ratio - 0.77).abs() < 0.005 && (m.spacing_s - 0.025).abs() < 1e-4,
            "{m:?}"
        );
    }

    #[test]
    fn a_sine_dwell_has_its_amplitude_and_frequency_and_ends_at_rest() {
        let p = sine(0.6, 17.75, 2.0, 0.3);
        // Full amplitude between the ramps, nothing before the onset or after the end.
        let peak = (0..20_000)
            .map(|i| p.at(0.5 + i as f64 * 5e-5).accel_mps2.abs())
            .fold(0.0, f64::max);
        assert!((peak - 0.6).abs() < 1e-3, "{peak}");
        // The constant removed so that the base ends at rest is tiny against the amplitude.
        assert!(p.at(0.0).accel_mps2.abs() < 1e-4 * 0.6, "{:?}", p.at(0.0));
        let end = p.at(2.5);
        assert_eq!(end.accel_mps2, 0.0);
        // The offset removed is tiny against the amplitude, and the base stops.
        assert!(end.vel_mps.abs() < 1e-12, "{end:?}");
        // Zero crossings a half period apart.
        let up: Vec<f64> = (1..40_000)
            .map(|i| 0.5 + i as f64 * 2.5e-5)
            .filter(|&t| p.at(t - 2.5e-5).accel_mps2 < 0.0 && p.at(t).accel_mps2 >= 0.0)
            .collect();
        let period = (up[up.len() - 1] - up[0]) / (up.len() - 1) as f64;
        assert!((period * 17.75 - 1.0).abs() < 1e-3, "{period}");
        check_consistency(&p, 2.0);
    }

    #[test]
    fn a_log_sweep_passes_each_octave_in_equal_time() {
        let (f1, f2, d) = (5.0, 40.0, 6.0);
        let p = sweep(1.0, f1, f2, d, 0.3);
        // 3 octaves in 6 s: 10 Hz at 2 s, 20 Hz at 4 s.
        assert!((sweep_freq(f1, f2, d, 2.0) - 10.0).abs() < 1e-9);
        assert!((sweep_freq(f1, f2, d, 4.0) - 20.0).abs() < 1e-9);
        // The local period of the acceleration near 4 s is 1/20 s.
        let ups: Vec<f64> = (1..20_000)
            .map(|i| 3.9 + i as f64 * 1e-5)
            .filter(|&t| p.at(t - 1e-5).accel_mps2 < 0.0 && p.at(t).accel_mps2 >= 0.0)
            .collect();
        let local = ups[1] - ups[0];
        assert!((local * 20.0 - 1.0).abs() < 0.03, "{local}");
        check_consistency(&p, d);
        assert!(check_sustained(&[5.0, 40.0], 6.0, 0.3).is_ok());
        assert!(check_sustained(&[0.0], 6.0, 0.3).is_err());
        assert!(check_sustained(&[5.0], 0.4, 0.3).is_err());
    }

    #[test]
    fn tabulated_removes_offset_when_asked() {
        let acc: Vec<f64> = (0..1000)
            .map(|i| 0.05 + if i < 100 { 10.0 } else { 0.0 })
            .collect();
        let tab = Tabulated::from_accel(1e-4, acc, 0.01, true);
        let p = Pulse::Tabulated(tab);
        assert!(p.at(1.0).vel_mps.abs() < 1e-12);
    }
}
