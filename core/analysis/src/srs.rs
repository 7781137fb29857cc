//! Shock response spectrum with the ramp-invariant (Smallwood) digital filter of
//! ISO 18431-4, as used by endaq, pyYeti and Irvine's vibrationdata.
//!
//! Each natural frequency is a single-degree-of-freedom oscillator on the moving base,
//! `z'' + 2ζω z' + ω² z = −y''` with `z = x − y`. The filter is exact for base
//! accelerations that are linear between samples, so the response at the sample
//! instants matches a first-order-hold simulation to round-off.

use std::f64::consts::PI;

use crate::error::{AnalysisError, Result, check_dt, check_positive, check_range, check_signal};

/// A second-order IIR filter `b[0..3] / a[0..3]` (with `a[0] = 1`), run like
/// `scipy.signal.lfilter` (direct form II transposed, zero initial state).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SmallwoodFilter {
    /// Numerator coefficients.
    pub b: [f64; 3],
    /// Denominator coefficients, `a[0] = 1`.
    pub a: [f64; 3],
}

fn check_oscillator(fn_hz: f64, zeta: f64, dt: f64) -> Result<()> {
    check_dt(dt)?;
    check_positive("natural frequency", fn_hz)?;
    check_range("zeta", zeta, 0.0, 1.0 - 1e-12, "must be in [0, 1)")?;
    let nyquist = 0.5 / dt;
    if fn_hz >= nyquist {
        return Err(AnalysisError::AboveNyquist {
            frequency: fn_hz,
            nyquist,
        });
    }
    Ok(())
}

/// The common denominator `[1, −2e^−A cos B, e^−2A]` with `A = ζωT`, `B = ω_d T`.
fn denominator(omega: f64, zeta: f64, dt: f64) -> [f64; 3] {
    let a = zeta * omega * dt;
    let b = omega * dt * (1.0 - zeta * zeta).sqrt();
    [1.0, -2.0 * (-a).exp() * b.cos(), (-2.0 * a).exp()]
}

/// 4×4 matrix exponential by scaling and squaring of a Taylor series. Only used on small,
/// well-scaled matrices (norm about 1 after the state scaling in `state_space_numerator`).
fn expm4(m: [[f64; 4]; 4]) -> [[f64; 4]; 4] {
    let mul = |p: &[[f64; 4]; 4], q: &[[f64; 4]; 4]| {
        let mut r = [[0.0; 4]; 4];
        for i in 0..4 {
            for j in 0..4 {
                r[i][j] = (0..4).map(|k| p[i][k] * q[k][j]).sum();
            }
        }
        r
    };
    let norm = (0..4)
        .map(|j| (0..4).map(|i| m[i][j].abs()).sum::<f64>())
        .fold(0.0, f64::max);
    let squarings = if norm > 0.5 {
        (norm / 0.5).log2().ceil() as i32
    } else {
        0
    };
    let scale = 0.5f64.powi(squarings);
    let mut ms = m;
    ms.iter_mut().flatten().for_each(|v| *v *= scale);
    let mut result = [[0.0; 4]; 4];
    let mut term = [[0.0; 4]; 4];
    for i in 0..4 {
        result[i][i] = 1.0;
        term[i][i] = 1.0;
    }
    // ‖ms‖ ≤ ½, so 20 terms leave a remainder below 1e-25.
    for k in 1..=20 {
        term = mul(&term, &ms);
        term.iter_mut().flatten().for_each(|v| *v /= k as f64);
        for i in 0..4 {
            for j in 0..4 {
                result[i][j] += term[i][j];
            }
        }
    }
    for _ in 0..squarings {
        result = mul(&result, &result);
    }
    result
}

/// Ramp-invariant numerator for the output `c·q` of the oscillator with state
/// `q = [ω z, z']`, computed from the exact first-order-hold discretisation.
///
/// The closed-form relative-displacement coefficients subtract terms of order
/// `1/(ω³T)` to get a result of order `T²`, losing about `3·log10(1/(ωT))` digits
/// (7 at 10 Hz, 10 at 1 Hz for 10 kHz sampling). The discretisation here is built from
/// a Taylor series, so nothing cancels beyond a factor of a few.
fn state_space_numerator(omega: f64, zeta: f64, dt: f64, c: [f64; 2]) -> [f64; 3] {
    // q' = F q + G u with F = ω[[0, 1], [−1, −2ζ]], G = [0, −1]; the input is
    // u_k + (u_{k+1} − u_k) s/T on a step, so augment with u and its increment.
    let wt = omega * dt;
    let m = [
        [0.0, wt, 0.0, 0.0],
        [-wt, -2.0 * zeta * wt, -dt, 0.0],
        [0.0, 0.0, 0.0, 1.0],
        [0.0, 0.0, 0.0, 0.0],
    ];
    let e = expm4(m);
    let phi = [[e[0][0], e[0][1]], [e[1][0], e[1][1]]];
    // q_{k+1} = Φ q_k + Γa u_k + Γb (u_{k+1} − u_k)
    let gamma_a = [e[0][2], e[1][2]];
    let gamma_b = [e[0][3], e[1][3]];
    // H(z) = c·adj(zI − Φ)(z p + r) / det(zI − Φ) with p = Γb, r = Γa − Γb and
    // adj(zI − Φ) = zI − Ψ.
    let psi = [[phi[1][1], -phi[0][1]], [-phi[1][0], phi[0][0]]];
    let p = gamma_b;
    let r = [gamma_a[0] - gamma_b[0], gamma_a[1] - gamma_b[1]];
    let dot = |u: [f64; 2], v: [f64; 2]| u[0] * v[0] + u[1] * v[1];
    let apply = |mm: [[f64; 2]; 2], v: [f64; 2]| {
        [
            mm[0][0] * v[0] + mm[0][1] * v[1],
            mm[1][0] * v[0] + mm[1][1] * v[1],
        ]
    };
    [
        dot(c, p),
        dot(c, r) - dot(c, apply(psi, p)),
        -dot(c, apply(psi, r)),
    ]
}

impl SmallwoodFilter {
    /// Absolute acceleration `x''` of the mass for a base acceleration input, with the
    /// ISO 18431-4 / Smallwood closed-form coefficients (`A = ζωT`, `B = ω_d T`):
    /// `b = [1 − e^−A sinB/B, 2e^−A(sinB/B − cosB), e^−2A − e^−A sinB/B]`.
    ///
    /// `fn_hz` must be below Nyquist and `0 ≤ ζ < 1`.
    pub fn absolute_acceleration(fn_hz: f64, zeta: f64, dt: f64) -> Result<Self> {
        check_oscillator(fn_hz, zeta, dt)?;
        let omega = 2.0 * PI * fn_hz;
        let a = zeta * omega * dt;
        let b = omega * dt * (1.0 - zeta * zeta).sqrt();
        let e = (-a).exp();
        let sinc = b.sin() / b;
        Ok(Self {
            b: [1.0 - e * sinc, 2.0 * e * (sinc - b.cos()), e * e - e * sinc],
            a: denominator(omega, zeta, dt),
        })
    }

    /// Relative displacement `z = x − y` (m for an input in m/s²) for a base acceleration
    /// input: the same ramp-invariant filter as the ISO closed form, with the numerator
    /// computed without its cancellation at low `fn·dt`.
    pub fn relative_displacement(fn_hz: f64, zeta: f64, dt: f64) -> Result<Self> {
        check_oscillator(fn_hz, zeta, dt)?;
        let omega = 2.0 * PI * fn_hz;
        Ok(Self {
            b: state_space_numerator(omega, zeta, dt, [1.0 / omega, 0.0]),
            a: denominator(omega, zeta, dt),
        })
    }

    /// Relative velocity `z'` for a base acceleration input (ramp-invariant).
    pub fn relative_velocity(fn_hz: f64, zeta: f64, dt: f64) -> Result<Self> {
        check_oscillator(fn_hz, zeta, dt)?;
        let omega = 2.0 * PI * fn_hz;
        Ok(Self {
            b: state_space_numerator(omega, zeta, dt, [0.0, 1.0]),
            a: denominator(omega, zeta, dt),
        })
    }

    /// Filter `x` from zero initial state, like `scipy.signal.lfilter(b, a, x)`.
    pub fn filter(&self, x: &[f64]) -> Vec<f64> {
        let mut state = BiquadState::default();
        x.iter().map(|&u| state.step(self, u)).collect()
    }

    /// Steady-state gain at frequency `f_hz` for sample interval `dt`, `|H(e^{iωT})|`.
    pub fn gain(&self, f_hz: f64, dt: f64) -> f64 {
        let theta = 2.0 * PI * f_hz * dt;
        let eval = |c: &[f64; 3]| {
            let re = c[0] + c[1] * theta.cos() + c[2] * (2.0 * theta).cos();
            let im = -c[1] * theta.sin() - c[2] * (2.0 * theta).sin();
            re.hypot(im)
        };
        eval(&self.b) / eval(&self.a)
    }
}

#[derive(Debug, Default, Clone, Copy)]
struct BiquadState {
    s1: f64,
    s2: f64,
}

impl BiquadState {
    #[inline]
    fn step(&mut self, f: &SmallwoodFilter, u: f64) -> f64 {
        let y = f.b[0] * u + self.s1;
        self.s1 = f.b[1] * u - f.a[1] * y + self.s2;
        self.s2 = f.b[2] * u - f.a[2] * y;
        y
    }
}

/// Time history of the absolute acceleration of an oscillator on the base, like endaq's
/// `absolute_acceleration`.
pub fn absolute_acceleration_response(
    base_accel: &[f64],
    dt: f64,
    fn_hz: f64,
    zeta: f64,
) -> Result<Vec<f64>> {
    check_signal("base_accel", base_accel)?;
    Ok(SmallwoodFilter::absolute_acceleration(fn_hz, zeta, dt)?.filter(base_accel))
}

/// Time history of the relative displacement `z = x − y` of an oscillator on the base,
/// like endaq's `relative_displacement`. A positive pulse drives `z` negative first.
pub fn relative_displacement_response(
    base_accel: &[f64],
    dt: f64,
    fn_hz: f64,
    zeta: f64,
) -> Result<Vec<f64>> {
    check_signal("base_accel", base_accel)?;
    Ok(SmallwoodFilter::relative_displacement(fn_hz, zeta, dt)?.filter(base_accel))
}

/// Which response the spectrum reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SrsResponse {
    /// Absolute acceleration of the mass, in the units of the input (endaq `'srs'`).
    #[default]
    AbsoluteAcceleration,
    /// Relative displacement `z = x − y`, in input units × s² (m for m/s²).
    RelativeDisplacement,
    /// Pseudo-velocity `ω·z`, in input units × s (endaq `'pvss'`).
    PseudoVelocity,
}

/// Settings of [`shock_response_spectrum`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SrsOptions {
    /// Damping ratio ζ of every oscillator, `0 ≤ ζ < 1` (0.05 is the usual Q = 10).
    pub zeta: f64,
    /// Response reported.
    pub response: SrsResponse,
    /// Length of the residual window after the record, in damped periods of each
    /// natural frequency. One full period holds both the positive and the negative
    /// extreme of the free vibration, so the residual equals the free-vibration
    /// amplitude as the classical definition has it; endaq uses half of the *longest*
    /// period, which misses the opposite-sign extreme. Must be ≥ 0.
    pub residual_periods: f64,
}

impl Default for SrsOptions {
    fn default() -> Self {
        Self {
            zeta: 0.05,
            response: SrsResponse::AbsoluteAcceleration,
            residual_periods: 1.0,
        }
    }
}

/// The spectrum at one natural frequency. Values are sample maxima of the response
/// (no interpolation between samples, as endaq, pyYeti and Irvine do).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SrsPoint {
    /// Natural frequency in Hz.
    pub frequency: f64,
    /// Max |response| during the record.
    pub primary: f64,
    /// Max |response| after the record (free vibration from the final state over the
    /// residual window).
    pub residual: f64,
    /// `max(primary, residual)`.
    pub maximax: f64,
    /// Largest positive response, primary or residual.
    pub positive: f64,
    /// Most negative response, primary or residual (a signed value ≤ 0).
    pub negative: f64,
}

/// Shock response spectrum of a base acceleration record sampled every `dt`.
///
/// For each natural frequency the ramp-invariant filter runs over the record (primary)
/// and then over zeros for `residual_periods` damped periods (residual). Frequencies must
/// be positive and below Nyquist; for accurate sample maxima keep `fn ≤ fs/10`, or
/// upsample the record first. The residual window of one frequency may not exceed 1e8
/// samples.
///
/// The biquad recursion limits the relative accuracy to about `1e-16/(ω·dt)²`
/// (1e-9 at 0.5 Hz for 10 kHz sampling).
pub fn shock_response_spectrum(
    base_accel: &[f64],
    dt: f64,
    frequencies: &[f64],
    options: &SrsOptions,
) -> Result<Vec<SrsPoint>> {
    check_signal("base_accel", base_accel)?;
    check_dt(dt)?;
    check_range(
        "residual_periods",
        options.residual_periods,
        0.0,
        1e6,
        "must be in [0, 1e6]",
    )?;
    frequencies
        .iter()
        .map(|&fn_hz| srs_point(base_accel, dt, fn_hz, options))
        .collect()
}

/// Bounds the work of one frequency, so a near-zero natural frequency is an error rather
/// than a hang.
const MAX_RESIDUAL_SAMPLES: f64 = 1e8;

fn srs_point(base_accel: &[f64], dt: f64, fn_hz: f64, options: &SrsOptions) -> Result<SrsPoint> {
    let zeta = options.zeta;
    let omega = 2.0 * PI * fn_hz;
    let (filter, scale) = match options.response {
        SrsResponse::AbsoluteAcceleration => (
            SmallwoodFilter::absolute_acceleration(fn_hz, zeta, dt)?,
            1.0,
        ),
        SrsResponse::RelativeDisplacement => (
            SmallwoodFilter::relative_displacement(fn_hz, zeta, dt)?,
            1.0,
        ),
        SrsResponse::PseudoVelocity => (
            SmallwoodFilter::relative_displacement(fn_hz, zeta, dt)?,
            omega,
        ),
    };
    let mut state = BiquadState::default();
    let (mut p_max, mut p_min) = (0.0_f64, 0.0_f64);
    for &u in base_accel {
        let y = state.step(&filter, u);
        p_max = p_max.max(y);
        p_min = p_min.min(y);
    }
    let damped_period = 1.0 / (fn_hz * (1.0 - zeta * zeta).sqrt());
    let residual_samples = (options.residual_periods * damped_period / dt).ceil();
    if residual_samples > MAX_RESIDUAL_SAMPLES {
        return Err(AnalysisError::InvalidParameter {
            name: "natural frequency",
            value: fn_hz,
            reason: "its residual window exceeds 1e8 samples",
        });
    }
    let (mut r_max, mut r_min) = (0.0_f64, 0.0_f64);
    for _ in 0..residual_samples as usize {
        let y = state.step(&filter, 0.0);
        r_max = r_max.max(y);
        r_min = r_min.min(y);
    }
    let primary = scale * p_max.max(-p_min);
    let residual = scale * r_max.max(-r_min);
    Ok(SrsPoint {
        frequency: fn_hz,
        primary,
        residual,
        maximax: primary.max(residual),
        positive: scale * p_max.max(r_max),
        negative: scale * p_min.min(r_min),
    })
}

/// Log-spaced natural frequencies `f_min·2^(k/bins_per_octave)` for `k = 0, 1, …` up to
/// and including `f_max` (within 1e-9 relative).
///
/// endaq's default is `f_min = 0.5`, 12 bins per octave, up to (but excluding) Nyquist.
pub fn log_frequencies(f_min: f64, f_max: f64, bins_per_octave: f64) -> Result<Vec<f64>> {
    check_positive("f_min", f_min)?;
    check_positive("f_max", f_max)?;
    check_positive("bins_per_octave", bins_per_octave)?;
    if f_max < f_min {
        return Err(AnalysisError::InvalidParameter {
            name: "f_max",
            value: f_max,
            reason: "must be ≥ f_min",
        });
    }
    let count = (bins_per_octave * (f_max / f_min).log2() + 1e-9).floor();
    if count > 1e7 {
        return Err(AnalysisError::InvalidParameter {
            name: "bins_per_octave",
            value: bins_per_octave,
            reason: "gives more than 1e7 frequencies",
        });
    }
    Ok((0..=count as usize)
        .map(|k| f_min * (k as f64 / bins_per_octave).exp2())
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    const G: f64 = 9.80665;

    fn rel(a: f64, b: f64) -> f64 {
        (a - b).abs() / b.abs()
    }

    /// 1 g, 11 ms half-sine at t = 0 in a 1 s record at 10 kHz (notes section 1).
    fn half_sine_11ms() -> Vec<f64> {
        let dt = 1e-4;
        (0..10_000)
            .map(|n| {
                let t = n as f64 * dt;
                if t <= 0.011 {
                    (PI * t / 0.011).sin()
                } else {
                    0.0
                }
            })
            .collect()
    }

    #[test]
    fn iso_closed_form_matches_state_space_discretisation() {
        for &(fn_hz, zeta) in &[(1.0, 0.05), (10.0, 0.05), (100.0, 0.0), (1000.0, 0.3)] {
            let omega = 2.0 * PI * fn_hz;
            let iso = SmallwoodFilter::absolute_acceleration(fn_hz, zeta, 1e-4).unwrap();
            let ss = state_space_numerator(omega, zeta, 1e-4, [-omega, -2.0 * zeta * omega]);
            for (k, (b_iso, b_ss)) in iso.b.iter().zip(ss).enumerate() {
                // The ISO b0 = 1 − e^−A sinB/B carries an absolute error of ~1e-16.
                assert!(
                    (b_iso - b_ss).abs() < 1e-15 + 1e-12 * b_iso.abs(),
                    "{fn_hz} {k} {b_iso} {b_ss}"
                );
            }
        }
    }

    /// `1 + a1 + a2` without cancellation: `(1 − e^−A)² + 4e^−A sin²(B/2)`.
    fn exact_denominator_sum(fn_hz: f64, zeta: f64, dt: f64) -> f64 {
        let omega = 2.0 * PI * fn_hz;
        let a = zeta * omega * dt;
        let b = omega * dt * (1.0 - zeta * zeta).sqrt();
        (-a).exp_m1().powi(2) + 4.0 * (-a).exp() * (0.5 * b).sin().powi(2)
    }

    #[test]
    fn filters_have_the_right_static_gain() {
        // DC gains: 1 for the absolute acceleration, −1/ω² for the relative displacement,
        // 0 for the relative velocity. The stored `a` sums to about (ωT)² ≈ 1e-7 at
        // 0.5 Hz, so ratios of the stored sums are only good to ~1e-9 there; the
        // numerators are checked against the exact denominator sum instead.
        let dt = 1e-4;
        for &fn_hz in &[0.5, 1.0, 10.0, 100.0, 2000.0] {
            let omega = 2.0 * PI * fn_hz;
            let zeta = 0.05;
            let aa = SmallwoodFilter::absolute_acceleration(fn_hz, zeta, dt).unwrap();
            let rd = SmallwoodFilter::relative_displacement(fn_hz, zeta, dt).unwrap();
            let rv = SmallwoodFilter::relative_velocity(fn_hz, zeta, dt).unwrap();
            let sum = |c: &[f64; 3]| c[0] + c[1] + c[2];
            let exact = exact_denominator_sum(fn_hz, zeta, dt);
            assert!(rel(sum(&aa.a), exact) < 1e-8, "{fn_hz}");
            assert!(rel(sum(&aa.b), exact) < 1e-8, "{fn_hz}");
            assert!(
                rel(sum(&rd.b), -exact / (omega * omega)) < 1e-12,
                "{fn_hz}: {}",
                rel(sum(&rd.b), -exact / (omega * omega))
            );
            let rv_scale = rv.b.iter().map(|v| v.abs()).fold(0.0, f64::max);
            assert!(sum(&rv.b).abs() < 1e-12 * rv_scale, "{fn_hz}");
            // Near resonance the gain of x''/y'' is about √(1 + 4ζ²)/(2ζ) = 10.05.
            if fn_hz <= 100.0 {
                assert!(rel(aa.gain(fn_hz, dt), 10.05) < 1e-3, "{fn_hz}");
            }
        }
    }

    #[test]
    fn endaq_half_sine_table_zeta_005() {
        let x = half_sine_11ms();
        let freqs = [10.0, 100.0, 1000.0];
        let srs = shock_response_spectrum(&x, 1e-4, &freqs, &SrsOptions::default()).unwrap();
        // endaq `srs`, and two-sided neg / pos.
        let expect = [
            (0.405147, 0.346186),
            (1.591175, 0.873014),
            (1.007491, 0.041949),
        ];
        for (p, &(maximax, neg)) in srs.iter().zip(&expect) {
            assert!(rel(p.maximax, maximax) < 2e-6, "{p:?}");
            assert!(rel(p.positive, maximax) < 2e-6, "{p:?}");
            assert!(rel(-p.negative, neg) < 2e-5, "{p:?}");
        }
        // Relative displacement in mm for 1 g = 9.80665 m/s².
        let xg: Vec<f64> = x.iter().map(|v| v * G).collect();
        let opts = SrsOptions {
            response: SrsResponse::RelativeDisplacement,
            ..SrsOptions::default()
        };
        let rd = shock_response_spectrum(&xg, 1e-4, &freqs, &opts).unwrap();
        assert!(rel(rd[0].maximax * 1e3, 1.001377) < 2e-6);
        assert!(rel(rd[0].negative * 1e3, -1.001377) < 2e-6);
        assert!(rel(rd[0].positive * 1e3, 0.855648) < 2e-6);
        assert!(rel(rd[1].maximax * 1e3, 0.039444) < 2e-5);
        assert!(rel(rd[2].maximax * 1e3, 0.000250) < 2e-3);
        let opts = SrsOptions {
            response: SrsResponse::PseudoVelocity,
            ..SrsOptions::default()
        };
        let pv = shock_response_spectrum(&xg, 1e-4, &freqs, &opts).unwrap();
        for (p, e) in pv.iter().zip([0.062918, 0.024783, 0.001572]) {
            assert!(rel(p.maximax, e) < 5e-4, "{p:?}");
        }
    }

    /// Unit pulse of duration τ sampled at `n` points per τ; the record is the pulse.
    fn pulse(kind: &str, n: usize) -> (Vec<f64>, f64) {
        let tau = 1.0;
        let dt = tau / n as f64;
        let x = (0..=n)
            .map(|k| {
                let s = k as f64 / n as f64;
                match kind {
                    "half-sine" => (PI * s).sin(),
                    "versed-sine" => 0.5 * (1.0 - (2.0 * PI * s).cos()),
                    // The filter reads each edge as a one-sample ramp; half-height end
                    // samples centre those ramps on 0 and τ, so the pulse area is τ.
                    _ if k == 0 || k == n => 0.5,
                    _ => 1.0,
                }
            })
            .collect();
        (x, dt)
    }

    fn srs_at(kind: &str, r: f64, zeta: f64) -> SrsPoint {
        let (x, dt) = pulse(kind, 4000);
        let opts = SrsOptions {
            zeta,
            ..SrsOptions::default()
        };
        shock_response_spectrum(&x, dt, &[r], &opts).unwrap()[0]
    }

    /// r = τ/T and primary / residual / maximax.
    type UndampedRow = (f64, [f64; 3]);

    #[test]
    // The tables quote π/2 as 1.5708, as the notes print it.
    #[allow(clippy::approx_constant)]
    fn undamped_pulse_tables() {
        // Notes section 3: primary / residual / maximax for ζ = 0.
        let table: [(&str, [UndampedRow; 8]); 3] = [
            (
                "half-sine",
                [
                    (0.1, [0.1225, 0.3963, 0.3963]),
                    (0.2, [0.4529, 0.7705, 0.7705]),
                    (0.5, [1.5708, 1.5708, 1.5708]),
                    (0.8, [1.7683, 1.6595, 1.7683]),
                    (1.0, [1.7321, 1.3333, 1.7321]),
                    (1.5, [1.5000, 0.0000, 1.5000]),
                    (2.0, [1.2681, 0.5333, 1.2681]),
                    (3.0, [1.1699, 0.3429, 1.1699]),
                ],
            ),
            (
                "versed-sine",
                [
                    (0.1, [0.0965, 0.3121, 0.3121]),
                    (0.2, [0.3599, 0.6123, 0.6123]),
                    (0.5, [1.3333, 1.3333, 1.3333]),
                    (0.8, [1.6601, 1.6327, 1.6601]),
                    (1.0, [1.7051, 1.5708, 1.7051]),
                    (1.5, [1.5625, 0.8000, 1.5625]),
                    (2.0, [1.3333, 0.0000, 1.3333]),
                    (3.0, [1.0000, 0.0000, 1.0000]),
                ],
            ),
            (
                "rectangular",
                [
                    (0.1, [0.1910, 0.6180, 0.6180]),
                    (0.2, [0.6910, 1.1756, 1.1756]),
                    (0.5, [2.0000, 2.0000, 2.0000]),
                    (0.8, [2.0000, 1.1756, 2.0000]),
                    (1.0, [2.0000, 0.0000, 2.0000]),
                    (1.5, [2.0000, 2.0000, 2.0000]),
                    (2.0, [2.0000, 0.0000, 2.0000]),
                    (3.0, [2.0000, 0.0000, 2.0000]),
                ],
            ),
        ];
        for (kind, rows) in table {
            for (r, [primary, residual, maximax]) in rows {
                for zeta in [0.0, 1e-9] {
                    let p = srs_at(kind, r, zeta);
                    let tol = 2e-4;
                    assert!((p.primary - primary).abs() < tol, "{kind} r={r} {p:?}");
                    assert!((p.residual - residual).abs() < tol, "{kind} r={r} {p:?}");
                    assert!((p.maximax - maximax).abs() < tol, "{kind} r={r} {p:?}");
                }
            }
        }
    }

    /// r = τ/T, maximax and post-pulse maximum.
    type DampedRow = (f64, f64, f64);

    #[test]
    fn damped_pulse_tables_zeta_005() {
        // Notes section 3, ζ = 0.05: maximax / post-pulse max.
        let table: [(&str, [DampedRow; 7]); 3] = [
            (
                "half-sine",
                [
                    (0.1, 0.3691, 0.3691),
                    (0.2, 0.7176, 0.7176),
                    (0.5, 1.4626, 1.4520),
                    (0.8, 1.6510, 1.3218),
                    (1.0, 1.6238, 1.0647),
                    (2.0, 1.2124, 0.3786),
                    (5.0, 1.0430, 0.1130),
                ],
            ),
            (
                "versed-sine",
                [
                    (0.1, 0.2907, 0.2907),
                    (0.2, 0.5702, 0.5702),
                    (0.5, 1.2418, 1.2311),
                    (0.8, 1.5478, 1.2996),
                    (1.0, 1.5954, 1.2509),
                    (2.0, 1.2872, 0.0775),
                    (5.0, 1.0113, 0.0165),
                ],
            ),
            (
                "rectangular",
                [
                    (0.1, 0.5756, 0.5756),
                    (0.2, 1.0949, 1.0949),
                    (0.5, 1.8588, 1.8547),
                    (0.8, 1.8588, 0.9502),
                    (1.0, 1.8588, 0.2693),
                    (2.0, 1.8588, 0.4661),
                    (5.0, 1.8588, 0.7915),
                ],
            ),
        ];
        for (kind, rows) in table {
            for (r, maximax, residual) in rows {
                let p = srs_at(kind, r, 0.05);
                assert!((p.maximax - maximax).abs() < 1e-3, "{kind} r={r} {p:?}");
                assert!((p.residual - residual).abs() < 1e-3, "{kind} r={r} {p:?}");
            }
        }
        // Peaks of the maximax over r (grid step 0.005 in the notes).
        for (kind, r_peak, peak) in [("half-sine", 0.825, 1.6516), ("versed-sine", 1.02, 1.5957)] {
            let at = srs_at(kind, r_peak, 0.05).maximax;
            assert!((at - peak).abs() < 1e-3, "{kind} {at}");
            for dr in [-0.02, 0.02] {
                assert!(srs_at(kind, r_peak + dr, 0.05).maximax < at, "{kind} {dr}");
            }
        }
    }

    #[test]
    fn time_histories_and_residual_window() {
        let x = half_sine_11ms();
        let aa = absolute_acceleration_response(&x, 1e-4, 100.0, 0.05).unwrap();
        let rd = relative_displacement_response(&x, 1e-4, 100.0, 0.05).unwrap();
        assert_eq!(aa.len(), x.len());
        // z goes negative first for a positive pulse.
        let first = rd.iter().find(|v| v.abs() > 1e-9).unwrap();
        assert!(*first < 0.0);
        // A record that stops mid-pulse leaves the residual to the zero-padding.
        let short = &x[..80];
        let no_residual = SrsOptions {
            residual_periods: 0.0,
            ..SrsOptions::default()
        };
        let p0 = shock_response_spectrum(short, 1e-4, &[10.0], &no_residual).unwrap()[0];
        let p1 = shock_response_spectrum(short, 1e-4, &[10.0], &SrsOptions::default()).unwrap()[0];
        assert_eq!(p0.residual, 0.0);
        assert_eq!(p0.maximax, p0.primary);
        assert!(p1.residual > p1.primary);
    }

    #[test]
    fn log_frequency_helper() {
        let f = log_frequencies(10.0, 80.0, 3.0).unwrap();
        assert_eq!(f.len(), 10);
        assert!((f[9] - 80.0).abs() < 1e-9);
        assert!((f[1] / f[0] - 2f64.powf(1.0 / 3.0)).abs() < 1e-12);
        let endaq = log_frequencies(0.5, 4999.0, 12.0).unwrap();
        assert_eq!(endaq.len(), 160);
        assert!((endaq[159] - 4871.0).abs() < 1.0);
        assert!(log_frequencies(10.0, 5.0, 12.0).is_err());
        assert!(log_frequencies(0.0, 5.0, 12.0).is_err());
    }

    #[test]
    fn bad_input_is_an_error() {
        let x = [0.0, 1.0, 0.0];
        let o = SrsOptions::default();
        assert!(matches!(
            shock_response_spectrum(&x, 1e-4, &[5000.0], &o),
            Err(AnalysisError::AboveNyquist { .. })
        ));
        assert!(shock_response_spectrum(&x, 0.0, &[10.0], &o).is_err());
        assert!(shock_response_spectrum(&[], 1e-4, &[10.0], &o).is_err());
        assert!(shock_response_spectrum(&x, 1e-4, &[-1.0], &o).is_err());
        assert!(shock_response_spectrum(&x, 1e-4, &[1e-6], &o).is_err());
        assert!(shock_response_spectrum(&[f64::NAN], 1e-4, &[10.0], &o).is_err());
        let bad_zeta = SrsOptions { zeta: 1.0, ..o };
        assert!(shock_response_spectrum(&x, 1e-4, &[10.0], &bad_zeta).is_err());
        assert!(
            shock_response_spectrum(&x, 1e-4, &[], &o)
                .unwrap()
                .is_empty()
        );
    }
}
