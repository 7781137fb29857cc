//! Exact discretisation of one linear section of the rig.
//!
//! Between switches the rig is linear and time-invariant. In relative coordinates
//! `z = v − ξ` (so that every pulse, displacement- or acceleration-defined, enters the same
//! way) one mass on stiffness `k` and damper `c` obeys
//!
//! `m z̈ + c ż + k z = −m ξ̈(t)`  (3.3 and 2.14 written for the relative motion)
//!
//! With the input `ξ̈` linear over a step of length `h` (first-order hold), the state after the
//! step is exactly `x(h) = Φ x(0) + Γ0 u(0) + Γ1 u(h)`. `Φ`, `Γ0`, `Γ1` come from one matrix
//! exponential of the augmented 4×4 system `[x, u, u̇]`, so the only error is the hold of the
//! input itself: zero for piecewise-linear inputs (rectangular pulses, recorded accelerations)
//! and O((ωh)²) relative for smooth ones.
//!
//! The augmented exponential is block triangular: `Φ = e^{Ah}`, and its input columns are
//! `h φ1(Ah) B` and `h² φ2(Ah) B` with `φ1(X) = Σ X^j/(j+1)!`, `φ2(X) = Σ X^j/(j+2)!`. For the
//! steps the engine takes (a sample, a fraction of it during a coil transient: `ωh` of a few
//! hundredths) the three series converge to rounding in a handful of terms when `X` is
//! balanced by `ω` (`y = [z, ż/ω]`, so every entry of `X` is of order `ωh`); that costs tens
//! of nanoseconds where the general Padé exponential (nalgebra, kept for long steps) costs
//! microseconds, which matters because every step of an RL transient has its own stiffness.

use nalgebra::{Matrix2, Matrix4, Vector2};

/// State-transition matrices of one section `(k, c, m)` over a step `h`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Propagator {
    pub k: f64,
    pub c: f64,
    pub m: f64,
    pub h: f64,
    pub phi: Matrix2<f64>,
    pub gamma0: Vector2<f64>,
    pub gamma1: Vector2<f64>,
}

impl Propagator {
    pub fn new(k: f64, c: f64, m: f64, h: f64) -> Self {
        Self::by_series(k, c, m, h).unwrap_or_else(|| Self::by_pade(k, c, m, h))
    }

    /// Largest balanced step norm `‖X‖∞` summed as a series; beyond it the Padé exponential.
    /// At 0.5 the 18th term is below 1e-20 of the first.
    const SERIES_NORM: f64 = 0.5;

    /// The Taylor series of `e^X`, `φ1(X)`, `φ2(X)` in the balanced coordinates (module doc),
    /// or `None` where they do not apply (no restoring stiffness, a long step, h = 0).
    fn by_series(k: f64, c: f64, m: f64, h: f64) -> Option<Self> {
        let (a, b) = (k / m, c / m);
        if !(a > 0.0 && h > 0.0 && a.is_finite() && b.is_finite()) {
            return None;
        }
        let w = a.sqrt();
        // X = D (A h) D⁻¹ with D = diag(1, 1/ω): [[0, ωh], [−ωh, −bh]].
        let x = Matrix2::new(0.0, w * h, -w * h, -b * h);
        if x.abs().row_sum().max() > Self::SERIES_NORM {
            return None;
        }
        // T_j = X^j/j!; E = ΣT_j, P1 = ΣT_j/(j+1)!·j!, P2 = ΣT_j/(j+2)!·j! (columns 2 only for
        // P1 and P2: B = [0, −1] has no first component).
        let mut t = Matrix2::<f64>::identity();
        let mut e = t;
        let mut p1 = Vector2::new(0.0, 1.0);
        let mut p2 = Vector2::new(0.0, 0.5);
        for j in 1..40 {
            t = t * x / j as f64;
            let col = t.column(1).into_owned();
            let f = j as f64;
            e += t;
            p1 += col / (f + 1.0);
            p2 += col / ((f + 1.0) * (f + 2.0));
            if t.abs().max() <= 1e-18 {
                break;
            }
        }
        // Back to [z, ż]: Φ = D⁻¹ E D, h φ1 B = −(h/ω) D⁻¹ P1 e₂, h² φ2 B likewise.
        let phi = Matrix2::new(e[(0, 0)], e[(0, 1)] / w, e[(1, 0)] * w, e[(1, 1)]);
        let ga = Vector2::new(-h / w * p1[0], -h * p1[1]);
        let gb = Vector2::new(-h * h / w * p2[0], -h * h * p2[1]);
        Some(Self {
            k,
            c,
            m,
            h,
            phi,
            gamma0: ga - gb / h,
            gamma1: gb / h,
        })
    }

    /// The augmented 4×4 exponential (nalgebra's Padé), for any step.
    fn by_pade(k: f64, c: f64, m: f64, h: f64) -> Self {
        // Augmented generator for x' = A x + B u, u' = s, s' = 0 (s = slope of the hold).
        let mut g = Matrix4::<f64>::zeros();
        g[(0, 1)] = 1.0;
        g[(1, 0)] = -k / m;
        g[(1, 1)] = -c / m;
        g[(1, 2)] = -1.0; // B = [0, -1]: the base acceleration forces the relative motion
        g[(2, 3)] = 1.0;
        let e = (g * h).exp();
        let phi = Matrix2::new(e[(0, 0)], e[(0, 1)], e[(1, 0)], e[(1, 1)]);
        let ga = Vector2::new(e[(0, 2)], e[(1, 2)]);
        let gb = Vector2::new(e[(0, 3)], e[(1, 3)]);
        // u(t) = u0 + (u1 - u0) t/h  ⇒  x(h) = Φ x0 + Γa u0 + Γb (u1 - u0)/h
        let (gamma0, gamma1) = if h > 0.0 {
            (ga - gb / h, gb / h)
        } else {
            (Vector2::zeros(), Vector2::zeros())
        };
        Self {
            k,
            c,
            m,
            h,
            phi,
            gamma0,
            gamma1,
        }
    }

    /// State `[z, ż]` after one step, with base acceleration `u0` at its start and `u1` at
    /// its end.
    #[inline]
    pub fn step(&self, x: Vector2<f64>, u0: f64, u1: f64) -> Vector2<f64> {
        self.phi * x + self.gamma0 * u0 + self.gamma1 * u1
    }

    pub fn matches(&self, k: f64, c: f64, m: f64, h: f64) -> bool {
        self.k == k && self.c == c && self.m == m && self.h == h
    }
}

/// A small most-recently-used cache of propagators, so the regular sample step of each
/// stiffness state costs one 2×2 product instead of a matrix exponential. Fixed capacity,
/// no allocation after construction.
#[derive(Debug, Clone, Default)]
pub struct PropagatorCache {
    entries: [Option<Propagator>; 8],
    next: usize,
}

impl PropagatorCache {
    pub fn get(&mut self, k: f64, c: f64, m: f64, h: f64) -> Propagator {
        for p in self.entries.iter().flatten() {
            if p.matches(k, c, m, h) {
                return *p;
            }
        }
        let p = Propagator::new(k, c, m, h);
        self.entries[self.next] = Some(p);
        self.next = (self.next + 1) % self.entries.len();
        p
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn free_damped_oscillation_matches_closed_form() {
        let (m, k, zeta): (f64, f64, f64) = (0.0753, 936.6, 0.045);
        let c = 2.0 * zeta * (k * m).sqrt();
        let wn = (k / m).sqrt();
        let wd = wn * (1.0 - zeta * zeta).sqrt();
        let h = 1e-4;
        let p = Propagator::new(k, c, m, h);
        let mut x = Vector2::new(1e-3, 0.0);
        let n = 2000;
        for _ in 0..n {
            x = p.step(x, 0.0, 0.0);
        }
        let t = n as f64 * h;
        let exact =
            1e-3 * (-zeta * wn * t).exp() * ((wd * t).cos() + zeta * wn / wd * (wd * t).sin());
        assert!((x[0] - exact).abs() < 1e-12, "{} vs {}", x[0], exact);
    }

    #[test]
    fn ramp_input_is_exact() {
        // Undamped z'' + w² z = -a t (a ramp): z = -(a/w²)(t - sin(wt)/w).
        let (m, k) = (1.0, 4.0 * std::f64::consts::PI.powi(2));
        let w = (k / m).sqrt();
        let a = 3.0;
        let h = 0.05; // coarse on purpose: a ramp is held exactly
        let p = Propagator::new(k, 0.0, m, h);
        let mut x = Vector2::zeros();
        let mut t: f64 = 0.0;
        for _ in 0..40 {
            x = p.step(x, a * t, a * (t + h));
            t += h;
        }
        let exact = -(a / (w * w)) * (t - (w * t).sin() / w);
        assert!((x[0] - exact).abs() < 1e-12);
    }

    #[test]
    fn series_and_pade_agree_to_rounding() {
        // Every regime the engine meets: the presets' sections at a sample and during a coil
        // transient, heavy damping, and the normalised rigs of the studies.
        for (k, c, m) in [
            (936.6, 0.54, 0.0753),
            (252.0, 0.21, 0.0753),
            (4.0 * std::f64::consts::PI.powi(2), 0.0, 1.0),
            (1.0, 1.9, 1.0),
            (1.0, 50.0, 1.0),
        ] {
            for h in [1e-6, 2.25e-5, 1e-4, 1e-3] {
                let (s, p) = match Propagator::by_series(k, c, m, h) {
                    Some(s) => (s, Propagator::by_pade(k, c, m, h)),
                    None => continue,
                };
                // The Padé exponential of the unbalanced 4×4 is the less accurate of the two:
                // at k 936.6, h 1 ms its Γ0 is 5.6e-14 off the 40-digit value, the series's
                // 4e-17 (mpmath).
                let close = |a: f64, b: f64, scale: f64| (a - b).abs() <= 1e-12 * scale;
                let w = (k / m).sqrt();
                for (i, j) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
                    // Entries in the units of the balanced state: z, ż/ω.
                    let scale = [[1.0, 1.0 / w], [w, 1.0]][i][j];
                    assert!(
                        close(s.phi[(i, j)], p.phi[(i, j)], scale),
                        "Φ{i}{j} k {k} c {c} h {h}: {} vs {}",
                        s.phi[(i, j)],
                        p.phi[(i, j)]
                    );
                }
                for i in 0..2 {
                    // The response to a unit input over the step: z ~ h², ż ~ h.
                    let scale = if i == 0 { h * h } else { h };
                    assert!(
                        close(s.gamma0[i], p.gamma0[i], scale),
                        "Γ0[{i}] k {k} c {c} h {h}: {} vs {}",
                        s.gamma0[i],
                        p.gamma0[i]
                    );
                    assert!(
                        close(s.gamma1[i], p.gamma1[i], scale),
                        "Γ1[{i}] k {k} c {c} h {h}: {} vs {}",
                        s.gamma1[i],
                        p.gamma1[i]
                    );
                }
            }
        }
        // Outside the series: no stiffness, or a step of a tenth of a period and more.
        assert!(Propagator::by_series(0.0, 0.1, 1.0, 1e-3).is_none());
        assert!(Propagator::by_series(1.0, 0.0, 1.0, 0.6).is_none());
        assert!(Propagator::by_series(1.0, 0.0, 1.0, 0.0).is_none());
    }

    #[test]
    fn cache_reuses_entries() {
        let mut c = PropagatorCache::default();
        let a = c.get(1.0, 0.1, 1.0, 0.01);
        let b = c.get(1.0, 0.1, 1.0, 0.01);
        assert_eq!(a, b);
        for i in 0..20 {
            c.get(1.0 + i as f64, 0.0, 1.0, 0.01);
        }
        assert!(c.get(1.0, 0.1, 1.0, 0.01).matches(1.0, 0.1, 1.0, 0.01));
    }
}
