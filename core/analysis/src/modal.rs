//! Modal identification from a transmissibility curve, as in chapter 5 of the thesis:
//! resonance peak, half-power damping (5.2) and the stiffness ratio from the two natural
//! frequencies (5.1).

use realfft::num_complex::Complex64;

use crate::error::{AnalysisError, Result, check_positive};
use crate::spectral::{WelchOptions, frf_estimate};

/// Stiffness ratio `σ = 1 − (f_off/f_on)²` from the natural frequencies with the coils
/// off and on. (5.1) ([`rig_model::params::sigma_5_1`])
pub fn sigma_from_frequencies(f_off: f64, f_on: f64) -> f64 {
    rig_model::params::sigma_5_1(f_off, f_on)
}

/// Stiffness ratio `σ = Δk/k = 1 − k_off/k_on` from the two stiffnesses. (3.12)
/// ([`rig_model::params::sigma_3_12`])
pub fn sigma_from_stiffness(k_off: f64, k_on: f64) -> f64 {
    rig_model::params::sigma_3_12(k_off, k_on)
}

/// Resonance found by the half-power bandwidth method.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HalfPower {
    /// Index of the largest magnitude sample.
    pub peak_index: usize,
    /// Peak frequency in Hz, refined by a parabola through the three samples around the
    /// maximum of |H|.
    pub f_peak: f64,
    /// Peak magnitude from the same parabola.
    pub peak_magnitude: f64,
    /// Lower −3 dB frequency (|H| = peak/√2), linearly interpolated, in Hz.
    pub f1: f64,
    /// Upper −3 dB frequency, linearly interpolated, in Hz.
    pub f2: f64,
    /// `ζ = (f2 − f1) / (2 f_peak)`. (5.2)
    pub zeta: f64,
}

/// Half-power (−3 dB) damping of the largest resonance of `magnitude(frequencies)`.
///
/// `frequencies` must increase; `band = Some((lo, hi))` restricts the peak search (but not
/// the crossing search) to `lo ≤ f ≤ hi`, to pick one mode of several or skip a DC
/// artefact. The estimate is biased by frequency resolution when few points fall in the
/// bandwidth, and by about +0.5 % at ζ = 0.05 on an absolute-acceleration
/// transmissibility even when the curve is exact.
pub fn half_power_damping(
    frequencies: &[f64],
    magnitude: &[f64],
    band: Option<(f64, f64)>,
) -> Result<HalfPower> {
    crate::error::check_min_len("frequencies", frequencies, 3)?;
    crate::error::check_signal("magnitude", magnitude)?;
    crate::error::check_same_len("frequencies", frequencies, "magnitude", magnitude)?;
    if frequencies.windows(2).any(|w| w[1] <= w[0]) {
        return Err(AnalysisError::InvalidParameter {
            name: "frequencies",
            value: f64::NAN,
            reason: "must increase strictly",
        });
    }
    let (lo, hi) = band.unwrap_or((f64::NEG_INFINITY, f64::INFINITY));
    let peak_index = (0..frequencies.len())
        .filter(|&i| frequencies[i] >= lo && frequencies[i] <= hi)
        .max_by(|&a, &b| magnitude[a].total_cmp(&magnitude[b]))
        .ok_or(AnalysisError::HalfPower {
            reason: "no frequency in the band",
        })?;
    let n = frequencies.len();
    if peak_index == 0 || peak_index + 1 == n {
        return Err(AnalysisError::HalfPower {
            reason: "the maximum is at the end of the curve",
        });
    }
    let (f_peak, peak_magnitude) = parabola_vertex(
        [
            frequencies[peak_index - 1],
            frequencies[peak_index],
            frequencies[peak_index + 1],
        ],
        [
            magnitude[peak_index - 1],
            magnitude[peak_index],
            magnitude[peak_index + 1],
        ],
    );
    if peak_magnitude <= 0.0 {
        return Err(AnalysisError::HalfPower {
            reason: "the peak magnitude is not positive",
        });
    }
    let level = peak_magnitude / std::f64::consts::SQRT_2;
    let crossing = |i: usize, j: usize| {
        // Linear interpolation between the last sample above and the first below.
        let (fa, fb, ma, mb) = (frequencies[i], frequencies[j], magnitude[i], magnitude[j]);
        fa + (level - ma) * (fb - fa) / (mb - ma)
    };
    let below = (0..peak_index)
        .rev()
        .find(|&i| magnitude[i] < level)
        .ok_or(AnalysisError::HalfPower {
            reason: "no −3 dB crossing below the peak",
        })?;
    let above =
        (peak_index + 1..n)
            .find(|&i| magnitude[i] < level)
            .ok_or(AnalysisError::HalfPower {
                reason: "no −3 dB crossing above the peak",
            })?;
    let f1 = crossing(below + 1, below);
    let f2 = crossing(above - 1, above);
    Ok(HalfPower {
        peak_index,
        f_peak,
        peak_magnitude,
        f1,
        f2,
        zeta: (f2 - f1) / (2.0 * f_peak),
    })
}

/// Vertex of the parabola through three points with distinct abscissae; falls back to
/// the middle point if they are collinear.
fn parabola_vertex(x: [f64; 3], y: [f64; 3]) -> (f64, f64) {
    // Newton form: y = y0 + d1 (x − x0) + d2 (x − x0)(x − x1).
    let d01 = (y[1] - y[0]) / (x[1] - x[0]);
    let d12 = (y[2] - y[1]) / (x[2] - x[1]);
    let d2 = (d12 - d01) / (x[2] - x[0]);
    if d2 >= 0.0 {
        return (x[1], y[1]);
    }
    let xv = 0.5 * (x[0] + x[1]) - d01 / (2.0 * d2);
    let xv = xv.clamp(x[0], x[2]);
    let yv = y[0] + d01 * (xv - x[0]) + d2 * (xv - x[0]) * (xv - x[1]);
    (xv, yv)
}

/// Measured transmissibility from base to mass acceleration.
#[derive(Debug, Clone, PartialEq)]
pub struct Transmissibility {
    /// Bin frequencies in Hz.
    pub frequencies: Vec<f64>,
    /// Complex H1 estimate `P_base,mass / P_base,base`.
    pub h1: Vec<Complex64>,
    /// `|H1|`.
    pub magnitude: Vec<f64>,
    /// Phase of H1 in radians, in (−π, π]; near −π/2 at resonance.
    pub phase: Vec<f64>,
    /// Coherence of base and mass: values well below 1 flag noise or nonlinearity
    /// (thesis figs 5.5–5.12).
    pub coherence: Vec<f64>,
}

impl Transmissibility {
    /// Half-power identification of the resonance on `|H1|`, see [`half_power_damping`].
    pub fn half_power(&self, band: Option<(f64, f64)>) -> Result<HalfPower> {
        half_power_damping(&self.frequencies, &self.magnitude, band)
    }
}

/// Transmissibility (H1 estimate) from base to mass acceleration records sampled every
/// `dt`, with Welch averaging (see [`frf_estimate`]).
///
/// The frequency resolution is `1/(nperseg·dt)`: at 10 kHz a 12 Hz resonance with
/// ζ = 0.03 has a half-power bandwidth of 0.7 Hz, which needs `nperseg` ≥ about 10⁵.
pub fn transmissibility(
    base_accel: &[f64],
    mass_accel: &[f64],
    dt: f64,
    options: &WelchOptions,
) -> Result<Transmissibility> {
    check_positive("dt", dt)?;
    let e = frf_estimate(base_accel, mass_accel, dt, options)?;
    Ok(Transmissibility {
        magnitude: e.h1.iter().map(|h| h.norm()).collect(),
        phase: e.h1.iter().map(|h| h.arg()).collect(),
        frequencies: e.frequencies,
        h1: e.h1,
        coherence: e.coherence,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::srs::SmallwoodFilter;
    use std::f64::consts::PI;

    fn abs_accel_transmissibility(f: f64, fn_hz: f64, zeta: f64) -> f64 {
        let r = f / fn_hz;
        let c = 2.0 * zeta * r;
        ((1.0 + c * c) / ((1.0 - r * r).powi(2) + c * c)).sqrt()
    }

    #[test]
    fn sigma_against_table_5_1() {
        // Nylon wires: off 12.75 Hz, 12 V 17.75 Hz -> 0.484, 18 V 19.00 Hz -> 0.550.
        assert!((sigma_from_frequencies(12.75, 17.75) - 0.484).abs() < 1e-3);
        assert!((sigma_from_frequencies(12.75, 19.00) - 0.550).abs() < 1e-3);
        assert!((sigma_from_stiffness(483.3, 936.6) - 0.484).abs() < 1e-3);
        // Titanium at 12 V: the table prints 0.314, but its own frequencies (and its
        // stiffnesses) give 0.328.
        assert!((sigma_from_frequencies(17.62, 21.50) - 0.328).abs() < 1e-3);
        assert!((sigma_from_stiffness(922.9, 1374.0) - 0.328).abs() < 1e-3);
    }

    #[test]
    fn half_power_on_analytic_transmissibility() {
        // Notes section 4: peak 10.0622 at 99.752 Hz, f1/f2 94.616/104.641, ζ 0.05025.
        let freqs: Vec<f64> = (1..=200_000).map(|k| k as f64 * 1e-3).collect();
        let mag: Vec<f64> = freqs
            .iter()
            .map(|&f| abs_accel_transmissibility(f, 100.0, 0.05))
            .collect();
        let hp = half_power_damping(&freqs, &mag, None).unwrap();
        assert!((hp.f_peak - 99.752).abs() < 1e-3, "{hp:?}");
        assert!((hp.peak_magnitude - 10.0622).abs() < 1e-4, "{hp:?}");
        assert!((hp.f1 - 94.616).abs() < 1e-3, "{hp:?}");
        assert!((hp.f2 - 104.641).abs() < 1e-3, "{hp:?}");
        assert!((hp.zeta - 0.05025).abs() < 1e-5, "{hp:?}");
        // A coarse grid still interpolates the peak and crossings.
        let coarse: Vec<f64> = (1..=100).map(|k| k as f64 * 2.0).collect();
        let cmag: Vec<f64> = coarse
            .iter()
            .map(|&f| abs_accel_transmissibility(f, 100.0, 0.05))
            .collect();
        let hc = half_power_damping(&coarse, &cmag, None).unwrap();
        assert!((hc.f_peak - 99.752).abs() < 0.2, "{hc:?}");
        assert!((hc.zeta - 0.05025).abs() < 2e-3, "{hc:?}");
    }

    #[test]
    fn band_selects_one_of_two_modes() {
        let freqs: Vec<f64> = (1..=5000).map(|k| k as f64 * 0.1).collect();
        let mag: Vec<f64> = freqs
            .iter()
            .map(|&f| {
                abs_accel_transmissibility(f, 50.0, 0.02)
                    + 0.5 * abs_accel_transmissibility(f, 300.0, 0.05)
            })
            .collect();
        let low = half_power_damping(&freqs, &mag, Some((10.0, 100.0))).unwrap();
        let high = half_power_damping(&freqs, &mag, Some((200.0, 400.0))).unwrap();
        assert!((low.f_peak - 50.0).abs() < 0.1, "{low:?}");
        assert!((low.zeta - 0.02).abs() < 1e-3, "{low:?}");
        assert!((high.f_peak - 300.0).abs() < 2.0, "{high:?}");
    }

    #[test]
    fn transmissibility_of_simulated_rig() {
        // Broadband base motion through the 100 Hz, ζ = 0.05 oscillator at 10 kHz.
        let dt = 1e-4;
        let mut state: u64 = 7;
        let base: Vec<f64> = (0..200_000)
            .map(|_| {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
            })
            .collect();
        let mass = SmallwoodFilter::absolute_acceleration(100.0, 0.05, dt)
            .unwrap()
            .filter(&base);
        let t = transmissibility(&base, &mass, dt, &WelchOptions::with_nperseg(8192)).unwrap();
        let hp = t.half_power(Some((20.0, 1000.0))).unwrap();
        assert!((hp.f_peak - 99.75).abs() < 0.5, "{hp:?}");
        assert!((hp.zeta - 0.05).abs() < 3e-3, "{hp:?}");
        let k = hp.peak_index;
        // Segment windowing cuts the response off from its input, which costs a little
        // coherence even without noise.
        assert!(t.coherence[k] > 0.97, "{}", t.coherence[k]);
        // Phase of x''/y'' at resonance is −atan(1/(2ζ)) + … ≈ −84° for ζ = 0.05.
        assert!(
            (t.phase[k] + 84.3 * PI / 180.0).abs() < 0.1,
            "{}",
            t.phase[k]
        );
    }

    #[test]
    fn bad_input_is_an_error() {
        let f = [1.0, 2.0, 3.0, 4.0];
        assert!(half_power_damping(&f, &[1.0, 2.0, 3.0, 4.0], None).is_err());
        assert!(half_power_damping(&f, &[1.0, 2.0, 1.9, 1.8], None).is_err());
        assert!(half_power_damping(&f, &[1.0, 2.0, 1.0], None).is_err());
        assert!(half_power_damping(&[1.0, 1.0, 2.0], &[1.0, 2.0, 1.0], None).is_err());
        assert!(half_power_damping(&f, &[0.1, 2.0, 0.1, 0.1], Some((10.0, 20.0))).is_err());
        assert!(half_power_damping(&f, &[0.1, 2.0, 0.1, 0.1], None).is_ok());
        assert!(transmissibility(&[1.0; 10], &[1.0; 10], 0.0, &WelchOptions::default()).is_err());
    }
}
