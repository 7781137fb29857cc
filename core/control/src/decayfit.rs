//! The rig identified from one switched free decay: the residual stage's decay is a free
//! vibration at `(ω_on, ζ_on)` while the coils are on and at `(ω_off, ζ_off)` while they are
//! off, with the displacement and velocity continuous across the switches. Fitting the whole
//! decay with these four numbers and the initial state (six in all, against one pair of
//! free numbers per stretch when the stretches are fitted apart) is what makes one decay
//! enough: the mass acceleration `y = −ω²x − 2ζω ẋ` of the model, propagated exactly between
//! samples, against the measured one. The initial state enters linearly (variable
//! projection); the four others, and the offset of the switching instants from the believed
//! ones (an actuation delay that is not the one rigd uses), by Levenberg–Marquardt from the
//! quarter-period durations.
//! Off the control thread: it allocates and takes milliseconds.

/// One state's natural frequency (rad/s) and damping ratio.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StateParams {
    pub omega: f64,
    pub zeta: f64,
}

/// The fit of a decay.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DecayFit {
    pub on: StateParams,
    pub off: StateParams,
    /// One standard deviation of (ω_on, ζ_on, ω_off, ζ_off).
    pub sd: [f64; 4],
    /// How much later the coils switched than believed, s (an actuation delay that differs
    /// from the one rigd uses by this much).
    pub switch_offset_s: f64,
    /// RMS of the residual, m/s² (the sensor noise when the model holds).
    pub rms_residual: f64,
    /// Stretches of each state in the decay (on, off).
    pub stretches: (u32, u32),
    pub samples: usize,
}

impl DecayFit {
    /// σ = 1 − (ω_off/ω_on)² (5.1) and its standard deviation.
    pub fn sigma(&self) -> (f64, f64) {
        let r = self.off.omega / self.on.omega;
        let d_on = 2.0 * r * r / self.on.omega * self.sd[0];
        let d_off = 2.0 * r / self.on.omega * self.sd[2];
        let sigma = rig_model::params::sigma_5_1(self.off.omega, self.on.omega);
        (sigma, d_on.hypot(d_off))
    }
}

/// Exact transition over `dt` of `ẍ + 2ζω ẋ + ω² x = 0` (under-damped).
fn transition(p: StateParams, dt: f64) -> [[f64; 2]; 2] {
    let a = p.zeta * p.omega;
    let wd = p.omega * (1.0 - p.zeta * p.zeta).max(1e-12).sqrt();
    let (s, c, e) = ((wd * dt).sin(), (wd * dt).cos(), (-a * dt).exp());
    [
        [e * (c + a / wd * s), e * s / wd],
        [-e * p.omega * p.omega / wd * s, e * (c - a / wd * s)],
    ]
}

fn mat_mul(a: &[[f64; 2]; 2], b: &[[f64; 2]; 2]) -> [[f64; 2]; 2] {
    core::array::from_fn(|i| core::array::from_fn(|j| a[i][0] * b[0][j] + a[i][1] * b[1][j]))
}

/// The measured decay: per sample `n` (at `n·dt`), the mass acceleration (m/s²) and whether
/// the coils were believed on at the rig during the interval before it (the commanded state,
/// delayed by the actuation delay rigd uses). A state change between samples `n − 1` and `n`
/// is believed to happen mid-interval; the fit finds the actual instants' common offset.
#[derive(Debug, Clone, Copy)]
pub struct Decay<'a> {
    pub on: &'a [bool],
    pub accel: &'a [f64],
    pub dt: f64,
}

/// Parameters of the model: (ω_on, ζ_on, ω_off, ζ_off, δ), δ the offset of the actual
/// switching instants from the believed ones, s.
const NP: usize = 5;
type Params = [f64; NP];

/// The largest switching offset the fit considers, s (beyond it, the delay rigd uses is
/// wrong by more than the identification should absorb).
const MAX_OFFSET_S: f64 = 5e-3;

/// A decay prepared for the fit: its believed switches (time, new state).
struct Prepared<'a> {
    d: &'a Decay<'a>,
    switches: Vec<(f64, bool)>,
}

impl<'a> Prepared<'a> {
    fn new(d: &'a Decay<'a>) -> Self {
        let switches = (1..d.on.len())
            .filter(|&n| d.on[n] != d.on[n - 1])
            .map(|n| ((n as f64 - 0.5) * d.dt, d.on[n]))
            .collect();
        Self { d, switches }
    }

    /// The residuals of the model `q` with the best initial state into `r`; returns their
    /// sum of squares.
    fn residuals(&self, q: &Params, r: &mut Vec<f64>) -> f64 {
        let d = self.d;
        let states = [
            StateParams {
                omega: q[2],
                zeta: q[3],
            },
            StateParams {
                omega: q[0],
                zeta: q[1],
            },
        ];
        let phi = states.map(|s| transition(s, d.dt));
        let c = states.map(|s| [-s.omega * s.omega, -2.0 * s.zeta * s.omega]);
        let delta = q[4];
        let (mut k, mut state) = (0, usize::from(d.on[0]));
        while k < self.switches.len() && self.switches[k].0 + delta <= 0.0 {
            state = usize::from(self.switches[k].1);
            k += 1;
        }
        // Rows of the map from the initial state to each observation.
        let mut x = [[1.0, 0.0], [0.0, 1.0]];
        let mut rows = Vec::with_capacity(d.accel.len());
        let (mut ata, mut atb) = ([[0.0; 2]; 2], [0.0; 2]);
        for (n, &y) in d.accel.iter().enumerate() {
            if n > 0 {
                let t = n as f64 * d.dt;
                let mut from = t - d.dt;
                let mut split = false;
                while k < self.switches.len() && self.switches[k].0 + delta <= t {
                    let at = (self.switches[k].0 + delta).max(from);
                    x = mat_mul(&transition(states[state], at - from), &x);
                    from = at;
                    state = usize::from(self.switches[k].1);
                    k += 1;
                    split = true;
                }
                x = if split {
                    mat_mul(&transition(states[state], t - from), &x)
                } else {
                    mat_mul(&phi[state], &x)
                };
            }
            let m = [
                c[state][0] * x[0][0] + c[state][1] * x[1][0],
                c[state][0] * x[0][1] + c[state][1] * x[1][1],
            ];
            for i in 0..2 {
                for j in 0..2 {
                    ata[i][j] += m[i] * m[j];
                }
                atb[i] += m[i] * y;
            }
            rows.push(m);
        }
        let det = ata[0][0] * ata[1][1] - ata[0][1] * ata[1][0];
        let x0 = if det.abs() > 0.0 {
            [
                (ata[1][1] * atb[0] - ata[0][1] * atb[1]) / det,
                (ata[0][0] * atb[1] - ata[1][0] * atb[0]) / det,
            ]
        } else {
            [0.0, 0.0]
        };
        r.clear();
        let mut rss = 0.0;
        for (m, &y) in rows.iter().zip(d.accel) {
            let e = y - (m[0] * x0[0] + m[1] * x0[1]);
            rss += e * e;
            r.push(e);
        }
        rss
    }

    /// Stretches of each state (on, off) between two switches, and the median duration of
    /// each, s.
    fn stretches(&self) -> ((u32, u32), [Option<f64>; 2]) {
        let mut lens: [Vec<f64>; 2] = [Vec::new(), Vec::new()];
        for w in self.switches.windows(2) {
            lens[usize::from(w[0].1)].push(w[1].0 - w[0].0);
        }
        let median = |v: &mut Vec<f64>| {
            v.sort_unstable_by(f64::total_cmp);
            (!v.is_empty()).then(|| v[v.len() / 2])
        };
        let counts = (lens[1].len() as u32, lens[0].len() as u32);
        let [mut off, mut on] = lens;
        (counts, [median(&mut on), median(&mut off)])
    }
}

/// Solves `a x = b` by Gaussian elimination with partial pivoting.
fn solve<const N: usize>(mut a: [[f64; N]; N], mut b: [f64; N]) -> Option<[f64; N]> {
    for col in 0..N {
        let piv = (col..N).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[piv][col].abs() < 1e-300 {
            return None;
        }
        a.swap(col, piv);
        b.swap(col, piv);
        let pivot_row = a[col];
        for row in col + 1..N {
            let f = a[row][col] / pivot_row[col];
            for (v, p) in a[row].iter_mut().zip(pivot_row).skip(col) {
                *v -= f * p;
            }
            b[row] -= f * b[col];
        }
    }
    let mut x = [0.0; N];
    for row in (0..N).rev() {
        let s: f64 = (row + 1..N).map(|k| a[row][k] * x[k]).sum();
        x[row] = (b[row] - s) / a[row][row];
    }
    Some(x)
}

/// Keeps the parameters physical: positive frequencies, damping in (−0.5, 0.9), the offset
/// within [`MAX_OFFSET_S`].
fn admissible(q: &Params) -> bool {
    q[0] > 0.0 && q[2] > 0.0 && q[1].abs() < 0.9 && q[3].abs() < 0.9 && q[4].abs() <= MAX_OFFSET_S
}

/// Levenberg–Marquardt from `q` (the offset δ held where it is unless `free_offset`);
/// returns the parameters, `JᵀJ` at them and the rss.
fn refine(
    p: &Prepared,
    mut q: Params,
    free_offset: bool,
) -> Option<(Params, [[f64; NP]; NP], f64)> {
    let (mut r, mut rp) = (Vec::new(), Vec::new());
    let mut rss = p.residuals(&q, &mut r);
    let mut lambda = 1e-3;
    let mut jac: Vec<Params> = vec![[0.0; NP]; r.len()];
    let mut last = [[0.0; NP]; NP];
    for _ in 0..80 {
        for k in 0..NP {
            if k == 4 && !free_offset {
                for row in jac.iter_mut() {
                    row[4] = 0.0;
                }
                continue;
            }
            let h = match k {
                0 | 2 => 1e-6 * q[k],
                4 => 1e-7,
                _ => 1e-6,
            };
            let mut qk = q;
            qk[k] += h;
            p.residuals(&qk, &mut rp);
            for (j, (a, b)) in rp.iter().zip(&r).enumerate() {
                jac[j][k] = (a - b) / h;
            }
        }
        let (mut jtj, mut jtr) = ([[0.0; NP]; NP], [0.0; NP]);
        for (row, e) in jac.iter().zip(&r) {
            for i in 0..NP {
                for j in 0..NP {
                    jtj[i][j] += row[i] * row[j];
                }
                jtr[i] -= row[i] * e;
            }
        }
        if !free_offset {
            jtj[4][4] = 1.0;
        }
        last = jtj;
        let mut improved = false;
        for _ in 0..12 {
            let mut a = jtj;
            for (i, row) in a.iter_mut().enumerate() {
                row[i] *= 1.0 + lambda;
            }
            let step = solve(a, jtr)?;
            let mut qn = q;
            for i in 0..NP {
                qn[i] += step[i];
            }
            if !admissible(&qn) {
                lambda *= 10.0;
                continue;
            }
            let rn = p.residuals(&qn, &mut rp);
            if rn < rss {
                let small = rss - rn <= 1e-12 * rss;
                q = qn;
                rss = rn;
                core::mem::swap(&mut r, &mut rp);
                lambda = (lambda * 0.3).max(1e-12);
                improved = true;
                if small {
                    return Some((q, jtj, rss));
                }
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            return Some((q, last, rss));
        }
    }
    Some((q, last, rss))
}

/// Fits a decay; `model`: the configured rig's (ω_on, ζ_on, ω_off, ζ_off), a second start.
/// None when the decay has too few stretches of either state or the fit fails.
pub fn fit(d: &Decay, model: Option<[f64; 4]>) -> Option<DecayFit> {
    if d.on.len() != d.accel.len() || d.accel.len() < 16 {
        return None;
    }
    let p = Prepared::new(d);
    let (stretches, medians) = p.stretches();
    if stretches.0 < 2 || stretches.1 < 2 {
        return None;
    }
    // The quarter-cycle law switches at the extremes and zero crossings: each stretch is
    // about a quarter period of its state.
    let quarter = core::f64::consts::FRAC_PI_2;
    let from_data = [
        quarter / medians[0]?,
        0.03,
        quarter / medians[1]?,
        0.03,
        0.0,
    ];
    let starts = [
        Some(from_data),
        model.map(|m| [m[0], m[1], m[2], m[3], 0.0]),
    ];
    let (q, jtj, rss) = starts
        .iter()
        .flatten()
        // The frequencies and dampings first, then the switching offset with them: freeing
        // the offset from a start far from the frequencies lets it wander into a wrong basin.
        .filter_map(|&q| refine(&p, q, false))
        .filter_map(|(q, _, _)| refine(&p, q, true))
        .min_by(|a, b| a.2.total_cmp(&b.2))?;
    let n = d.accel.len();
    let s2 = rss / (n - NP - 2) as f64;
    let mut sd = [0.0; 4];
    for (k, v) in sd.iter_mut().enumerate() {
        let mut e = [0.0; NP];
        e[k] = 1.0;
        *v = (s2 * solve(jtj, e)?[k]).max(0.0).sqrt();
    }
    Some(DecayFit {
        on: StateParams {
            omega: q[0],
            zeta: q[1],
        },
        off: StateParams {
            omega: q[2],
            zeta: q[3],
        },
        sd,
        switch_offset_s: q[4],
        rms_residual: s2.sqrt(),
        stretches,
        samples: n,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rig_model::params::Preset;
    use rig_model::sensor::Rng;

    /// Table 5.1's four configurations.
    const PRESETS: [Preset; 4] = [
        Preset::Nylon12V,
        Preset::Nylon18V,
        Preset::Titanium12V,
        Preset::Titanium18V,
    ];

    /// A free decay from the mass's velocity `v0`, switched by the quarter-cycle law (coils
    /// on while moving away from rest, 4.3) on the true state, exact between samples, with
    /// white noise on the measured acceleration.
    fn switched_decay(
        p: &rig_model::RigParams,
        rate: f64,
        v0: f64,
        noise: f64,
        s: f64,
        seed: u64,
    ) -> (Vec<bool>, Vec<f64>) {
        let dt = 1.0 / rate;
        let mk = |on: bool| {
            let (k, c) = p.k_c(on);
            let w = (k / p.mass_kg).sqrt();
            StateParams {
                omega: w,
                zeta: c / (2.0 * (k * p.mass_kg).sqrt()),
            }
        };
        let (son, soff) = (mk(true), mk(false));
        let (pon, poff) = (transition(son, dt), transition(soff, dt));
        let (mut x, mut v) = (0.0f64, v0);
        let mut rng = Rng::new(seed);
        let (mut on_v, mut acc) = (Vec::new(), Vec::new());
        for _ in 0..(s * rate) as usize {
            let on = x * v > 0.0;
            let (ph, sp) = if on { (&pon, son) } else { (&poff, soff) };
            (x, v) = (ph[0][0] * x + ph[0][1] * v, ph[1][0] * x + ph[1][1] * v);
            on_v.push(on);
            acc.push(
                -sp.omega * sp.omega * x - 2.0 * sp.zeta * sp.omega * v + noise * rng.gaussian(),
            );
        }
        (on_v, acc)
    }

    #[test]
    fn one_impulse_decay_identifies_every_preset_at_the_default_noise() {
        let tau = core::f64::consts::TAU;
        for preset in PRESETS {
            let p = preset.params();
            for seed in 1..=5 {
                // plant-sim's impulse (0.05 m/s), rigd's measured noise (0.029 m/s² rms).
                let (on, acc) = switched_decay(&p, 10_000.0, 0.05, 0.029, 1.0, seed);
                let d = Decay {
                    on: &on,
                    accel: &acc,
                    dt: 1e-4,
                };
                let f = fit(&d, None).unwrap();
                let (sigma, sigma_sd) = f.sigma();
                let (f_on, f_off) = (f.on.omega / tau, f.off.omega / tau);
                let (t_on, t_off) = (p.omega_on() / tau, p.omega_off() / tau);
                if seed <= 2 {
                    eprintln!(
                        "{preset:?}: f_on {f_on:.3} ({t_on:.3}) ±{:.3}, f_off {f_off:.3} ({t_off:.3}) ±{:.3}, ζ {:.4}/{:.4} ({:.4}/{:.4}), σ {sigma:.4} ({:.4}) ±{sigma_sd:.4}, rms {:.4}, {:?} δ {:.2e}",
                        f.sd[0] / tau,
                        f.sd[2] / tau,
                        f.on.zeta,
                        f.off.zeta,
                        p.zeta_on(),
                        p.zeta_off(),
                        p.sigma(),
                        f.rms_residual,
                        f.stretches,
                        f.switch_offset_s
                    );
                }
                assert!(
                    (f_on / t_on - 1.0).abs() < 0.02,
                    "{preset:?} seed {seed}: f_on {f_on}"
                );
                assert!(
                    (f_off / t_off - 1.0).abs() < 0.02,
                    "{preset:?} seed {seed}: f_off {f_off}"
                );
                assert!(
                    (sigma - p.sigma()).abs() < 0.03,
                    "{preset:?} seed {seed}: σ {sigma}"
                );
                assert!(
                    (f.rms_residual / 0.029 - 1.0).abs() < 0.1,
                    "the residual is the noise"
                );
            }
        }
    }

    #[test]
    fn a_decay_without_both_states_or_too_short_is_not_fitted() {
        let p = Preset::Nylon12V.params();
        let (on, acc) = switched_decay(&p, 10_000.0, 0.05, 0.029, 1.0, 1);
        let held = vec![true; on.len()];
        let fits = |on: &[bool], accel: &[f64]| {
            fit(
                &Decay {
                    on,
                    accel,
                    dt: 1e-4,
                },
                None,
            )
            .is_some()
        };
        assert!(!fits(&held, &acc));
        assert!(!fits(&on[..10], &acc[..10]));
        assert!(!fits(&on, &acc[..100]));
    }

    /// The plant engine (RL coils, exact sections) switched by the quarter-cycle law on its
    /// true state with an actuation delay `delay`; the identification is told the coil state
    /// from the commands delayed by `assumed` (the delay rigd believes).
    fn engine_decay(preset: Preset, delay: f64, assumed: f64, seed: u64) -> (Vec<bool>, Vec<f64>) {
        use rig_model::{Plant, Pulse};
        let dt = 1e-4;
        let mut plant = Plant::new(
            preset.params(),
            Pulse::Impulse { velocity_mps: 0.05 },
            0.0,
            1.0,
        );
        let mut rng = Rng::new(seed);
        let mut commands: Vec<(f64, bool)> = vec![(f64::NEG_INFINITY, true)];
        let (mut on_v, mut acc) = (Vec::new(), Vec::new());
        for n in 1..10_000 {
            let t = n as f64 * dt;
            plant.advance_to(t);
            let o = plant.observe();
            let believed = |t: f64| {
                commands
                    .iter()
                    .rev()
                    .find(|c| c.0 + assumed <= t)
                    .is_some_and(|c| c.1)
            };
            on_v.push(believed(t - 0.5 * dt));
            acc.push(o.vdd + 0.029 * rng.gaussian());
            let on = o.z * o.zd > 0.0;
            if on != commands.last().unwrap().1 {
                commands.push((t, on));
                plant.schedule().at(t + delay, if on { 1.0 } else { 0.0 });
            }
        }
        (on_v, acc)
    }

    #[test]
    fn the_engine_s_rl_coils_and_a_misjudged_actuation_delay_keep_the_fit_accurate() {
        let tau = core::f64::consts::TAU;
        for preset in PRESETS {
            let p = preset.params();
            // 1 ms delay known; 1 ms believed as 0.8 ms.
            for (delay, assumed) in [(1e-3, 1e-3), (1e-3, 0.8e-3)] {
                let (on, acc) = engine_decay(preset, delay, assumed, 3);
                let f = fit(
                    &Decay {
                        on: &on,
                        accel: &acc,
                        dt: 1e-4,
                    },
                    None,
                )
                .unwrap();
                let (f_on, f_off, sigma) = (f.on.omega / tau, f.off.omega / tau, f.sigma().0);
                eprintln!(
                    "{preset:?} delay {delay} assumed {assumed}: f_on {f_on:.3} ({:.3}), f_off {f_off:.3} ({:.3}), σ {sigma:.4} ({:.4}), ζ {:.4}/{:.4} ({:.4}/{:.4}), rms {:.4}",
                    p.omega_on() / tau,
                    p.omega_off() / tau,
                    p.sigma(),
                    f.on.zeta,
                    f.off.zeta,
                    p.zeta_on(),
                    p.zeta_off(),
                    f.rms_residual
                );
                assert!(
                    (f_on * tau / p.omega_on() - 1.0).abs() < 0.02,
                    "{preset:?} f_on"
                );
                assert!(
                    (f_off * tau / p.omega_off() - 1.0).abs() < 0.02,
                    "{preset:?} f_off"
                );
                assert!((sigma - p.sigma()).abs() < 0.03, "{preset:?} σ");
            }
        }
    }
}
