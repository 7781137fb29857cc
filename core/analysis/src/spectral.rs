//! Welch power and cross spectral densities, H1/H2 and coherence, computed the way
//! `scipy.signal.welch`/`csd`/`coherence` (scipy 1.17) do with their defaults.

use std::f64::consts::PI;

use realfft::RealFftPlanner;
use realfft::num_complex::Complex64;

use crate::error::{AnalysisError, Result, check_dt, check_same_len, check_signal};

/// Segmentation of a Welch estimate.
///
/// Fixed, as scipy's defaults: periodic Hann window, `nfft = nperseg`, mean removed per
/// segment (`detrend='constant'`), one-sided `'density'` scaling, `average='mean'`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WelchOptions {
    /// Samples per segment (scipy's default is 256). Must be ≥ 2 and ≤ the record length.
    pub nperseg: usize,
    /// Samples shared by consecutive segments; `None` means `nperseg / 2`.
    pub noverlap: Option<usize>,
}

impl Default for WelchOptions {
    fn default() -> Self {
        Self {
            nperseg: 256,
            noverlap: None,
        }
    }
}

impl WelchOptions {
    /// Segments of `nperseg` samples with 50 % overlap.
    pub fn with_nperseg(nperseg: usize) -> Self {
        Self {
            nperseg,
            noverlap: None,
        }
    }
}

/// One-sided power spectral density.
#[derive(Debug, Clone, PartialEq)]
pub struct Psd {
    /// Bin frequencies `k·fs/nperseg` in Hz, `k = 0..=nperseg/2`.
    pub frequencies: Vec<f64>,
    /// Density in (input units)²/Hz.
    pub values: Vec<f64>,
    /// Number of averaged segments.
    pub segments: usize,
}

/// One-sided cross spectral density `Pxy = E[conj(X)·Y]` (scipy's convention).
#[derive(Debug, Clone, PartialEq)]
pub struct Csd {
    /// Bin frequencies in Hz.
    pub frequencies: Vec<f64>,
    /// Density in (x units)(y units)/Hz.
    pub values: Vec<Complex64>,
    /// Number of averaged segments.
    pub segments: usize,
}

/// Auto and cross spectra of an input `x` and an output `y`, and the frequency-response
/// estimators built from them.
#[derive(Debug, Clone, PartialEq)]
pub struct FrfEstimate {
    /// Bin frequencies in Hz.
    pub frequencies: Vec<f64>,
    /// PSD of `x`.
    pub pxx: Vec<f64>,
    /// PSD of `y`.
    pub pyy: Vec<f64>,
    /// CSD `conj(X)·Y`.
    pub pxy: Vec<Complex64>,
    /// `H1 = Pxy / Pxx` (unbiased by noise on `y`).
    pub h1: Vec<Complex64>,
    /// `H2 = Pyy / Pyx` with `Pyx = conj(Pxy)` (unbiased by noise on `x`).
    pub h2: Vec<Complex64>,
    /// Magnitude-squared coherence `|Pxy|² / (Pxx·Pyy)`, in `[0, 1]`.
    pub coherence: Vec<f64>,
    /// Number of averaged segments.
    pub segments: usize,
}

/// Periodic Hann window `w[n] = ½ − ½cos(2πn/N)`, scipy's `'hann'`/`'hann_periodic'`.
pub fn hann_periodic(n: usize) -> Vec<f64> {
    (0..n)
        .map(|k| 0.5 - 0.5 * (2.0 * PI * k as f64 / n as f64).cos())
        .collect()
}

struct Segmentation {
    nperseg: usize,
    hop: usize,
    segments: usize,
}

fn segmentation(len: usize, options: &WelchOptions) -> Result<Segmentation> {
    let nperseg = options.nperseg;
    if nperseg < 2 {
        return Err(AnalysisError::InvalidParameter {
            name: "nperseg",
            value: nperseg as f64,
            reason: "must be ≥ 2",
        });
    }
    if nperseg > len {
        return Err(AnalysisError::TooShort {
            name: "x",
            needed: nperseg,
            got: len,
        });
    }
    let noverlap = options.noverlap.unwrap_or(nperseg / 2);
    if noverlap >= nperseg {
        return Err(AnalysisError::InvalidParameter {
            name: "noverlap",
            value: noverlap as f64,
            reason: "must be < nperseg",
        });
    }
    let hop = nperseg - noverlap;
    Ok(Segmentation {
        nperseg,
        hop,
        segments: (len - noverlap) / hop,
    })
}

/// Accumulates windowed, mean-removed segment spectra of one or two signals.
struct Welch {
    seg: Segmentation,
    window: Vec<f64>,
    fft: std::sync::Arc<dyn realfft::RealToComplex<f64>>,
    buffer: Vec<f64>,
    scratch: Vec<Complex64>,
    /// Density scale per bin: `1/(fs·Σw²)`, doubled except at DC and Nyquist.
    scale: Vec<f64>,
    frequencies: Vec<f64>,
}

impl Welch {
    fn new(len: usize, dt: f64, options: &WelchOptions) -> Result<Self> {
        check_dt(dt)?;
        let seg = segmentation(len, options)?;
        let n = seg.nperseg;
        let window = hann_periodic(n);
        let fs = 1.0 / dt;
        let base = 1.0 / (fs * window.iter().map(|w| w * w).sum::<f64>());
        let bins = n / 2 + 1;
        let scale = (0..bins)
            .map(|k| {
                if k == 0 || (n.is_multiple_of(2) && k == n / 2) {
                    base
                } else {
                    2.0 * base
                }
            })
            .collect();
        let fft = RealFftPlanner::<f64>::new().plan_fft_forward(n);
        let scratch = fft.make_scratch_vec();
        Ok(Self {
            frequencies: (0..bins).map(|k| k as f64 * fs / n as f64).collect(),
            seg,
            window,
            buffer: vec![0.0; n],
            scratch,
            fft,
            scale,
        })
    }

    fn bins(&self) -> usize {
        self.frequencies.len()
    }

    fn segment_spectrum(&mut self, x: &[f64], k: usize, out: &mut [Complex64]) {
        let start = k * self.seg.hop;
        let seg = &x[start..start + self.seg.nperseg];
        let mean = seg.iter().sum::<f64>() / seg.len() as f64;
        for ((b, &v), &w) in self.buffer.iter_mut().zip(seg).zip(&self.window) {
            *b = (v - mean) * w;
        }
        // Lengths are fixed by construction, so the FFT cannot fail.
        self.fft
            .process_with_scratch(&mut self.buffer, out, &mut self.scratch)
            .expect("buffer lengths match the FFT plan");
    }
}

/// One-sided Welch power spectral density of `x` sampled every `dt`, as
/// `scipy.signal.welch(x, fs=1/dt, nperseg=…, noverlap=…)`.
pub fn welch_psd(x: &[f64], dt: f64, options: &WelchOptions) -> Result<Psd> {
    check_signal("x", x)?;
    let mut w = Welch::new(x.len(), dt, options)?;
    let mut spec = vec![Complex64::new(0.0, 0.0); w.bins()];
    let mut acc = vec![0.0; w.bins()];
    for k in 0..w.seg.segments {
        w.segment_spectrum(x, k, &mut spec);
        for (a, s) in acc.iter_mut().zip(&spec) {
            *a += s.norm_sqr();
        }
    }
    let segments = w.seg.segments;
    let values = acc
        .iter()
        .zip(&w.scale)
        .map(|(a, s)| a * s / segments as f64)
        .collect();
    Ok(Psd {
        frequencies: w.frequencies,
        values,
        segments,
    })
}

/// One-sided Welch cross spectral density `E[conj(X)·Y]`, as `scipy.signal.csd`.
///
/// Unlike scipy, signals of different lengths are an error rather than zero-padded.
pub fn csd(x: &[f64], y: &[f64], dt: f64, options: &WelchOptions) -> Result<Csd> {
    let e = frf_estimate(x, y, dt, options)?;
    Ok(Csd {
        frequencies: e.frequencies,
        values: e.pxy,
        segments: e.segments,
    })
}

/// Magnitude-squared coherence of `x` and `y`, as `scipy.signal.coherence`.
/// Returns the frequencies and the coherence.
pub fn coherence(
    x: &[f64],
    y: &[f64],
    dt: f64,
    options: &WelchOptions,
) -> Result<(Vec<f64>, Vec<f64>)> {
    let e = frf_estimate(x, y, dt, options)?;
    Ok((e.frequencies, e.coherence))
}

/// Welch auto and cross spectra of input `x` and output `y` in one pass, with H1, H2 and
/// coherence. Bins where a denominator is zero give NaN.
pub fn frf_estimate(x: &[f64], y: &[f64], dt: f64, options: &WelchOptions) -> Result<FrfEstimate> {
    check_signal("x", x)?;
    check_signal("y", y)?;
    check_same_len("x", x, "y", y)?;
    let mut w = Welch::new(x.len(), dt, options)?;
    let bins = w.bins();
    let mut sx = vec![Complex64::new(0.0, 0.0); bins];
    let mut sy = sx.clone();
    let mut pxx = vec![0.0; bins];
    let mut pyy = vec![0.0; bins];
    let mut pxy = vec![Complex64::new(0.0, 0.0); bins];
    for k in 0..w.seg.segments {
        w.segment_spectrum(x, k, &mut sx);
        w.segment_spectrum(y, k, &mut sy);
        for i in 0..bins {
            pxx[i] += sx[i].norm_sqr();
            pyy[i] += sy[i].norm_sqr();
            pxy[i] += sx[i].conj() * sy[i];
        }
    }
    let segments = w.seg.segments;
    for i in 0..bins {
        let s = w.scale[i] / segments as f64;
        pxx[i] *= s;
        pyy[i] *= s;
        pxy[i] *= s;
    }
    let h1 = pxy.iter().zip(&pxx).map(|(p, &xx)| p / xx).collect();
    let h2 = pxy.iter().zip(&pyy).map(|(p, &yy)| yy / p.conj()).collect();
    let coherence = pxy
        .iter()
        .zip(pxx.iter().zip(&pyy))
        .map(|(p, (&xx, &yy))| p.norm_sqr() / (xx * yy))
        .collect();
    Ok(FrfEstimate {
        frequencies: w.frequencies,
        pxx,
        pyy,
        pxy,
        h1,
        h2,
        coherence,
        segments,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::srs::SmallwoodFilter;

    fn rel(a: f64, b: f64) -> f64 {
        (a - b).abs() / b.abs()
    }

    /// The deterministic test vector of the notes, section 4.
    fn test_vector() -> (Vec<f64>, Vec<f64>) {
        let fs = 1000.0;
        let x: Vec<f64> = (0..4096u64)
            .map(|n| {
                let t = n as f64 / fs;
                (2.0 * PI * 50.0 * t).sin()
                    + 0.5 * (2.0 * PI * 123.0 * t + 0.3).sin()
                    + 0.2 * (((7919 * n) % 101) as f64 - 50.0) / 50.0
            })
            .collect();
        let y = SmallwoodFilter::absolute_acceleration(100.0, 0.05, 1.0 / fs)
            .unwrap()
            .filter(&x);
        (x, y)
    }

    #[test]
    fn test_vector_samples() {
        let (x, _) = test_vector();
        let expect = [
            -0.052239896669,
            0.71229529319,
            1.197015869604,
            0.946799806921,
            0.879483155651,
        ];
        for (a, b) in x.iter().zip(expect) {
            assert!((a - b).abs() < 1e-11, "{a} {b}");
        }
    }

    #[test]
    fn matches_scipy_welch_csd_h1_coherence() {
        let (x, y) = test_vector();
        let opts = WelchOptions::with_nperseg(256);
        let e = frf_estimate(&x, &y, 1e-3, &opts).unwrap();
        assert_eq!(e.segments, 31);
        assert_eq!(e.frequencies.len(), 129);
        let window = hann_periodic(256);
        assert!((window.iter().map(|w| w * w).sum::<f64>() - 96.0).abs() < 1e-12);
        // k, f, Pxx, |Pxy|, H1, Cxy (scipy 1.17.1).
        let table = [
            (
                13,
                50.781,
                8.10363821e-02,
                1.07054038e-01,
                (1.320879, -0.021937),
                1.00000,
            ),
            (
                26,
                101.562,
                3.12279816e-06,
                2.90400460e-05,
                (2.395766, -8.985462),
                0.95757,
            ),
            (
                31,
                121.094,
                1.56301077e-02,
                2.84085433e-02,
                (-1.702578, -0.636180),
                0.99999,
            ),
            (
                51,
                199.219,
                1.60260075e-06,
                4.91199451e-07,
                (-0.296114, -0.079116),
                0.99901,
            ),
            (
                128,
                500.000,
                5.56228551e-07,
                1.88564860e-08,
                (-0.033901, 0.0),
                0.99970,
            ),
        ];
        for (k, f, pxx, pxy, (h_re, h_im), cxy) in table {
            assert!((e.frequencies[k] - f).abs() < 1e-3);
            assert!(rel(e.pxx[k], pxx) < 1e-7, "Pxx[{k}] {}", e.pxx[k]);
            assert!(
                rel(e.pxy[k].norm(), pxy) < 1e-7,
                "|Pxy|[{k}] {}",
                e.pxy[k].norm()
            );
            // H1 and Cxy are printed to 6 and 5 decimals.
            let h = e.h1[k];
            assert!((h.re - h_re).abs() < 5.1e-7, "H1[{k}] {h}");
            assert!((h.im - h_im).abs() < 5.1e-7, "H1[{k}] {h}");
            assert!(
                (e.coherence[k] - cxy).abs() < 6e-6,
                "C[{k}] {}",
                e.coherence[k]
            );
            // H2 ≥ H1 in magnitude, equal where the coherence is 1.
            assert!(e.h2[k].norm() >= e.h1[k].norm() * (1.0 - 1e-12));
            assert!(rel(e.h1[k].norm() / e.h2[k].norm(), e.coherence[k]) < 1e-9);
        }
        // The separate entry points agree with the joint one.
        let p = welch_psd(&x, 1e-3, &opts).unwrap();
        let c = csd(&x, &y, 1e-3, &opts).unwrap();
        let (fc, coh) = coherence(&x, &y, 1e-3, &opts).unwrap();
        for (k, &pk) in p.values.iter().enumerate() {
            assert!(rel(pk, e.pxx[k]) < 1e-12);
        }
        assert_eq!(c.values, e.pxy);
        assert_eq!(coh, e.coherence);
        assert_eq!(fc, e.frequencies);
    }

    #[test]
    fn parseval_and_odd_segments() {
        // White-ish sequence: the integral of the PSD is the variance (Welch with Hann
        // and density scaling preserves power on average).
        let mut state: u64 = 1;
        let x: Vec<f64> = (0..20_000)
            .map(|_| {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
            })
            .collect();
        let dt = 1e-4;
        for nperseg in [512, 511] {
            let p = welch_psd(&x, dt, &WelchOptions::with_nperseg(nperseg)).unwrap();
            assert_eq!(p.values.len(), nperseg / 2 + 1);
            let df = p.frequencies[1];
            let power: f64 = p.values.iter().sum::<f64>() * df;
            assert!(rel(power, 1.0 / 12.0) < 0.03, "{nperseg}: {power}");
        }
        let custom = WelchOptions {
            nperseg: 1000,
            noverlap: Some(0),
        };
        assert_eq!(welch_psd(&x, dt, &custom).unwrap().segments, 20);
    }

    #[test]
    fn bad_input_is_an_error() {
        let x = vec![0.0; 100];
        let o = WelchOptions::default();
        assert!(matches!(
            welch_psd(&x, 1e-3, &o),
            Err(AnalysisError::TooShort { needed: 256, .. })
        ));
        assert!(welch_psd(&[], 1e-3, &o).is_err());
        assert!(welch_psd(&x, 0.0, &WelchOptions::with_nperseg(10)).is_err());
        assert!(welch_psd(&x, 1e-3, &WelchOptions::with_nperseg(1)).is_err());
        let overlap = WelchOptions {
            nperseg: 10,
            noverlap: Some(10),
        };
        assert!(welch_psd(&x, 1e-3, &overlap).is_err());
        assert!(frf_estimate(&x, &x[..99], 1e-3, &WelchOptions::with_nperseg(10)).is_err());
    }
}
