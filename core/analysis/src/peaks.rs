//! Maximax and peak detection of oscillatory records.

use crate::error::{Result, check_dt, check_range, check_signal};

/// Largest absolute value of `x` (the "maximax" of a response record).
///
/// Returns 0 for an empty slice and NaN if any sample is NaN, so that a corrupt record
/// is not silently reported as a finite maximum.
pub fn maximax(x: &[f64]) -> f64 {
    x.iter().fold(0.0_f64, |m, v| {
        let a = v.abs();
        // `m` stays NaN once it is NaN because `a > NaN` is false.
        if a > m || a.is_nan() { a } else { m }
    })
}

/// Signed extremes of a record.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Extremes {
    /// Largest value.
    pub max: f64,
    /// Index of `max` (first occurrence).
    pub argmax: usize,
    /// Smallest (most negative) value.
    pub min: f64,
    /// Index of `min` (first occurrence).
    pub argmin: usize,
}

impl Extremes {
    /// `max(|max|, |min|)`, the same as [`maximax`].
    pub fn maximax(&self) -> f64 {
        self.max.abs().max(self.min.abs())
    }
}

/// Signed maximum and minimum of `x`, with their indices.
///
/// Errors on an empty or non-finite record.
pub fn extremes(x: &[f64]) -> Result<Extremes> {
    check_signal("x", x)?;
    let mut e = Extremes {
        max: x[0],
        argmax: 0,
        min: x[0],
        argmin: 0,
    };
    for (i, &v) in x.iter().enumerate().skip(1) {
        if v > e.max {
            e.max = v;
            e.argmax = i;
        }
        if v < e.min {
            e.min = v;
            e.argmin = i;
        }
    }
    Ok(e)
}

/// Whether a peak is a maximum (positive lobe) or a minimum (negative lobe).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PeakKind {
    /// Local maximum of a positive half cycle.
    Maximum,
    /// Local minimum of a negative half cycle.
    Minimum,
}

/// One peak of an oscillatory record.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Peak {
    /// Index of the extreme sample.
    pub index: usize,
    /// Peak time in s from the first sample, refined by parabolic interpolation.
    pub time: f64,
    /// Peak value (signed), refined by parabolic interpolation.
    pub value: f64,
    /// Maximum or minimum.
    pub kind: PeakKind,
}

/// Vertex of the parabola through three equally spaced samples around index `i`.
///
/// Returns the offset in samples (within ±½ for a true discrete extremum) and the value.
pub(crate) fn parabolic_vertex(y0: f64, y1: f64, y2: f64) -> (f64, f64) {
    let curvature = y0 - 2.0 * y1 + y2;
    if curvature == 0.0 {
        return (0.0, y1);
    }
    let p = (0.5 * (y0 - y2) / curvature).clamp(-0.5, 0.5);
    (p, y1 - 0.25 * (y0 - y2) * p)
}

/// Peaks of an oscillatory signal about zero: one extremum per half cycle.
///
/// Half cycles are delimited by crossings of ±`relative_threshold`·[`maximax`]`(x)` with
/// hysteresis: a positive lobe starts when the signal rises above `+thr` and ends when it
/// falls below `-thr`, and its largest sample is the peak. This is what makes the detector
/// immune to noise ripples near the peaks and chatter near the zero crossings, provided
/// the threshold exceeds the noise. Lobes that never reach the threshold (the noisy tail
/// of a decay) give no peak.
///
/// Each peak's value and time are refined with a 3-point parabola. A lobe whose extreme
/// sample is the first or last sample of the record is dropped, because the true peak
/// may lie outside the record (e.g. `x(0)` of a cosine decay is not a peak).
///
/// The signal must oscillate about zero: remove any offset first.
/// `relative_threshold` must be in `[0, 1)`.
pub fn find_peaks(x: &[f64], dt: f64, relative_threshold: f64) -> Result<Vec<Peak>> {
    check_signal("x", x)?;
    check_dt(dt)?;
    check_range(
        "relative_threshold",
        relative_threshold,
        0.0,
        1.0 - f64::EPSILON,
        "must be in [0, 1)",
    )?;
    let thr = relative_threshold * maximax(x);
    let n = x.len();
    let mut peaks = Vec::new();
    // Current lobe: its kind and the index of its extreme sample so far.
    let mut lobe: Option<(PeakKind, usize)> = None;
    let emit = |peaks: &mut Vec<Peak>, kind: PeakKind, i: usize| {
        if i == 0 || i + 1 >= n {
            return;
        }
        let (p, value) = parabolic_vertex(x[i - 1], x[i], x[i + 1]);
        peaks.push(Peak {
            index: i,
            time: (i as f64 + p) * dt,
            value,
            kind,
        });
    };
    for (i, &v) in x.iter().enumerate() {
        lobe = match lobe {
            None if v > thr => Some((PeakKind::Maximum, i)),
            None if v < -thr => Some((PeakKind::Minimum, i)),
            None => None,
            Some((PeakKind::Maximum, best)) => {
                if v < -thr {
                    emit(&mut peaks, PeakKind::Maximum, best);
                    Some((PeakKind::Minimum, i))
                } else if v > x[best] {
                    Some((PeakKind::Maximum, i))
                } else {
                    Some((PeakKind::Maximum, best))
                }
            }
            Some((PeakKind::Minimum, best)) => {
                if v > thr {
                    emit(&mut peaks, PeakKind::Minimum, best);
                    Some((PeakKind::Maximum, i))
                } else if v < x[best] {
                    Some((PeakKind::Minimum, i))
                } else {
                    Some((PeakKind::Minimum, best))
                }
            }
        };
    }
    if let Some((kind, best)) = lobe {
        emit(&mut peaks, kind, best);
    }
    Ok(peaks)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn maximax_and_extremes() {
        assert_eq!(maximax(&[]), 0.0);
        assert_eq!(maximax(&[1.0, -3.0, 2.0]), 3.0);
        assert!(maximax(&[1.0, f64::NAN, 2.0]).is_nan());
        assert!(maximax(&[f64::NAN, 1.0]).is_nan());
        let e = extremes(&[0.5, -2.0, 1.5, -2.0]).unwrap();
        assert_eq!((e.max, e.argmax, e.min, e.argmin), (1.5, 2, -2.0, 1));
        assert_eq!(e.maximax(), 2.0);
        assert!(extremes(&[]).is_err());
        assert!(extremes(&[1.0, f64::INFINITY]).is_err());
    }

    #[test]
    fn parabola_recovers_quadratic_vertex() {
        // y = 3 - 2 (k - 0.3)^2 sampled at k = -1, 0, 1.
        let f = |k: f64| 3.0 - 2.0 * (k - 0.3) * (k - 0.3);
        let (p, v) = parabolic_vertex(f(-1.0), f(0.0), f(1.0));
        assert!((p - 0.3).abs() < 1e-12);
        assert!((v - 3.0).abs() < 1e-12);
        assert_eq!(parabolic_vertex(1.0, 1.0, 1.0), (0.0, 1.0));
    }

    #[test]
    fn sine_peaks_are_interpolated() {
        let dt = 1e-3;
        let f = 7.3;
        let x: Vec<f64> = (0..1000)
            .map(|n| (2.0 * PI * f * n as f64 * dt + 0.2).sin())
            .collect();
        let peaks = find_peaks(&x, dt, 0.1).unwrap();
        // 7.3 cycles in 1 s: 7 maxima and 7 or 8 minima, alternating.
        assert!(peaks.len() >= 14);
        for w in peaks.windows(2) {
            assert_ne!(w[0].kind, w[1].kind);
            assert!((w[1].time - w[0].time - 0.5 / f).abs() < 1e-5);
        }
        for p in &peaks {
            let expect = if p.kind == PeakKind::Maximum {
                1.0
            } else {
                -1.0
            };
            assert!((p.value - expect).abs() < 1e-5, "{p:?}");
        }
    }

    #[test]
    fn hysteresis_ignores_noise_ripple_and_tail() {
        let dt = 1e-3;
        // Ripple at 20x the frequency makes many local maxima near each crest.
        let x: Vec<f64> = (0..2000)
            .map(|n| {
                let t = n as f64 * dt;
                let env = if t < 1.0 { 1.0 } else { 0.01 };
                env * (2.0 * PI * 5.0 * t).sin() + 0.005 * (2.0 * PI * 100.0 * t).sin()
            })
            .collect();
        let peaks = find_peaks(&x, dt, 0.05).unwrap();
        // Five cycles before t = 1 s; the 1 % tail is below the 5 % threshold.
        assert_eq!(peaks.len(), 10);
        assert!(peaks.iter().all(|p| p.value.abs() > 0.9));
    }

    #[test]
    fn boundary_extremes_are_not_peaks() {
        let x: Vec<f64> = (0..300).map(|n| (n as f64 * 0.05).cos()).collect();
        let peaks = find_peaks(&x, 1.0, 0.0).unwrap();
        assert!(peaks[0].index > 0);
        assert_eq!(peaks[0].kind, PeakKind::Minimum);
    }

    #[test]
    fn bad_input_is_an_error() {
        assert!(find_peaks(&[], 1.0, 0.1).is_err());
        assert!(find_peaks(&[1.0, 2.0], 0.0, 0.1).is_err());
        assert!(find_peaks(&[1.0, 2.0], 1.0, 1.0).is_err());
        assert!(find_peaks(&[1.0, f64::NAN], 1.0, 0.1).is_err());
    }
}
