//! `plant-sim study chapter-6`: the thesis's experiment (chapter 6) on the simulated rig.
//!
//! Tables 6.1 (absolute acceleration), 6.2 (absolute and relative displacement) and 6.3 (the
//! total damping ratio) row by row: the thesis's predicted and measured values, then ours
//!
//! - for the ideal versed sine of chapter 3 (the simple model, the coils ideal, off exactly
//!   during the pulse): what the thesis's predicted column was computed from;
//! - for the thesis's shaker ([`rig_model::pulse::Shaker`]) with 0, 1 and 2 kg added, driven
//!   by the lab's WAV file (5 ms pulses, the second 0.77 of the first at 0.025 s, whatever
//!   the load) and by a drive matched to the loaded shaker (6.1), each in closed loop with
//!   the real pipeline (RL coils, noise 0.003 g), the shock stage finding the pulse by the
//!   threshold and end (`shock.detect = "threshold"`) or by the circuit's two minima
//!   (`"minima"`).
//!
//! Every cell names its source and its window. A reduction is `1 − switched / passive`,
//! the passive rig in its stiff state (coils on) under the same base motion.

use anyhow::Result;
use rig_control::config::{Config, ShockDetect};
use rig_model::{CoilParams, Plant, Preset, Pulse};
use rig_protocol::Mode;
use serde_json::Value;

use crate::scenario::Scenario;

/// The thesis's rows: τ/T of its three pulses (6.2.2) and the mass added for each.
pub const ROWS: [(f64, f64); 3] = [(0.443, 0.0), (0.532, 1.0), (0.621, 2.0)];

/// Table 6.1, the thesis's predicted and measured reductions, %.
const T61: [(f64, f64); 3] = [(61.0, 53.0), (25.0, 46.0), (17.0, 12.0)];
/// Table 6.2 (τ/T = 0.44): relative, absolute; predicted, measured, %.
const T62: [(&str, f64, f64); 2] = [("rel_disp", 23.0, 14.0), ("abs_disp", 30.0, 40.0)];
/// Table 6.3: the residual strategy's total damping ratio, theory and measured; 6.6: the
/// two strategies combined.
const T63: (f64, f64, f64) = (0.150, 0.134, 0.133);

/// One number of the study.
#[derive(Debug, Clone, PartialEq)]
pub struct Cell {
    /// `6.1`, `6.2`, `6.3`, or `6.3.3` (the recovery's jump).
    pub table: &'static str,
    /// The thesis's τ/T of the row.
    pub row_tau_hat: f64,
    /// τ/T of the excitation itself (the shaker's half period over the rig's on period).
    pub tau_hat: f64,
    /// `abs_accel`, `abs_disp`, `rel_disp` (reductions, %), `zeta`, or `recovery_jump` (%).
    pub quantity: &'static str,
    pub source: String,
    pub window: &'static str,
    pub value: f64,
}

/// The drives a row is played with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Drive {
    Lab,
    Matched,
}

impl Drive {
    fn name(self) -> &'static str {
        match self {
            Drive::Lab => "lab",
            Drive::Matched => "matched",
        }
    }
}

fn detect_name(d: ShockDetect) -> &'static str {
    match d {
        ShockDetect::Threshold => "threshold",
        ShockDetect::Minima => "minima",
    }
}

/// The scenario of one shaker row: nylon 12 V, the default noise, 2 s from a 0.2 s onset.
pub fn shaker_scenario(added_mass_kg: f64, drive: Drive) -> Scenario {
    Scenario {
        preset: "nylon-12v".into(),
        pulse: "shaker".into(),
        added_mass_kg,
        drive: drive.name().into(),
        onset_s: 0.2,
        duration_s: 2.0,
        ..Scenario::default()
    }
}

/// rigd's defaults for the nylon 12 V rig with the shock stage's detection set.
pub fn config(detect: ShockDetect) -> Config {
    let mut c = Config {
        rig: rig_control::config::RigConfig::from_preset(Preset::Nylon12V),
        ..Config::default()
    };
    c.shock.detect = detect;
    c
}

fn reduction(switched: f64, passive: f64) -> f64 {
    100.0 * (1.0 - switched / passive)
}

fn field(v: &Value, path: [&str; 2]) -> f64 {
    v[path[0]][path[1]].as_f64().unwrap_or(f64::NAN)
}

/// What one closed-loop run of a shaker row gives: the summary's maxima (the rig's true
/// motion) and the accelerometers' records.
struct Run {
    summary: Value,
    mass: Vec<f64>,
    base: Vec<f64>,
    zeta: Option<f64>,
    /// The rig's true absolute acceleration and whether the coils act (i ≥ I_on/2).
    truth: Vec<(f64, bool)>,
}

fn run(sc: &Scenario, cfg: &Config, mode: Mode) -> Result<Run> {
    let (mut mass, mut base, mut truth) = (Vec::new(), Vec::new(), Vec::new());
    let r = crate::closed_loop::run_scenario(sc, cfg.clone(), mode, &mut |p| {
        mass.push(p.mass_mps2);
        base.push(p.base_mps2);
        truth.push((p.truth.vdd, p.truth.coil_on()));
    })?;
    Ok(Run {
        summary: r.summary,
        mass,
        base,
        zeta: r.zeta,
        truth,
    })
}

/// The recovery's jump (6.3.3: "a small jump ... when the stiffness is recovered", about 6 %
/// above the previous maximum): the largest |v̈| in the half period of the stiff rig after
/// the coils act again, over the largest before, less one, %. `None` if the coils never
/// went off and back on.
fn recovery_jump(r: &Run, dt: f64, half_period_s: f64) -> Option<f64> {
    let off = r.truth.iter().position(|s| !s.1)?;
    let on = off + r.truth[off..].iter().position(|s| s.1)?;
    let end = (on + (half_period_s / dt) as usize).min(r.truth.len());
    let max = |a: &[(f64, bool)]| a.iter().map(|s| s.0.abs()).fold(0.0, f64::max);
    Some(100.0 * (max(&r.truth[on..end]) / max(&r.truth[..on]) - 1.0))
}

/// The mass's and the base's absolute displacements, integrated twice from the
/// accelerometers.
fn displacements(r: &Run, dt: f64) -> Result<(Vec<f64>, Vec<f64>)> {
    let twice = |a: &[f64]| rig_analysis::integrate::integrate_rest_to_rest(a, dt);
    Ok((twice(&r.mass)?.displacement, twice(&r.base)?.displacement))
}

/// The largest |v| and |v − ξ| over `[from, to)` s of the run, by double integration of the
/// accelerometers (6.3.3: "numerical integration of the acceleration time series"), the
/// record starting and ending at rest.
fn integrated_maxima(r: &Run, dt: f64, from: f64, to: f64) -> Result<(f64, f64)> {
    let (v, xi) = displacements(r, dt)?;
    let (i0, i1) = ((from / dt) as usize, ((to / dt) as usize).min(v.len()));
    let abs = v[i0..i1].iter().map(|x| x.abs()).fold(0.0, f64::max);
    let rel = (i0..i1).map(|i| (v[i] - xi[i]).abs()).fold(0.0, f64::max);
    Ok((abs, rel))
}

/// ζ by the log decrement of the relative displacement integrated from the accelerometers,
/// from a period of the stiff rig after `after_s` on.
fn integrated_zeta(r: &Run, dt: f64, after_s: f64) -> Result<f64> {
    let (v, xi) = displacements(r, dt)?;
    let z: Vec<f64> = v.iter().zip(&xi).map(|(a, b)| a - b).collect();
    let opts = rig_analysis::decay::DecayOptions {
        start_time: after_s,
        min_relative_amplitude: 0.05,
        ..Default::default()
    };
    Ok(rig_analysis::decay::log_decrement(&z, dt, &opts)?.zeta)
}

/// The ideal versed sine of chapter 3: the simple model with ideal coils, off from the onset
/// to the end of the pulse; (during the pulse, whole response) maxima of |v̈|, |v|, |v − ξ|
/// for the passive stiff rig and the switched one.
fn ideal_versed_sine(tau_hat: f64) -> [[[f64; 3]; 2]; 2] {
    let mut rig = Preset::Nylon12V.params();
    rig.coil = CoilParams::Ideal;
    let tau = tau_hat * rig.period_on();
    let pulse = Pulse::VersedSine {
        amplitude_m: 0.5e-3,
        tau_s: tau,
    };
    let onset = 0.05;
    let mut out = [[[0.0f64; 3]; 2]; 2];
    for (k, switched) in [false, true].into_iter().enumerate() {
        let mut plant = Plant::new(rig, pulse.clone(), onset, 1.0);
        if switched {
            plant.schedule().at(onset, 0.0);
            plant.schedule().at(onset + tau, 1.0);
        }
        let dt = 1e-5;
        for i in 1..=(2.0 / dt) as usize {
            let t = i as f64 * dt;
            plant.advance_to(t);
            let o = plant.observe();
            let inside = t > onset && t <= onset + tau;
            for (q, m) in [o.vdd.abs(), o.v.abs(), o.z.abs()].into_iter().enumerate() {
                out[k][1][q] = out[k][1][q].max(m);
                if inside {
                    out[k][0][q] = out[k][0][q].max(m);
                }
            }
        }
    }
    out
}

/// The study: every cell of the three tables.
pub fn study() -> Result<Vec<Cell>> {
    let rig = Preset::Nylon12V.params();
    let t_on = rig.period_on();
    let dt = 1.0 / Scenario::default().rate_hz;
    let mut cells = Vec::new();
    let mut push = |table, row: f64, tau_hat, quantity, source: String, window, value| {
        cells.push(Cell {
            table,
            row_tau_hat: row,
            tau_hat,
            quantity,
            source,
            window,
            value,
        })
    };
    for (i, &(row, added)) in ROWS.iter().enumerate() {
        push(
            "6.1",
            row,
            row,
            "abs_accel",
            "thesis predicted".into(),
            "during the shock",
            T61[i].0,
        );
        push(
            "6.1",
            row,
            row,
            "abs_accel",
            "thesis measured".into(),
            "during the shock",
            T61[i].1,
        );
        let ideal = ideal_versed_sine(row);
        for (w, window) in [(0, "during the pulse"), (1, "whole response")] {
            push(
                "6.1",
                row,
                row,
                "abs_accel",
                "ideal versed sine".into(),
                window,
                reduction(ideal[1][w][0], ideal[0][w][0]),
            );
            if i == 0 {
                for (q, (name, ..)) in [(2, T62[0]), (1, T62[1])] {
                    push(
                        "6.2",
                        row,
                        row,
                        name,
                        "ideal versed sine".into(),
                        window,
                        reduction(ideal[1][w][q], ideal[0][w][q]),
                    );
                }
            }
        }
        for drive in [Drive::Matched, Drive::Lab] {
            let sc = shaker_scenario(added, drive);
            let built = sc.build()?;
            let tau_hat = built.tau_s / t_on;
            let pulse_end = sc.onset_s + built.tau_s;
            let passive = run(&sc, &config(ShockDetect::Threshold), Mode::PassiveOn)?;
            for detect in [ShockDetect::Threshold, ShockDetect::Minima] {
                let cfg = config(detect);
                let sw = run(&sc, &cfg, Mode::Shock)?;
                let source = format!(
                    "shaker +{added} kg; {} drive; {} detection",
                    drive.name(),
                    detect_name(detect)
                );
                for (path, window) in [
                    (["during_pulse", "abs_accel_mps2"], "during the pulse"),
                    (["maximax", "abs_accel_mps2"], "whole response"),
                ] {
                    let r = reduction(field(&sw.summary, path), field(&passive.summary, path));
                    push("6.1", row, tau_hat, "abs_accel", source.clone(), window, r);
                }
                if let Some(j) = recovery_jump(&sw, dt, 0.5 * t_on) {
                    let w = "the half period after the coils act again; over the maximum before";
                    push("6.3.3", row, tau_hat, "recovery_jump", source.clone(), w, j);
                }
                if i == 0 {
                    let (pa, pr) = integrated_maxima(&passive, dt, sc.onset_s, pulse_end)?;
                    let (sa, sr) = integrated_maxima(&sw, dt, sc.onset_s, pulse_end)?;
                    let w = "during the pulse; integrated accelerometers";
                    push(
                        "6.2",
                        row,
                        tau_hat,
                        "rel_disp",
                        source.clone(),
                        w,
                        reduction(sr, pr),
                    );
                    push(
                        "6.2",
                        row,
                        tau_hat,
                        "abs_disp",
                        source.clone(),
                        w,
                        reduction(sa, pa),
                    );
                    // Table 6.3 and 6.6: both strategies, the decay after the pulse.
                    let comb = run(&sc, &cfg, Mode::Combined)?;
                    let after = pulse_end + t_on;
                    let zetas = [
                        (
                            "after the pulse; log decrement of the integrated displacement",
                            integrated_zeta(&comb, dt, after)?,
                        ),
                        (
                            "after the pulse; the rig's true relative displacement",
                            comb.zeta.unwrap_or(f64::NAN),
                        ),
                    ];
                    for (w, zeta) in zetas {
                        let s = format!("{source}; combined");
                        push("6.3", row, tau_hat, "zeta", s, w, zeta);
                    }
                }
            }
        }
        if i == 0 {
            for (name, pred, meas) in T62 {
                push(
                    "6.2",
                    row,
                    row,
                    name,
                    "thesis predicted".into(),
                    "during the shock",
                    pred,
                );
                push(
                    "6.2",
                    row,
                    row,
                    name,
                    "thesis measured".into(),
                    "during the shock",
                    meas,
                );
            }
            push(
                "6.3",
                row,
                row,
                "zeta",
                "thesis theory (residual law)".into(),
                "free decay",
                T63.0,
            );
            push(
                "6.3",
                row,
                row,
                "zeta",
                "thesis measured (residual law)".into(),
                "free decay",
                T63.1,
            );
            push(
                "6.3",
                row,
                row,
                "zeta",
                "thesis measured (combined 6.6)".into(),
                "after the pulse",
                T63.2,
            );
        }
    }
    Ok(cells)
}

/// The CSV of the study, header first.
pub fn csv(cells: &[Cell]) -> String {
    let mut s = String::from("table,row_tau_hat,tau_hat,quantity,source,window,value\n");
    for c in cells {
        s.push_str(&format!(
            "{},{:.3},{:.4},{},\"{}\",\"{}\",{:.4}\n",
            c.table, c.row_tau_hat, c.tau_hat, c.quantity, c.source, c.window, c.value
        ));
    }
    s
}

/// The base acceleration of the three shaker rows under both drives (figs 6.4-6.9: the two
/// drive pulses and what the table does after them).
pub fn plot(path: &std::path::Path) -> Result<()> {
    let mut panels = Vec::new();
    for drive in [Drive::Matched, Drive::Lab] {
        let mut panel = rig_plot::Panel::new(
            &format!("base acceleration, {} drive", drive.name()),
            "time from the first drive pulse (s)",
            "m/s²",
        );
        for &(_, added) in &ROWS {
            let built = shaker_scenario(added, drive).build()?;
            let points = (0..1500)
                .map(|i| {
                    let t = i as f64 * 1e-4;
                    (t, built.pulse.at(t).accel_mps2)
                })
                .collect();
            panel = panel.with(rig_plot::Series::line(
                format!("+{added} kg, τ {:.1} ms", built.tau_s * 1e3),
                points,
            ));
        }
        panels.push(panel);
    }
    rig_plot::render(path, &panels, 1, 900, 700)?;
    Ok(())
}
