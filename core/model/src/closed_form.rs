//! The shock stage of the simple model in closed form (3.3): between two switches the rig is
//! linear and time-invariant, and the versed-sine base displacement (3.2) is a sinusoid, so the
//! response is a sum of exponentials and sinusoids known exactly. Each piece's maximax is
//! found on that closed form: at the piece's ends and at the zeros of the derivative (located
//! by a safeguarded Newton iteration on the exact derivative), never by sampling a numerical
//! solution. After the last switch and the end of the pulse the motion is a free damped
//! oscillation, whose largest excursion is the first extremum (consecutive extrema shrink by
//! `e^{−ζωπ/ω_d}`), so one damped period settles it.
//!
//! The solution is written with divided differences of `x ↦ e^{xs}` at the characteristic
//! roots `λ1, λ2` and the forcing's `iw`, each computed through `φ1(x) = (eˣ − 1)/x`, so that
//! resonance (`iw = λ`, e.g. τ/T = 1 undamped) and critical damping (`λ1 = λ2`) need no
//! special case and lose no digits.

use nalgebra::Complex;
use std::f64::consts::PI;

use crate::params::RigParams;

type C = Complex<f64>;

/// `eˣ − 1` for complex `x`, without cancellation near 0.
fn expm1(x: C) -> C {
    let (a, b) = (x.re, x.im);
    let half = (0.5 * b).sin();
    C::new(a.exp_m1() * b.cos() - 2.0 * half * half, a.exp() * b.sin())
}

/// `φ1(x) = (eˣ − 1)/x`, `φ1(0) = 1`.
fn phi1(x: C) -> C {
    if x.norm() < 1e-5 {
        C::new(1.0, 0.0) + x * (0.5 + x / 6.0)
    } else {
        expm1(x) / x
    }
}

/// First divided difference of `x ↦ e^{xs}`: `(e^{as} − e^{bs})/(a − b)`.
fn dd1(a: C, b: C, eb: C, s: f64) -> C {
    eb * phi1((a - b) * s) * s
}

/// One linear piece: constant stiffness and damping, the pulse acting or not.
#[derive(Debug, Clone, Copy)]
struct Piece {
    /// Start time of the piece (s), and its length (s; infinite for the last one).
    t0: f64,
    /// ω² = k/m and 2ζω = c/m of the piece.
    w2: f64,
    two_alpha: f64,
    l1: C,
    l2: C,
    /// Relative displacement and velocity at the start.
    z0: f64,
    zd0: f64,
    /// The pulse: amplitude `a = ξc/2` and angular frequency `w = 2π/τ`; `a = 0` after it.
    a: f64,
    w: f64,
}

/// Relative displacement, velocity, acceleration and jerk at time `t0 + s`, and the base's
/// displacement, velocity, acceleration and jerk.
#[derive(Debug, Clone, Copy)]
struct State {
    z: f64,
    zd: f64,
    zdd: f64,
    zddd: f64,
    xi: f64,
    xid: f64,
    xidd: f64,
}

impl Piece {
    /// `k`, `c` per unit mass; `pulse` = (a, w) while the pulse acts.
    fn new(t0: f64, w2: f64, two_alpha: f64, z0: f64, zd0: f64, pulse: Option<(f64, f64)>) -> Self {
        let (a, w) = pulse.unwrap_or((0.0, 1.0));
        // λ² + 2αλ + ω² = 0
        let disc = C::new(0.25 * two_alpha * two_alpha - w2, 0.0).sqrt();
        let mid = C::new(-0.5 * two_alpha, 0.0);
        Self {
            t0,
            w2,
            two_alpha,
            l1: mid + disc,
            l2: mid - disc,
            z0,
            zd0,
            a,
            w,
        }
    }

    fn at(&self, s: f64) -> State {
        let (l1, l2) = (self.l1, self.l2);
        let e2 = (l2 * s).exp();
        // E = e[λ1, λ2] is the impulse response; Ė = λ1·E + e^{λ2 s}.
        let big_e = dd1(l1, l2, e2, s);
        let big_ed = l1 * big_e + e2;
        let mut z = self.zd0 * big_e.re + self.z0 * (big_ed.re + self.two_alpha * big_e.re);
        let mut zd = self.zd0 * big_ed.re - self.z0 * self.w2 * big_e.re;
        let (mut xi, mut xid, mut xidd, mut xiddd) = (0.0, 0.0, 0.0, 0.0);
        if self.a != 0.0 {
            let w = self.w;
            let t = self.t0 + s;
            let (sn, cs) = (w * t).sin_cos();
            xi = self.a * (1.0 - cs);
            xid = self.a * w * sn;
            xidd = self.a * w * w * cs;
            xiddd = -self.a * w * w * w * sn;
            // Forcing −ξ̈ = Re(g·e^{iws}), g = −a w² e^{iw t0}; its response is
            // Re(g·e[iw, λ1, λ2]), computed with the farthest pair in the denominator.
            let iw = C::new(0.0, w);
            let (s0, c0) = (w * self.t0).sin_cos();
            let g = C::new(c0, s0) * (-self.a * w * w);
            let (sw, cw) = (w * s).sin_cos();
            let ew = C::new(cw, sw);
            let e1 = (l1 * s).exp();
            let pts = [(iw, ew), (l1, e1), (l2, e2)];
            let d = |i: usize, j: usize| (pts[i].0 - pts[j].0).norm();
            let (p, q, r) = if d(0, 1) >= d(0, 2) && d(0, 1) >= d(1, 2) {
                (0, 1, 2)
            } else if d(0, 2) >= d(1, 2) {
                (0, 2, 1)
            } else {
                (1, 2, 0)
            };
            let (xp, xq, xr) = (pts[p].0, pts[q].0, pts[r].0);
            let fpr = dd1(xp, xr, pts[r].1, s);
            let frq = dd1(xr, xq, pts[q].1, s);
            // The farthest pair is never 0 apart: |iw − λ1| + |iw − λ2| ≥ 2w > 0.
            let e3 = (fpr - frq) / (xp - xq);
            // d/ds e[iw, λ1, λ2] = iw·e[iw, λ1, λ2] + e[λ1, λ2] (Leibniz rule).
            let e3d = iw * e3 + big_e;
            z += (g * e3).re;
            zd += (g * e3d).re;
        }
        let zdd = -self.w2 * z - self.two_alpha * zd - xidd;
        let zddd = -self.w2 * zd - self.two_alpha * zdd - xiddd;
        State {
            z,
            zd,
            zdd,
            zddd,
            xi,
            xid,
            xidd,
        }
    }

    /// Shortest time scale of the piece: 1/16 of it is the bracketing grid.
    fn grid_step(&self) -> f64 {
        let fastest =
            self.l1
                .norm()
                .max(self.l2.norm())
                .max(if self.a != 0.0 { self.w } else { 0.0 });
        2.0 * PI / fastest.max(1e-300) / 16.0
    }
}

/// The three functions whose zeros are the extrema of `v`, `z` and `v̈`, and their slopes.
fn extremum_functions(st: &State, p: &Piece) -> [(f64, f64); 3] {
    let jerk = -(p.w2 * st.zd + p.two_alpha * st.zdd);
    let jerk_d = -(p.w2 * st.zdd + p.two_alpha * st.zddd);
    [
        (st.zd + st.xid, st.zdd + st.xidd),
        (st.zd, st.zdd),
        (jerk, jerk_d),
    ]
}

/// |v|, |z|, |v̈| at a state.
fn observables(st: &State, p: &Piece) -> [f64; 3] {
    [
        (st.z + st.xi).abs(),
        st.z.abs(),
        (p.w2 * st.z + p.two_alpha * st.zd).abs(),
    ]
}

/// The zero of function `k` in `[lo, hi]` (opposite signs at the ends): Newton on the exact
/// derivative, falling back to bisection whenever a step leaves the bracket.
fn refine(p: &Piece, k: usize, mut lo: f64, mut hi: f64, mut f_lo: f64) -> f64 {
    let mut x = 0.5 * (lo + hi);
    let tol = 1e-14 * (1.0 + hi.abs());
    for _ in 0..100 {
        let (f, df) = extremum_functions(&p.at(x), p)[k];
        if f == 0.0 {
            return x;
        }
        if (f < 0.0) == (f_lo < 0.0) {
            lo = x;
            f_lo = f;
        } else {
            hi = x;
        }
        if hi - lo <= tol {
            break;
        }
        let newton = x - f / df;
        x = if df != 0.0 && newton > lo && newton < hi {
            newton
        } else {
            0.5 * (lo + hi)
        };
        if (newton - x).abs() == 0.0 && (f / df).abs() <= tol {
            break;
        }
    }
    x
}

/// Maximax of |v|, |z|, |v̈| over `[0, len]` of a piece, and the state at `len`.
fn piece_maximax(p: &Piece, len: f64, out: &mut [f64; 3]) -> State {
    let mut note = |st: &State| {
        for (o, v) in out.iter_mut().zip(observables(st, p)) {
            *o = o.max(v);
        }
    };
    let n = ((len / p.grid_step()).ceil() as usize).clamp(2, 1_000_000);
    let h = len / n as f64;
    let mut prev = p.at(0.0);
    note(&prev);
    let mut f_prev = extremum_functions(&prev, p);
    for i in 1..=n {
        let s = if i == n { len } else { i as f64 * h };
        let st = p.at(s);
        let f = extremum_functions(&st, p);
        for k in 0..3 {
            if (f[k].0 < 0.0) != (f_prev[k].0 < 0.0) {
                let root = refine(p, k, s - h, s, f_prev[k].0);
                note(&p.at(root));
            }
        }
        note(&st);
        prev = st;
        f_prev = f;
    }
    prev
}

/// Maximax responses `[|v|, |z|, |v̈|]` (not normalised) of the simple model under the
/// versed-sine base displacement `ξ = ξc/2 (1 − cos 2πt/τ)` (3.2), coils on at the start,
/// optionally off at `schedule.0` and on again at `schedule.1` (ideal coils, exact instants).
pub fn simple_shock_maximax(
    p: &RigParams,
    amplitude_m: f64,
    tau_s: f64,
    schedule: Option<(f64, f64)>,
) -> [f64; 3] {
    assert!(p.compound.is_none(), "closed form is for the simple model");
    let (off, on) = schedule.unwrap_or((f64::INFINITY, f64::INFINITY));
    let mut cuts = vec![0.0, tau_s];
    for t in [off, on] {
        if t.is_finite() {
            cuts.push(t);
        }
    }
    cuts.sort_by(f64::total_cmp);
    cuts.dedup();
    let (a, w) = (0.5 * amplitude_m, 2.0 * PI / tau_s);
    let coil_on = |t: f64| !(t >= off && t < on);
    let mut out = [0.0; 3];
    let (mut z, mut zd) = (0.0, 0.0);
    for (i, &t0) in cuts.iter().enumerate() {
        let (k, c) = if coil_on(t0) {
            (p.k_on_npm, p.c_on_nspm)
        } else {
            (p.k_off_npm, p.c_off_nspm)
        };
        let forced = t0 < tau_s;
        let piece = Piece::new(
            t0,
            k / p.mass_kg,
            c / p.mass_kg,
            z,
            zd,
            forced.then_some((a, w)),
        );
        let len = match cuts.get(i + 1) {
            Some(t1) => t1 - t0,
            None => {
                // Free vibration from here on: one damped period holds the first extremum of
                // each response, the largest of the rest of the run; a non-oscillating piece
                // is followed for ten of its slowest time constants.
                let wd = piece.l1.im.abs();
                if wd > 0.0 {
                    2.0 * PI / wd
                } else {
                    10.0 / piece.l1.re.abs().min(piece.l2.re.abs()).max(1e-300)
                }
            }
        };
        if len <= 0.0 {
            continue;
        }
        let end = piece_maximax(&piece, len, &mut out);
        z = end.z;
        zd = end.zd;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::Plant;
    use crate::pulse::Pulse;
    use crate::studies::{self, Damping, Model};

    #[test]
    fn divided_differences_are_exact_at_coincidence_and_away_from_it() {
        let s = 0.7;
        let (a, b) = (C::new(-0.3, 2.0), C::new(-0.1, -1.0));
        let direct = ((a * s).exp() - (b * s).exp()) / (a - b);
        assert!((dd1(a, b, (b * s).exp(), s) - direct).norm() < 1e-15);
        // a → b: the derivative s·e^{bs}.
        let near = dd1(b + C::new(1e-9, 0.0), b, (b * s).exp(), s);
        let taylor = (b * s).exp() * s * (1.0 + 0.5e-9 * s);
        assert!((near - taylor).norm() < 1e-15, "{near} {taylor}");
        assert!((expm1(C::new(1e-12, -2e-12)) - C::new(1e-12, -2e-12)).norm() < 1e-23);
    }

    /// The engine (exact piecewise-linear integration with located events), the slow way.
    fn engine_maximax(p: RigParams, tau: f64, schedule: Option<(f64, f64)>) -> [f64; 3] {
        let pulse = Pulse::VersedSine {
            amplitude_m: 1.0,
            tau_s: tau,
        };
        let mut plant = Plant::new(p, pulse, 0.0, 1.0);
        let mut t_end = tau + 3.0 * p.period_off().max(p.period_on());
        if let Some((off, on)) = schedule {
            plant.schedule().at(off, 0.0);
            plant.schedule().at(on, 1.0);
            t_end += on;
        }
        let mut rec = studies::Recorder::new(None, true);
        plant.set_max_section((tau / 2000.0).min(1.0 / 2000.0));
        plant.advance_watched(t_end, &mut rec);
        [rec.max_abs_disp, rec.max_rel_disp, rec.max_abs_accel]
    }

    #[test]
    fn passive_maximax_is_the_versed_sine_srs() {
        // Base displacement → absolute displacement obeys the SRS equation (Table 2.1):
        // shock-analysis-references §3, undamped versed sine, incl. resonance at τ/T = 1.
        for (tau, maximax) in [(0.5, 1.3333), (1.0, 1.7051), (1.5, 1.5625)] {
            let p = RigParams::normalised(0.0, 0.0);
            let m = simple_shock_maximax(&p, 1.0, tau, None)[0];
            assert!((m - maximax).abs() < 1e-4, "τ/T {tau}: {m}");
        }
        // Short pulses: the maximax is the residual amplitude, known exactly (2.13).
        for tau in [0.1, 0.25, 0.4] {
            let p = RigParams::normalised(0.0, 0.0);
            let m = simple_shock_maximax(&p, 1.0, tau, None)[0];
            let exact = crate::theory::srs_residual_undamped(crate::pulse::Shape::VersedSine, tau);
            assert!((m - exact).abs() < 1e-12, "τ/T {tau}: {m} vs {exact}");
        }
    }

    #[test]
    fn matches_the_event_located_simulation_across_the_envelope() {
        // σ from none to nearly all, resonance on and off (τ/T = 1; σ = 0.75 at τ/T = 2),
        // damping from none through critical in the off state (ζ/√(1−σ) ≥ 1), delays.
        let mut worst: f64 = 0.0;
        for tau in [0.25, 0.5, 1.0, 2.0] {
            for sigma in [0.0, 0.3, 0.75, 0.96, 0.98] {
                for zeta in [0.0, 0.05, 0.2] {
                    for (d1, d2) in [(0.0, 0.0), (0.2, 0.0), (0.0, 0.5), (0.3, 1.0)] {
                        let p = studies::shock_rig(Model::Simple, sigma, 0.0, Damping::Fixed(zeta));
                        let sch = Some((d1 * tau, tau * (1.0 + d2)));
                        for schedule in [None, sch] {
                            let a = simple_shock_maximax(&p, 1.0, tau, schedule);
                            let b = engine_maximax(p, tau, schedule);
                            for i in 0..3 {
                                let rel = (a[i] - b[i]).abs() / b[i];
                                worst = worst.max(rel);
                                // The engine holds the base acceleration linear over its
                                // sections of h = τ/2000: an error of (wh)²/12 = 8.2e-7.
                                assert!(
                                    rel < 1.5e-6,
                                    "τ {tau} σ {sigma} ζ {zeta} Δ {d1},{d2} {schedule:?} [{i}]: \
                                     closed form {} engine {}",
                                    a[i],
                                    b[i]
                                );
                            }
                        }
                    }
                }
            }
        }
        eprintln!("largest relative difference to the engine: {worst:.1e}");
    }
}
