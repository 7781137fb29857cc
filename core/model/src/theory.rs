//! Closed forms of the thesis, for the studies' theory columns, the controller's reports and
//! the tests.

use std::f64::consts::PI;

/// Amplitude ratio per cycle of the undamped on-off law, `1 − σ` (4.5).
pub fn decay_ratio_per_cycle(sigma: f64) -> f64 {
    1.0 - sigma
}

/// Logarithmic decrement of the on-off law, `δ = −ln(1 − σ)` (4.12, 6.4).
pub fn log_decrement_4_12(sigma: f64) -> f64 {
    -(1.0 - sigma).ln()
}

/// Equivalent viscous damping ratio of a logarithmic decrement, `ζ = δ/√(4π² + δ²)` (4.13).
pub fn equivalent_damping_4_13(delta: f64) -> f64 {
    delta / (4.0 * PI * PI + delta * delta).sqrt()
}

/// Logarithmic decrement of a viscously damped oscillator, the inverse of (4.13):
/// `δ = 2πζ/√(1 − ζ²)`; `+∞` for `ζ ≥ 1` (no oscillation, so no decrement).
pub fn log_decrement_inverse_4_13(zeta: f64) -> f64 {
    if zeta >= 1.0 {
        f64::INFINITY
    } else {
        2.0 * PI * zeta / (1.0 - zeta * zeta).sqrt()
    }
}

/// Equivalent damping of the undamped on-off law, (4.12) into (4.13).
pub fn zeta_eq(sigma: f64) -> f64 {
    equivalent_damping_4_13(log_decrement_4_12(sigma))
}

/// Small-σ asymptote of [`zeta_eq`], `σ/2π` (fig. 4.11).
pub fn zeta_eq_asymptote(sigma: f64) -> f64 {
    sigma / (2.0 * PI)
}

/// Total damping with light passive damping, `ζ_t ≈ ζ + ζ_eq(σ)` (fig. 4.13, 6.4.3).
pub fn zeta_total_light_damping(zeta: f64, sigma: f64) -> f64 {
    zeta + zeta_eq(sigma)
}

/// Compound model: the mass ratio `μ` for a stiffness ratio σ and frequency ratio Ω (4.43):
/// `μ = 1 / (1 + Ω²(1/σ − 1))`.
pub fn mu_for_omega(sigma: f64, omega: f64) -> f64 {
    1.0 / (1.0 + omega * omega * (1.0 / sigma - 1.0))
}

/// Compound model: frequency ratio `Ω = √((1−μ)σ / ((1−σ)μ))` (3.28).
pub fn omega_ratio(mu: f64, sigma: f64) -> f64 {
    ((1.0 - mu) * sigma / ((1.0 - sigma) * mu)).sqrt()
}

/// Compound model: percentage of the energy dissipated by one impact (4.38).
pub fn impact_energy_dissipated_pct(omega: f64, sigma: f64) -> f64 {
    let r = 1.0 / sigma - 1.0;
    let bracket = r * omega + (0.5 * PI * omega).sin();
    (1.0 - sigma / (1.0 + omega * omega * r) * bracket * bracket) * 100.0
}

/// Optimum mass ratio for `Ω = 3, 7, 11, …`: `μ = 1/(Ω + 1)` (4.41).
pub fn optimum_mu(omega: f64) -> f64 {
    1.0 / (omega + 1.0)
}

/// Optimum stiffness ratio for `Ω = 3, 7, 11, …`: `σ = Ω/(Ω + 1)` (4.42).
pub fn optimum_sigma(omega: f64) -> f64 {
    omega / (omega + 1.0)
}

/// Undamped SDOF residual amplitude (normalised) after a unit pulse of duration ratio
/// `r = τ/T` (2.9, 2.11, 2.13; shock-analysis-references §3).
pub fn srs_residual_undamped(shape: crate::pulse::Shape, r: f64) -> f64 {
    use crate::pulse::Shape;
    match shape {
        Shape::Rectangular => 2.0 * (PI * r).sin().abs(),
        Shape::HalfSine => {
            if (r - 0.5).abs() < 1e-12 {
                PI / 2.0
            } else {
                let beta = 1.0 / (2.0 * r);
                2.0 * beta * (PI * r).cos().abs() / (1.0 - beta * beta).abs()
            }
        }
        Shape::VersedSine => {
            if (r - 1.0).abs() < 1e-12 {
                PI / 2.0
            } else {
                (PI * r).sin().abs() / (1.0 - r * r).abs()
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decrement_and_damping_round_trip() {
        let delta = log_decrement_inverse_4_13(0.05);
        assert!((delta - 0.314553).abs() < 1e-6);
        assert!((equivalent_damping_4_13(delta) - 0.05).abs() < 1e-15);
        assert_eq!(log_decrement_inverse_4_13(1.0), f64::INFINITY);
        assert_eq!(log_decrement_inverse_4_13(2.0), f64::INFINITY);
        // On-off law at σ = 0.5: δ = ln 2.
        assert!((log_decrement_4_12(0.5) - 2f64.ln()).abs() < 1e-15);
        assert!((zeta_eq(0.5) - 0.1096526).abs() < 1e-7);
    }

    #[test]
    fn zeta_eq_of_the_rig() {
        // Table 6.3: nylon 12 V, σ = 0.484, ζ = 0.045 → total 0.150.
        let z = zeta_total_light_damping(0.045, 0.484);
        assert!((z - 0.150).abs() < 1e-3, "{z}");
        assert!((zeta_eq(0.5) - 0.1096).abs() < 1e-4);
        assert!((zeta_eq(0.01) / zeta_eq_asymptote(0.01) - 1.0).abs() < 0.01);
    }

    #[test]
    fn impact_optimum_dissipates_everything() {
        // App. E: Ω = 3 ⇒ σ = 0.75, μ = 0.25, 100 % dissipated by the first impact.
        assert!((optimum_sigma(3.0) - 0.75).abs() < 1e-15);
        assert!((optimum_mu(3.0) - 0.25).abs() < 1e-15);
        assert!((mu_for_omega(0.75, 3.0) - 0.25).abs() < 1e-12);
        assert!((impact_energy_dissipated_pct(3.0, 0.75) - 100.0).abs() < 1e-9);
        // Ω = 1: the masses move together, nothing is dissipated.
        assert!(impact_energy_dissipated_pct(1.0, 0.5).abs() < 1e-9);
        // (D2) for Ω = 3: E_d = σ²(3 − 4σ²)... as a fraction; check one value against (4.38).
        // (4.46) in μ, σ form agrees with (4.38).
        for &(omega, sigma) in &[(3.0, 0.5), (5.0, 0.6), (7.0, 0.8)] {
            let mu = mu_for_omega(sigma, omega);
            let s46 = {
                let b: f64 = (1.0 - sigma).sqrt() * (1.0 - mu).sqrt()
                    + (mu * sigma).sqrt() * (0.5 * PI * omega_ratio(mu, sigma)).sin();
                (1.0 - b * b) * 100.0
            };
            assert!((s46 - impact_energy_dissipated_pct(omega, sigma)).abs() < 1e-9);
        }
    }

    #[test]
    fn srs_residual_table() {
        use crate::pulse::Shape;
        // shock-analysis-references §3, residual column.
        let cases = [
            (Shape::HalfSine, 0.2, 0.7705),
            (Shape::HalfSine, 1.0, 1.3333),
            (Shape::VersedSine, 0.5, 1.3333),
            (Shape::VersedSine, 1.5, 0.8),
            (Shape::Rectangular, 0.8, 1.1756),
        ];
        for (s, r, want) in cases {
            assert!(
                (srs_residual_undamped(s, r) - want).abs() < 1e-4,
                "{s:?} {r}"
            );
        }
    }
}
