//! Offline analysis of rig recordings: the numbers a vibration lab reports.
//!
//! Pure functions on uniformly sampled `f64` records (`dt` in s; the rig samples at
//! 10 kHz). Bad input gives an [`AnalysisError`], never a panic. Equation numbers refer
//! to the thesis "Shock isolation using switchable stiffness".
//!
//! - [`peaks`]: [`maximax`], [`extremes`] and half-cycle peak detection with parabolic
//!   interpolation ([`find_peaks`]).
//! - [`decay`]: logarithmic decrement and equivalent damping of a free decay (4.11–4.13),
//!   [`log_decrement`].
//! - [`srs`]: shock response spectrum with the ramp-invariant Smallwood / ISO 18431-4
//!   filter, primary, residual and maximax ([`shock_response_spectrum`]).
//! - [`spectral`]: Welch PSD, CSD, H1, H2 and coherence as scipy computes them
//!   ([`frf_estimate`]).
//! - [`modal`]: transmissibility, half-power damping (5.2) and σ from the two natural
//!   frequencies (5.1).
//! - [`integrate`]: acceleration to velocity and displacement.
//!
//! ```
//! use rig_analysis::{SrsOptions, log_frequencies, shock_response_spectrum};
//!
//! // 1 g, 11 ms half-sine at 10 kHz.
//! let dt = 1e-4;
//! let pulse: Vec<f64> = (0..=110)
//!     .map(|n| (std::f64::consts::PI * n as f64 / 110.0).sin())
//!     .collect();
//! let freqs = log_frequencies(25.0, 1600.0, 12.0)?; // 25 Hz · 2^(k/12)
//! let srs = shock_response_spectrum(&pulse, dt, &freqs, &SrsOptions::default())?;
//! assert!((srs[24].frequency - 100.0).abs() < 1e-9);
//! assert!((srs[24].maximax - 1.591175).abs() < 1e-5);
//! # Ok::<(), rig_analysis::AnalysisError>(())
//! ```

#![warn(missing_docs)]

pub mod decay;
mod error;
pub mod integrate;
pub mod modal;
pub mod peaks;
pub mod spectral;
pub mod srs;

pub use decay::{DecayOptions, DecayPeaks, LogDecrement, log_decrement};
pub use error::{AnalysisError, Result};
pub use integrate::{
    FftIntegration, Integrated, cumulative_trapezoid, integrate_fft, integrate_rest_to_rest,
};
pub use modal::{
    HalfPower, Transmissibility, half_power_damping, sigma_from_frequencies, sigma_from_stiffness,
    transmissibility,
};
pub use peaks::{Extremes, Peak, PeakKind, extremes, find_peaks, maximax};
/// Complex numbers used by the cross spectra (re-exported from `realfft`).
pub use realfft::num_complex::Complex64;
pub use spectral::{
    Csd, FrfEstimate, Psd, WelchOptions, coherence, csd, frf_estimate, hann_periodic, welch_psd,
};
pub use srs::{
    SmallwoodFilter, SrsOptions, SrsPoint, SrsResponse, absolute_acceleration_response,
    log_frequencies, relative_displacement_response, shock_response_spectrum,
};
