//! Logarithmic decrement and equivalent viscous damping of a free decay (thesis 4.11–4.13).

use crate::error::{AnalysisError, Result, check_range};
use crate::peaks::{Peak, PeakKind, find_peaks};
use rig_model::theory::equivalent_damping_4_13;

/// Which peaks of the decay to use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DecayPeaks {
    /// Positive peaks, one per cycle (the textbook definition).
    #[default]
    Positive,
    /// Negative peaks (as magnitudes), one per cycle.
    Negative,
    /// Absolute value of every peak, two per cycle (half-cycle decrement). Uses twice
    /// as many points, but an offset of the signal biases it.
    Absolute,
}

/// Where in the record to measure the decay.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DecayOptions {
    /// Peaks to use.
    pub peaks: DecayPeaks,
    /// Ignore peaks before this time (s from the first sample), e.g. the forced part.
    pub start_time: f64,
    /// Ignore peaks after this time (s from the first sample).
    pub end_time: f64,
    /// Stop at the first peak smaller than this fraction of the first used peak, so the
    /// noisy tail is ignored. In `[0, 1)`.
    pub min_relative_amplitude: f64,
    /// Hysteresis threshold of the peak detector as a fraction of the record's maximax;
    /// it must exceed the noise (see [`find_peaks`]). In `[0, 1)`.
    pub peak_threshold: f64,
    /// Use at most this many peaks (counting all peaks for [`DecayPeaks::Absolute`]).
    pub max_peaks: Option<usize>,
}

impl Default for DecayOptions {
    fn default() -> Self {
        Self {
            peaks: DecayPeaks::Positive,
            start_time: 0.0,
            end_time: f64::INFINITY,
            min_relative_amplitude: 0.05,
            peak_threshold: 0.01,
            max_peaks: None,
        }
    }
}

/// Result of a logarithmic-decrement analysis.
#[derive(Debug, Clone, PartialEq)]
pub struct LogDecrement {
    /// The peaks used, in time order (signed values as detected).
    pub peaks: Vec<Peak>,
    /// Number of peaks used.
    pub n_peaks: usize,
    /// Number of cycles `m` between the first and the last used peak.
    pub cycles: f64,
    /// Per-cycle decay ratios `v_{n−1}/v_n` (4.11), one per pair of peaks a cycle apart.
    pub decay_ratios: Vec<f64>,
    /// Mean of `decay_ratios`.
    pub mean_decay_ratio: f64,
    /// `δ̂ = (1/m) ln(v_0/v_m)` from the first and last used peaks. (4.11)
    pub delta: f64,
    /// Damping ratio from `delta`. (4.13)
    pub zeta: f64,
    /// `δ̂` as minus the least-squares slope of `ln|peak|` against cycle index: uses every
    /// peak, so it is less sensitive to noise on the end points.
    pub delta_fit: f64,
    /// Damping ratio from `delta_fit`. (4.13)
    pub zeta_fit: f64,
    /// Damped period in s, the least-squares slope of peak time against cycle index.
    pub period: f64,
    /// Damped frequency `1/period` in Hz.
    pub damped_frequency: f64,
    /// Undamped natural frequency `f_d / √(1 − ζ_fit²)` in Hz.
    pub natural_frequency: f64,
}

/// Least-squares slope of `y` against `x`.
fn ls_slope(x: &[f64], y: &[f64]) -> f64 {
    let n = x.len() as f64;
    let mx = x.iter().sum::<f64>() / n;
    let my = y.iter().sum::<f64>() / n;
    let (sxy, sxx) = x.iter().zip(y).fold((0.0, 0.0), |(sxy, sxx), (&xi, &yi)| {
        (sxy + (xi - mx) * (yi - my), sxx + (xi - mx) * (xi - mx))
    });
    sxy / sxx
}

/// Logarithmic decrement and equivalent damping of a free decay `x` sampled every `dt`.
///
/// `x` should be displacement or acceleration about its equilibrium (remove any offset).
/// Peaks come from [`find_peaks`], so their values and times are parabolically
/// interpolated; the window of [`DecayOptions`] selects which are used. At least one full
/// cycle is needed (two peaks, or three for [`DecayPeaks::Absolute`]).
pub fn log_decrement(x: &[f64], dt: f64, options: &DecayOptions) -> Result<LogDecrement> {
    check_range(
        "min_relative_amplitude",
        options.min_relative_amplitude,
        0.0,
        1.0 - f64::EPSILON,
        "must be in [0, 1)",
    )?;
    if options.start_time.is_nan() || options.end_time.is_nan() {
        return Err(AnalysisError::InvalidParameter {
            name: "start_time/end_time",
            value: f64::NAN,
            reason: "must not be NaN",
        });
    }
    let all = find_peaks(x, dt, options.peak_threshold)?;
    let per_cycle = match options.peaks {
        DecayPeaks::Absolute => 2,
        _ => 1,
    };
    let mut used: Vec<Peak> = Vec::new();
    let mut first_amplitude = None;
    for p in all.into_iter().filter(|p| {
        p.time >= options.start_time
            && p.time <= options.end_time
            && match options.peaks {
                DecayPeaks::Positive => p.kind == PeakKind::Maximum,
                DecayPeaks::Negative => p.kind == PeakKind::Minimum,
                DecayPeaks::Absolute => true,
            }
    }) {
        if options.max_peaks.is_some_and(|m| used.len() >= m) {
            break;
        }
        let a = p.value.abs();
        let a0 = *first_amplitude.get_or_insert(a);
        if a < options.min_relative_amplitude * a0 {
            break;
        }
        used.push(p);
    }
    let needed = per_cycle + 1;
    if used.len() < needed {
        return Err(AnalysisError::NotEnoughPeaks {
            found: used.len(),
            needed,
        });
    }
    let amplitude: Vec<f64> = used.iter().map(|p| p.value.abs()).collect();
    let cycle_index: Vec<f64> = (0..used.len())
        .map(|i| i as f64 / per_cycle as f64)
        .collect();
    let decay_ratios: Vec<f64> = amplitude
        .iter()
        .zip(&amplitude[per_cycle..])
        .map(|(a, b)| a / b)
        .collect();
    let mean_decay_ratio = decay_ratios.iter().sum::<f64>() / decay_ratios.len() as f64;
    let cycles = cycle_index[used.len() - 1];
    let delta = (amplitude[0] / amplitude[used.len() - 1]).ln() / cycles;
    let log_amplitude: Vec<f64> = amplitude.iter().map(|a| a.ln()).collect();
    let delta_fit = -ls_slope(&cycle_index, &log_amplitude);
    let times: Vec<f64> = used.iter().map(|p| p.time).collect();
    let period = ls_slope(&cycle_index, &times);
    let zeta_fit = equivalent_damping_4_13(delta_fit);
    let damped_frequency = 1.0 / period;
    Ok(LogDecrement {
        n_peaks: used.len(),
        peaks: used,
        cycles,
        decay_ratios,
        mean_decay_ratio,
        delta,
        zeta: equivalent_damping_4_13(delta),
        delta_fit,
        zeta_fit,
        period,
        damped_frequency,
        natural_frequency: damped_frequency / (1.0 - zeta_fit * zeta_fit).sqrt(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    fn free_decay(fn_hz: f64, zeta: f64, dt: f64, duration: f64) -> Vec<f64> {
        let w = 2.0 * PI * fn_hz;
        let wd = w * (1.0 - zeta * zeta).sqrt();
        (0..(duration / dt).round() as usize)
            .map(|n| {
                let t = n as f64 * dt;
                (-zeta * w * t).exp() * (wd * t).cos()
            })
            .collect()
    }

    #[test]
    fn free_decay_at_10_khz() {
        // Notes section 4: ζ = 0.05 recovered as 0.049993 at 10 kHz between raw peaks;
        // parabolic interpolation gets 0.0499999974.
        let dt = 1e-4;
        let x = free_decay(100.0, 0.05, dt, 0.5);
        let r = log_decrement(&x, dt, &DecayOptions::default()).unwrap();
        assert!((r.zeta - 0.05).abs() < 1e-6, "{}", r.zeta);
        assert!((r.zeta_fit - 0.05).abs() < 1e-6, "{}", r.zeta_fit);
        assert!((r.delta - 0.314553).abs() < 1e-3);
        let fd = 100.0 * (1.0 - 0.0025f64).sqrt();
        assert!((r.damped_frequency - fd).abs() < 1e-3 * fd);
        assert!((r.natural_frequency - 100.0).abs() < 0.1);
        let ratio = (0.314553f64).exp();
        assert!((r.mean_decay_ratio - ratio).abs() < 1e-3 * ratio);
        assert_eq!(r.decay_ratios.len(), r.n_peaks - 1);
        assert_eq!(r.cycles, (r.n_peaks - 1) as f64);
        // x(0) is not a peak, so the first used peak is one period in.
        assert!((r.peaks[0].time - 1.0 / fd).abs() < 1e-4);
        // 5 % of the first peak is reached after ln(20)/δ ≈ 9.5 cycles.
        assert_eq!(r.n_peaks, 10);
    }

    #[test]
    fn half_cycle_and_negative_peaks() {
        let dt = 1e-4;
        let x = free_decay(37.0, 0.02, dt, 1.0);
        for peaks in [DecayPeaks::Absolute, DecayPeaks::Negative] {
            let opts = DecayOptions {
                peaks,
                ..DecayOptions::default()
            };
            let r = log_decrement(&x, dt, &opts).unwrap();
            assert!((r.zeta - 0.02).abs() < 1e-4, "{peaks:?} {}", r.zeta);
            assert!((r.zeta_fit - 0.02).abs() < 1e-4, "{peaks:?} {}", r.zeta_fit);
            assert!((r.damped_frequency - 37.0).abs() < 0.05);
        }
    }

    #[test]
    fn noisy_decay_with_tail_window() {
        // Free decay starting after 0.2 s of forced motion, plus deterministic noise of
        // 0.1 % of the first peak that dominates the tail. The record jumps into the
        // decay at its x(0), which is not a peak, so the window starts after it.
        let dt = 1e-4;
        let (fn_hz, zeta) = (20.0, 0.03);
        let decay = free_decay(fn_hz, zeta, dt, 3.0);
        let mut state: u64 = 12345;
        let x: Vec<f64> = (0..decay.len() + 2000)
            .map(|n| {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                let uniform = (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
                let t = n as f64 * dt;
                let signal = if n < 2000 {
                    0.3 * (2.0 * PI * 55.0 * t).sin()
                } else {
                    decay[n - 2000]
                };
                signal + 0.002 * uniform + 0.0005 * (2.0 * PI * 431.0 * t).sin()
            })
            .collect();
        let opts = DecayOptions {
            start_time: 0.21,
            min_relative_amplitude: 0.1,
            peak_threshold: 0.03,
            ..DecayOptions::default()
        };
        let r = log_decrement(&x, dt, &opts).unwrap();
        assert!((r.zeta_fit - zeta).abs() < 5e-4, "{}", r.zeta_fit);
        assert!((r.zeta - zeta).abs() < 1e-3, "{}", r.zeta);
        assert!((r.natural_frequency - fn_hz).abs() < 0.02);
        assert!(r.peaks[0].time >= 0.21);
        assert!(r.peaks.last().unwrap().value >= 0.1 * r.peaks[0].value);
        // Without the window the peaks of the forced part would be used.
        let unwindowed = log_decrement(&x, dt, &DecayOptions::default()).unwrap();
        assert!((unwindowed.zeta_fit - zeta).abs() > 1e-3);
    }

    #[test]
    fn errors_instead_of_panics() {
        let dt = 1e-4;
        let x = free_decay(100.0, 0.05, dt, 0.5);
        let opts = DecayOptions {
            max_peaks: Some(1),
            ..DecayOptions::default()
        };
        assert!(matches!(
            log_decrement(&x, dt, &opts),
            Err(AnalysisError::NotEnoughPeaks {
                found: 1,
                needed: 2
            })
        ));
        assert!(log_decrement(&[], dt, &DecayOptions::default()).is_err());
        assert!(log_decrement(&x, -1.0, &DecayOptions::default()).is_err());
        assert!(log_decrement(&vec![0.0; 100], dt, &DecayOptions::default()).is_err());
        let bad = DecayOptions {
            min_relative_amplitude: 1.5,
            ..DecayOptions::default()
        };
        assert!(log_decrement(&x, dt, &bad).is_err());
    }
}
