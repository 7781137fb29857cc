//! Error type shared by every analysis routine, and the input checks that produce it.

use thiserror::Error;

/// Why an analysis could not be carried out on the data it was given.
///
/// Every public routine validates its input and returns one of these rather than
/// panicking, because the data comes from recordings that may be truncated or corrupt.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum AnalysisError {
    /// A signal that must hold samples holds none.
    #[error("signal `{name}` is empty")]
    Empty {
        /// Which argument.
        name: &'static str,
    },
    /// A signal is shorter than the routine needs.
    #[error("signal `{name}` has {got} samples, at least {needed} are needed")]
    TooShort {
        /// Which argument.
        name: &'static str,
        /// Samples required.
        needed: usize,
        /// Samples given.
        got: usize,
    },
    /// Two signals that must be sampled together have different lengths.
    #[error("signals `{a}` ({len_a} samples) and `{b}` ({len_b} samples) differ in length")]
    LengthMismatch {
        /// First argument.
        a: &'static str,
        /// Its length.
        len_a: usize,
        /// Second argument.
        b: &'static str,
        /// Its length.
        len_b: usize,
    },
    /// A sample is NaN or infinite.
    #[error("signal `{name}` has a non-finite value at index {index}")]
    NonFinite {
        /// Which argument.
        name: &'static str,
        /// First offending index.
        index: usize,
    },
    /// A scalar parameter is out of its allowed range.
    #[error("parameter `{name}` = {value} is invalid: {reason}")]
    InvalidParameter {
        /// Which parameter.
        name: &'static str,
        /// The value given.
        value: f64,
        /// What it must satisfy.
        reason: &'static str,
    },
    /// A frequency is at or above the Nyquist frequency of the record.
    #[error("frequency {frequency} Hz is not below the Nyquist frequency {nyquist} Hz")]
    AboveNyquist {
        /// The offending frequency in Hz.
        frequency: f64,
        /// Half the sample rate in Hz.
        nyquist: f64,
    },
    /// Too few peaks were found to compute a decay.
    #[error("found {found} usable peaks, at least {needed} are needed")]
    NotEnoughPeaks {
        /// Peaks found in the window.
        found: usize,
        /// Peaks required.
        needed: usize,
    },
    /// No resonance peak, or no half-power crossing on one side of it.
    #[error("half-power analysis failed: {reason}")]
    HalfPower {
        /// What was missing.
        reason: &'static str,
    },
}

/// Result of every fallible analysis routine.
pub type Result<T> = std::result::Result<T, AnalysisError>;

pub(crate) fn check_signal(name: &'static str, x: &[f64]) -> Result<()> {
    if x.is_empty() {
        return Err(AnalysisError::Empty { name });
    }
    match x.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(AnalysisError::NonFinite { name, index }),
        None => Ok(()),
    }
}

pub(crate) fn check_min_len(name: &'static str, x: &[f64], needed: usize) -> Result<()> {
    check_signal(name, x)?;
    if x.len() < needed {
        return Err(AnalysisError::TooShort {
            name,
            needed,
            got: x.len(),
        });
    }
    Ok(())
}

pub(crate) fn check_same_len(a: &'static str, x: &[f64], b: &'static str, y: &[f64]) -> Result<()> {
    if x.len() != y.len() {
        return Err(AnalysisError::LengthMismatch {
            a,
            len_a: x.len(),
            b,
            len_b: y.len(),
        });
    }
    Ok(())
}

pub(crate) fn check_positive(name: &'static str, value: f64) -> Result<()> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(AnalysisError::InvalidParameter {
            name,
            value,
            reason: "must be finite and > 0",
        })
    }
}

pub(crate) fn check_dt(dt: f64) -> Result<()> {
    check_positive("dt", dt)
}

pub(crate) fn check_range(
    name: &'static str,
    value: f64,
    lo: f64,
    hi: f64,
    reason: &'static str,
) -> Result<()> {
    if value.is_finite() && value >= lo && value <= hi {
        Ok(())
    } else {
        Err(AnalysisError::InvalidParameter {
            name,
            value,
            reason,
        })
    }
}
