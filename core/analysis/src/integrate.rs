//! Integration of accelerometer records to velocity and displacement, for offline
//! analysis (the thesis integrated its measured accelerations in MATLAB, section 6.4).
//!
//! Two methods, both zero-phase so peak times are not shifted:
//!
//! - [`integrate_rest_to_rest`]: cumulative trapezoid with baseline correction, for
//!   records that start and end at rest (a shock and its decay, recorded until the
//!   motion has settled). It keeps the low-frequency content and the initial
//!   conditions, and removes a constant accelerometer offset exactly.
//! - [`integrate_fft`]: division by `(iω)` in the frequency domain with a zero-phase
//!   high-pass below a cut-off, for records that do not start at rest (steady
//!   vibration, a window cut out of a longer run). It loses everything below the
//!   cut-off, including the mean position, and treats the record as periodic.

use std::f64::consts::PI;

use realfft::RealFftPlanner;
use realfft::num_complex::Complex64;

use crate::error::{Result, check_dt, check_min_len, check_positive};

/// Velocity and displacement integrated from an acceleration record.
#[derive(Debug, Clone, PartialEq)]
pub struct Integrated {
    /// Velocity, in acceleration units × s.
    pub velocity: Vec<f64>,
    /// Displacement, in acceleration units × s².
    pub displacement: Vec<f64>,
}

/// Cumulative trapezoidal integral of `x` starting from `initial`, same length as `x`
/// (`scipy.integrate.cumulative_trapezoid(x, dx=dt, initial=0) + initial`).
pub fn cumulative_trapezoid(x: &[f64], dt: f64, initial: f64) -> Vec<f64> {
    let mut acc = initial;
    let mut out = Vec::with_capacity(x.len());
    if let Some(&first) = x.first() {
        out.push(acc);
        let mut prev = first;
        for &v in &x[1..] {
            acc += 0.5 * dt * (prev + v);
            out.push(acc);
            prev = v;
        }
    }
    out
}

/// Trapezoidal mean of `x` over its duration, so that subtracting it makes the
/// trapezoidal integral of the whole record exactly zero.
fn trapezoid_mean(x: &[f64]) -> f64 {
    let n = x.len();
    let interior: f64 = x[1..n - 1].iter().sum();
    (interior + 0.5 * (x[0] + x[n - 1])) / (n - 1) as f64
}

/// Integrates an acceleration record that starts and ends at rest at the same
/// position.
///
/// The acceleration's trapezoidal mean is removed, so the velocity ends at zero (this
/// removes a constant accelerometer offset exactly); the velocity's mean is then removed,
/// so the displacement ends where it started (this removes the velocity error left by a
/// slowly varying offset). Both integrals start from zero. The error on an ideal record
/// is that of the trapezoid rule, about `(ω·dt)²/12` relative.
///
/// Needs at least 2 samples.
pub fn integrate_rest_to_rest(accel: &[f64], dt: f64) -> Result<Integrated> {
    check_min_len("accel", accel, 2)?;
    check_dt(dt)?;
    let m = trapezoid_mean(accel);
    let centred: Vec<f64> = accel.iter().map(|a| a - m).collect();
    let mut velocity = cumulative_trapezoid(&centred, dt, 0.0);
    let vm = trapezoid_mean(&velocity);
    velocity.iter_mut().for_each(|v| *v -= vm);
    // After removing its mean the velocity no longer starts at zero; the initial
    // velocity is what the offset correction says it was.
    let displacement = cumulative_trapezoid(&velocity, dt, 0.0);
    Ok(Integrated {
        velocity,
        displacement,
    })
}

/// Settings of [`integrate_fft`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FftIntegration {
    /// High-pass cut-off in Hz (−6 dB on displacement, i.e. the −3 dB point of the
    /// Butterworth filter that is applied forward and backward). About a tenth of the
    /// lowest frequency of interest keeps the amplitude error there below 10⁻⁴·order.
    pub cutoff_hz: f64,
    /// Order of that Butterworth filter; the gain is `1 / (1 + (f_c/f)^(2·order))`.
    pub order: u32,
}

impl Default for FftIntegration {
    fn default() -> Self {
        Self {
            cutoff_hz: 1.0,
            order: 4,
        }
    }
}

/// Integrates an acceleration record in the frequency domain: `V = A·g/(iω)`,
/// `D = −A·g/ω²` with the real, zero-phase high-pass gain `g(f)` of [`FftIntegration`].
///
/// The record is treated as one period of a periodic signal (no padding), so a record
/// whose ends do not match (not at rest, or not a whole number of cycles) gets errors
/// near its ends. Needs at least 4 samples and `0 < cutoff < Nyquist`.
pub fn integrate_fft(accel: &[f64], dt: f64, options: &FftIntegration) -> Result<Integrated> {
    check_min_len("accel", accel, 4)?;
    check_dt(dt)?;
    check_positive("cutoff_hz", options.cutoff_hz)?;
    if options.cutoff_hz >= 0.5 / dt {
        return Err(crate::AnalysisError::AboveNyquist {
            frequency: options.cutoff_hz,
            nyquist: 0.5 / dt,
        });
    }
    if options.order == 0 || options.order > 32 {
        return Err(crate::AnalysisError::InvalidParameter {
            name: "order",
            value: options.order as f64,
            reason: "must be in 1..=32",
        });
    }
    let n = accel.len();
    let mut planner = RealFftPlanner::<f64>::new();
    let forward = planner.plan_fft_forward(n);
    let inverse = planner.plan_fft_inverse(n);
    let mut input = accel.to_vec();
    let mut spectrum = forward.make_output_vec();
    // Lengths come from the plans, so the transforms cannot fail.
    forward
        .process(&mut input, &mut spectrum)
        .expect("lengths match the FFT plan");
    let df = 1.0 / (n as f64 * dt);
    let mut vel_spec = vec![Complex64::new(0.0, 0.0); spectrum.len()];
    let mut disp_spec = vec![Complex64::new(0.0, 0.0); spectrum.len()];
    let nyquist_bin = n.is_multiple_of(2).then_some(n / 2);
    let exponent = 2 * options.order as i32;
    for (k, a) in spectrum.iter().enumerate().skip(1) {
        let f = k as f64 * df;
        let g = 1.0 / (1.0 + (options.cutoff_hz / f).powi(exponent));
        let omega = 2.0 * PI * f;
        // Divide by n here: realfft's inverse is unnormalised.
        let a = a * (g / n as f64);
        disp_spec[k] = -a / (omega * omega);
        // An imaginary Nyquist bin has no real time signal; drop it.
        if Some(k) != nyquist_bin {
            vel_spec[k] = a / Complex64::new(0.0, omega);
        }
    }
    let mut velocity = inverse.make_output_vec();
    let mut displacement = inverse.make_output_vec();
    inverse
        .process(&mut vel_spec, &mut velocity)
        .expect("lengths match the FFT plan");
    inverse
        .process(&mut disp_spec, &mut displacement)
        .expect("lengths match the FFT plan");
    Ok(Integrated {
        velocity,
        displacement,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::decay::{DecayOptions, log_decrement};

    /// Displacement `x = h·e` of a damped sine `e = e^−ζωt sin ω_d t` switched on by the
    /// smooth ramp `h = 1 − exp(−(t/t_r)⁴)`, and its exact acceleration. The record starts
    /// at rest with zero acceleration and jerk, as a sampled record that begins before
    /// the shock does (a kink in the acceleration would cost the trapezoid rule
    /// `dt²/12·Δa'`).
    fn smooth_damped_sine(fn_hz: f64, zeta: f64, dt: f64, n: usize) -> (Vec<f64>, Vec<f64>) {
        let w = 2.0 * PI * fn_hz;
        let wd = w * (1.0 - zeta * zeta).sqrt();
        let tr = 0.4 / fn_hz;
        let mut x = Vec::with_capacity(n);
        let mut a = Vec::with_capacity(n);
        for k in 0..n {
            let t = k as f64 * dt;
            let env = (-zeta * w * t).exp();
            let e = env * (wd * t).sin();
            let e1 = env * (wd * (wd * t).cos() - zeta * w * (wd * t).sin());
            // e solves e'' + 2ζω e' + ω² e = 0.
            let e2 = -2.0 * zeta * w * e1 - w * w * e;
            let u = t / tr;
            let g = (-u.powi(4)).exp();
            let h = 1.0 - g;
            let h1 = 4.0 * u.powi(3) / tr * g;
            let h2 = (12.0 * u * u - 16.0 * u.powi(6)) / (tr * tr) * g;
            x.push(h * e);
            a.push(h2 * e + 2.0 * h1 * e1 + h * e2);
        }
        (x, a)
    }

    fn max_error(a: &[f64], b: &[f64]) -> f64 {
        a.iter()
            .zip(b)
            .map(|(p, q)| (p - q).abs())
            .fold(0.0, f64::max)
    }

    #[test]
    fn cumulative_trapezoid_is_exact_for_lines() {
        let x: Vec<f64> = (0..5).map(|k| k as f64).collect();
        assert_eq!(
            cumulative_trapezoid(&x, 0.5, 1.0),
            vec![1.0, 1.25, 2.0, 3.25, 5.0]
        );
        assert!(cumulative_trapezoid(&[], 1.0, 0.0).is_empty());
    }

    #[test]
    fn rest_to_rest_recovers_damped_sine_with_offset() {
        // A 20 Hz, ζ = 0.05 decay (like the rig) at 10 kHz for 3 s, with an accelerometer
        // offset of 1 % of the peak acceleration.
        let dt = 1e-4;
        let (x, a) = smooth_damped_sine(20.0, 0.05, dt, 30_000);
        let peak_a = a.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
        let biased: Vec<f64> = a.iter().map(|v| v + 0.01 * peak_a).collect();
        let peak_x = x.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
        for record in [&a, &biased] {
            let r = integrate_rest_to_rest(record, dt).unwrap();
            let err = max_error(&r.displacement, &x);
            assert!(err < 1e-4 * peak_x, "{}", err / peak_x);
        }
    }

    #[test]
    fn fft_integration_of_damped_sine() {
        let dt = 1e-4;
        let (x, a) = smooth_damped_sine(20.0, 0.05, dt, 30_000);
        let peak_x = x.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
        let opts = FftIntegration {
            cutoff_hz: 2.0,
            order: 4,
        };
        let r = integrate_fft(&a, dt, &opts).unwrap();
        // The high-pass removes the decay's mean position and its slow part (1.8 % of
        // the peak here, with the cut-off at a tenth of the natural frequency).
        let err = max_error(&r.displacement, &x);
        assert!(err < 0.025 * peak_x, "{}", err / peak_x);
        // The damping read from the integrated displacement is close to the true one.
        // Skip the switch-on, which ends by t = 2.5 t_r = 0.05 s.
        let window = DecayOptions {
            start_time: 0.05,
            ..DecayOptions::default()
        };
        let exact = log_decrement(&x, dt, &window).unwrap();
        let integrated = log_decrement(&r.displacement, dt, &window).unwrap();
        assert!((exact.zeta_fit - 0.05).abs() < 1e-4);
        // That slow part biases ζ by +1.7 % (0.05087).
        assert!(
            (integrated.zeta_fit - 0.05).abs() < 1.5e-3,
            "{}",
            integrated.zeta_fit
        );
        // The rest-to-rest method has no such bias.
        let rest = integrate_rest_to_rest(&a, dt).unwrap();
        let from_rest = log_decrement(&rest.displacement, dt, &window).unwrap();
        assert!(
            (from_rest.zeta_fit - 0.05).abs() < 1e-5,
            "{}",
            from_rest.zeta_fit
        );
    }

    #[test]
    fn fft_integration_of_periodic_record_is_exact() {
        // Whole numbers of cycles: x = sin(2π·7t) + 0.3 cos(2π·31t) over 1 s.
        let dt = 1e-3;
        let n = 1000;
        let (w1, w2) = (2.0 * PI * 7.0, 2.0 * PI * 31.0);
        let t: Vec<f64> = (0..n).map(|k| k as f64 * dt).collect();
        let x: Vec<f64> = t
            .iter()
            .map(|&t| (w1 * t).sin() + 0.3 * (w2 * t).cos())
            .collect();
        let v: Vec<f64> = t
            .iter()
            .map(|&t| w1 * (w1 * t).cos() - 0.3 * w2 * (w2 * t).sin())
            .collect();
        let a: Vec<f64> = t
            .iter()
            .map(|&t| -w1 * w1 * (w1 * t).sin() - 0.3 * w2 * w2 * (w2 * t).cos())
            .collect();
        let opts = FftIntegration {
            cutoff_hz: 0.5,
            order: 8,
        };
        let r = integrate_fft(&a, dt, &opts).unwrap();
        assert!(max_error(&r.displacement, &x) < 1e-9);
        assert!(max_error(&r.velocity, &v) < 1e-7 * w1);
    }

    #[test]
    fn bad_input_is_an_error() {
        assert!(integrate_rest_to_rest(&[1.0], 1e-3).is_err());
        assert!(integrate_rest_to_rest(&[1.0, 2.0], 0.0).is_err());
        let a = [0.0, 1.0, 0.0, -1.0, 0.0];
        let o = FftIntegration::default();
        assert!(integrate_fft(&a, 0.5, &o).is_err());
        assert!(integrate_fft(&a, 1e-3, &FftIntegration { order: 0, ..o }).is_err());
        assert!(integrate_fft(&[1.0, f64::NAN, 0.0, 0.0], 1e-3, &o).is_err());
        assert!(integrate_fft(&a, 1e-3, &o).is_ok());
    }
}
