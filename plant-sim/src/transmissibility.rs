//! `plant-sim sweep transmissibility`: the rig under a sustained base forcing, passive stiff,
//! passive soft and with the real controller pipeline in closed loop (as `sweep
//! closed-loop`), at each frequency of a sine dwell or at each level of a random vibration.
//! Beyond the thesis, which studies shock and free vibration: docs/forcing.md.

use std::io::Write;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use rig_control::config::Config;
use rig_model::Preset;
use rig_plot::{Panel, Series};
use rig_protocol::Mode;

use crate::scenario::Scenario;

#[derive(Debug, Args)]
pub struct TransmissibilityArgs {
    /// Lowest frequency of the sine dwells, Hz.
    #[arg(long, default_value_t = 5.0)]
    pub from: f64,
    /// Highest frequency, Hz.
    #[arg(long, default_value_t = 40.0)]
    pub to: f64,
    /// Frequencies, spaced logarithmically from --from to --to.
    #[arg(long, default_value_t = 36)]
    pub points: usize,
    /// Base acceleration amplitude of the dwells, m/s².
    #[arg(long, default_value_t = 0.6)]
    pub amplitude: f64,
    /// Random base vibration instead of sine dwells (broadband 0-200 Hz): LIST of rms
    /// levels, m/s². Columns then: rms_mps2,on_um_rms,off_um_rms,controlled_um_rms,
    /// on_accel_rms,off_accel_rms,controlled_accel_rms,switches,fault
    #[arg(long, value_name = "LIST")]
    pub random: Option<crate::sweep::List>,
    /// Rig preset of Table 5.1 (plant and controller model).
    #[arg(long, default_value = "nylon-12v")]
    pub preset: String,
    /// Residual law of the controller: disp-vel or accel-vel (default: the configuration's).
    #[arg(long)]
    pub law: Option<String>,
    /// Controller mode: combined (rigd's default) or residual.
    #[arg(long, default_value = "combined")]
    pub mode: String,
    /// rigd configuration (TOML); default: rigd's defaults.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Length of each dwell, s; the amplitudes are measured over its last second before
    /// the ramp down.
    #[arg(long, default_value_t = 4.0)]
    pub dwell: f64,
    /// Sensor noise, g rms.
    #[arg(long, default_value_t = 0.003)]
    pub noise: f64,
    /// Noise (and random vibration) seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Write the CSV to this file instead of stdout.
    #[arg(long, value_name = "FILE")]
    pub csv: Option<PathBuf>,
    /// Draw the transmissibility (.png or .svg).
    #[arg(long, value_name = "FILE")]
    pub plot: Option<PathBuf>,
}

/// The response measured over the window of one run.
#[derive(Debug, Clone, Default)]
pub struct Response {
    /// Largest |z| and |v̈| in the window.
    pub rel_amp_m: f64,
    pub accel_amp_mps2: f64,
    /// RMS of z and v̈ in the window.
    pub rel_rms_m: f64,
    pub accel_rms_mps2: f64,
    pub switches: u64,
    /// The fault the controller latched, if any.
    pub fault: Option<String>,
}

/// One run of `sc` with the controller started in `mode`, the response measured over
/// `window` (s of simulation time).
pub fn respond(sc: &Scenario, cfg: &Config, mode: Mode, window: (f64, f64)) -> Result<Response> {
    let (mut n, mut sz, mut sa, mut az, mut aa) = (0u64, 0.0, 0.0, 0.0f64, 0.0f64);
    let mut watch = |p: &crate::sim::Produced| {
        if p.t_s >= window.0 && p.t_s < window.1 {
            let (z, a) = (p.truth.z, p.truth.vdd);
            n += 1;
            sz += z * z;
            sa += a * a;
            az = az.max(z.abs());
            aa = aa.max(a.abs());
        }
    };
    let r = crate::closed_loop::run_scenario(sc, cfg.clone(), mode, &mut watch)?;
    let n = n.max(1) as f64;
    Ok(Response {
        rel_amp_m: az,
        accel_amp_mps2: aa,
        rel_rms_m: (sz / n).sqrt(),
        accel_rms_mps2: (sa / n).sqrt(),
        switches: r.switches,
        fault: r.fault.map(|(_, c, _)| c.to_string()),
    })
}

/// Passive on, passive off and controlled, for one scenario.
pub fn three(sc: &Scenario, cfg: &Config, mode: Mode, window: (f64, f64)) -> Result<[Response; 3]> {
    Ok([
        respond(sc, cfg, Mode::PassiveOn, window)?,
        respond(sc, cfg, Mode::PassiveOff, window)?,
        respond(sc, cfg, mode, window)?,
    ])
}

fn config(a: &TransmissibilityArgs, preset: Preset) -> Result<Config> {
    let mut cfg = rig_runtime::config::load_rigd(a.config.as_deref())?;
    cfg.rig = rig_control::config::RigConfig::from_preset(preset);
    if let Some(l) = &a.law {
        cfg.residual.law = match rig_model::ResidualForm::parse(l) {
            Some(f @ (rig_model::ResidualForm::DispVel | rig_model::ResidualForm::AccelVel)) => f,
            _ => bail!("--law {l:?}: use disp-vel or accel-vel"),
        };
    }
    cfg.validate()
        .map_err(|e| anyhow::anyhow!("configuration: {e}"))?;
    Ok(cfg)
}

pub fn run(a: TransmissibilityArgs) -> Result<()> {
    let preset = Preset::parse(&a.preset)?;
    let cfg = config(&a, preset)?;
    let mode = match Mode::parse(&a.mode) {
        Some(m @ (Mode::Combined | Mode::Residual)) => m,
        _ => bail!("--mode {:?}: use combined or residual", a.mode),
    };
    if a.random.is_none() {
        if !(a.from >= 0.5 && a.to > a.from && a.to <= 1000.0) {
            bail!(
                "--from {} --to {}: need 0.5 <= from < to <= 1000 Hz",
                a.from,
                a.to
            );
        }
        if !(2..=1000).contains(&a.points) {
            bail!("--points {}: in [2, 1000]", a.points);
        }
        if !(a.amplitude > 0.0 && a.amplitude <= 100.0) {
            bail!("--amplitude {}: in (0, 100] m/s²", a.amplitude);
        }
    }
    // The amplitudes are measured over the last second before the ramp down, once the
    // lightly damped soft rig has settled (6/(ζω) ≈ 2 s for nylon 12 V, coils off).
    if !(a.dwell >= 3.0 && a.dwell <= 60.0) {
        bail!("--dwell {}: in [3, 60] s", a.dwell);
    }
    let onset = 0.2;
    let ramp = 0.3;
    let base = Scenario {
        preset: a.preset.clone(),
        noise_g_rms: a.noise,
        seed: a.seed,
        onset_s: onset,
        ramp_s: ramp,
        duration_s: onset + a.dwell,
        ..Default::default()
    };
    let end = onset + a.dwell - ramp;
    let window = (end - 1.0, end);
    let (header, points): (&str, Vec<Scenario>) = match &a.random {
        Some(levels) => {
            if let Some(l) = levels.0.iter().find(|l| !(**l > 0.0 && **l <= 100.0)) {
                bail!("--random {l}: rms in (0, 100] m/s²");
            }
            (
                "rms_mps2,on_um_rms,off_um_rms,controlled_um_rms,on_accel_rms,off_accel_rms,controlled_accel_rms,switches,fault",
                levels
                    .0
                    .iter()
                    .map(|&l| Scenario {
                        pulse: "random".into(),
                        amplitude: Some(l),
                        ..base.clone()
                    })
                    .collect(),
            )
        }
        None => (
            "f_hz,on_um,off_um,controlled_um,on_accel_mps2,off_accel_mps2,controlled_accel_mps2,switches,fault",
            (0..a.points)
                .map(|i| {
                    let f = a.from * (a.to / a.from).powf(i as f64 / (a.points - 1) as f64);
                    Scenario {
                        pulse: "sine".into(),
                        freq_hz: Some(f),
                        amplitude: Some(a.amplitude),
                        ..base.clone()
                    }
                })
                .collect(),
        ),
    };
    // The random run is measured over the whole steady part (rms needs the length).
    let window = if a.random.is_some() {
        (onset + 1.0, onset + a.dwell)
    } else {
        window
    };
    let points = crate::shard::mine(points);
    let rows = crate::sweep::par_map(&points, |sc| three(sc, &cfg, mode, window));
    let rows = rows.into_iter().collect::<Result<Vec<_>>>()?;
    let random = a.random.is_some();
    let x: Vec<f64> = points
        .iter()
        .map(|sc| {
            if random {
                sc.amplitude.unwrap_or(0.0)
            } else {
                sc.freq_hz.unwrap_or(0.0)
            }
        })
        .collect();
    let mut text = crate::shard::first_line().unwrap_or_default();
    text.push_str(header);
    text.push('\n');
    for (x, r) in x.iter().zip(&rows) {
        let (d, acc): (Vec<f64>, Vec<f64>) = r
            .iter()
            .map(|r| {
                if random {
                    (r.rel_rms_m * 1e6, r.accel_rms_mps2)
                } else {
                    (r.rel_amp_m * 1e6, r.accel_amp_mps2)
                }
            })
            .unzip();
        text.push_str(&format!(
            "{x:.4},{:.2},{:.2},{:.2},{:.4},{:.4},{:.4},{},{}\n",
            d[0],
            d[1],
            d[2],
            acc[0],
            acc[1],
            acc[2],
            r[2].switches,
            r[2].fault.as_deref().unwrap_or("none")
        ));
    }
    match &a.csv {
        Some(p) => {
            std::fs::write(p, &text).with_context(|| format!("cannot write {}", p.display()))?;
            rig_runtime::say!("CSV written to {}", p.display());
        }
        None => {
            let mut out = std::io::stdout().lock();
            out.write_all(text.as_bytes())?;
            out.flush()?;
        }
    }
    if let Some(p) = &a.plot {
        plot(p, &a, preset, &x, &rows, random)?;
    }
    Ok(())
}

fn plot(
    path: &std::path::Path,
    a: &TransmissibilityArgs,
    preset: Preset,
    x: &[f64],
    rows: &[[Response; 3]],
    random: bool,
) -> Result<()> {
    let (xl, dl, al) = if random {
        (
            "base rms, m/s²",
            "rms z, µm",
            "rms absolute acceleration, m/s²",
        )
    } else {
        (
            "base frequency, Hz",
            "z amplitude, µm",
            "absolute acceleration, m/s²",
        )
    };
    let names = [
        "passive, coils on",
        "passive, coils off",
        "rigd (closed loop)",
    ];
    let title = format!(
        "{} under {}: steady response",
        preset.name(),
        if random {
            "random base vibration".to_string()
        } else {
            format!("a {} m/s² sine base acceleration", a.amplitude)
        }
    );
    let mut disp = Panel::new(&title, xl, dl);
    let mut accel = Panel::new("", xl, al);
    for (i, name) in names.iter().enumerate() {
        let pick = |f: &dyn Fn(&Response) -> f64| -> Vec<(f64, f64)> {
            x.iter().zip(rows).map(|(x, r)| (*x, f(&r[i]))).collect()
        };
        let (d, acc) = if random {
            (pick(&|r| r.rel_rms_m * 1e6), pick(&|r| r.accel_rms_mps2))
        } else {
            (pick(&|r| r.rel_amp_m * 1e6), pick(&|r| r.accel_amp_mps2))
        };
        disp = disp.with(Series::line(name.to_string(), d));
        accel = accel.with(Series::line(name.to_string(), acc));
    }
    if !random {
        let p = preset.params();
        let fx = rig_model::studies::switching_crossover_hz(&p);
        let ymax = rows
            .iter()
            .flat_map(|r| r.iter().map(|r| r.rel_amp_m * 1e6))
            .fold(0.0, f64::max);
        disp = disp.with(Series::dashed(
            format!("switching crossover {fx:.2} Hz"),
            vec![(fx, 0.0), (fx, ymax)],
        ));
        // The model's switched rig (the on-off law on the exact state, no delay).
        let model: Vec<(f64, f64)> = x
            .iter()
            .map(|&f| {
                (
                    f,
                    rig_model::studies::switched_amplitude(&p, f, a.amplitude) * 1e6,
                )
            })
            .collect();
        disp = disp.with(Series::dashed("on-off law, model".to_string(), model));
    }
    rig_plot::render(path, &[disp, accel], 1, 900, 840)?;
    rig_runtime::say!("plot written to {}", path.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rig_control::config::EstimatorKind;
    use rig_model::ResidualForm;

    /// A sine dwell of `dwell` s at `f_hz`, `amp` m/s², for `preset` with noise `noise` g.
    fn dwell(preset: &str, f_hz: f64, amp: f64, noise: f64, dwell: f64) -> (Scenario, (f64, f64)) {
        let sc = Scenario {
            preset: preset.into(),
            pulse: "sine".into(),
            freq_hz: Some(f_hz),
            amplitude: Some(amp),
            noise_g_rms: noise,
            duration_s: 0.2 + dwell,
            ..Default::default()
        };
        let end = 0.2 + dwell - sc.ramp_s;
        (sc, (end - 1.0, end))
    }

    fn cfg(preset: Preset, est: EstimatorKind, law: ResidualForm) -> Config {
        let mut c = Config {
            rig: rig_control::config::RigConfig::from_preset(preset),
            ..Default::default()
        };
        c.estimator.kind = est;
        c.residual.law = law;
        c
    }

    /// The envelope of the default controller under sine forcing: every preset, both
    /// estimators and both laws, both modes, 5-40 Hz at two amplitudes a decade apart; never
    /// a fault, never more than 10 % above the stiff rig (steady amplitude, and the
    /// maximax of the whole run with its start), and at the stiff rig's resonance at least
    /// 2× below it for the nylon presets (the titanium ones' benefit there is 0.51× and
    /// 0.19× in the model, [`rig_model::studies::switching_gain`]).
    #[test]
    fn sine_forcing_never_makes_the_rig_worse_and_helps_at_f_on() {
        let mut cases = Vec::new();
        for preset in Preset::ALL {
            let f_on = preset.params().f_on_hz();
            let mut freqs: Vec<f64> = (0..9).map(|i| 5.0 * 8f64.powf(i as f64 / 8.0)).collect();
            freqs.push(f_on);
            for est in [EstimatorKind::Observer, EstimatorKind::Integrator] {
                for law in [ResidualForm::DispVel, ResidualForm::AccelVel] {
                    for (i, &f) in freqs.iter().enumerate() {
                        // The amplitudes and modes alternate over the grid.
                        let amp = if i % 2 == 0 { 0.3 } else { 3.0 };
                        let mode = if (i / 2) % 2 == 0 {
                            Mode::Residual
                        } else {
                            Mode::Combined
                        };
                        cases.push((preset, est, law, f, amp, mode));
                    }
                }
            }
        }
        let results = crate::sweep::par_map(&cases, |&(preset, est, law, f, amp, mode)| {
            let (sc, window) = dwell(preset.name(), f, amp, 0.003, 3.0);
            let c = cfg(preset, est, law);
            let on = respond(&sc, &c, Mode::PassiveOn, window).unwrap();
            let on_all = respond(&sc, &c, Mode::PassiveOn, (0.0, 10.0)).unwrap();
            let ctl = respond(&sc, &c, mode, window).unwrap();
            let ctl_all = respond(&sc, &c, mode, (0.0, 10.0)).unwrap();
            (on, on_all, ctl, ctl_all)
        });
        let mut failures = Vec::new();
        for (&(preset, est, law, f, amp, mode), (on, on_all, ctl, ctl_all)) in
            cases.iter().zip(&results)
        {
            let steady = ctl.rel_amp_m / on.rel_amp_m;
            let maximax = ctl_all.rel_amp_m / on_all.rel_amp_m;
            let at_f_on = (f / preset.params().f_on_hz() - 1.0).abs() < 1e-9;
            let line = format!(
                "{} {est:?} {} {mode} {f:.2} Hz {amp} m/s²: steady {steady:.3}, maximax {maximax:.3}, {} switches, fault {:?}",
                preset.name(),
                law.name(),
                ctl.switches,
                ctl_all.fault
            );
            eprintln!("{line}");
            let nylon = matches!(preset, Preset::Nylon12V | Preset::Nylon18V);
            if ctl_all.fault.is_some()
                || steady > 1.1
                || maximax > 1.1
                || (at_f_on && nylon && steady > 0.5)
            {
                failures.push(line);
            }
        }
        assert!(failures.is_empty(), "{}", failures.join("\n"));
    }

    /// Random base vibration, 0.3 to 3 m/s² rms, every preset and both modes: the rig is
    /// held stiff (the law's effect on a broadband response is not known), so it responds
    /// as the stiff rig does, without a fault.
    #[test]
    fn random_vibration_holds_the_rig_stiff_without_a_fault() {
        let mut cases = Vec::new();
        for preset in Preset::ALL {
            for (rms, mode) in [(0.3, Mode::Residual), (3.0, Mode::Combined)] {
                cases.push((preset, rms, mode));
            }
        }
        let results = crate::sweep::par_map(&cases, |&(preset, rms, mode)| {
            let sc = Scenario {
                preset: preset.name().into(),
                pulse: "random".into(),
                amplitude: Some(rms),
                duration_s: 4.0,
                ..Default::default()
            };
            let c = cfg(preset, EstimatorKind::Observer, ResidualForm::DispVel);
            let w = (1.0, 4.0);
            let on = respond(&sc, &c, Mode::PassiveOn, w).unwrap();
            let ctl = respond(&sc, &c, mode, w).unwrap();
            (on, ctl)
        });
        for (&(preset, rms, mode), (on, ctl)) in cases.iter().zip(&results) {
            let r = ctl.rel_rms_m / on.rel_rms_m;
            eprintln!(
                "{} {rms} m/s² rms {mode}: rms ratio {r:.3}, {} switches, fault {:?}",
                preset.name(),
                ctl.switches,
                ctl.fault
            );
            assert_eq!(ctl.fault, None);
            assert!(r < 1.05, "{} {rms}: {r}", preset.name());
        }
    }

    /// Instability still latches under a forcing in the band where the law acts (1.25 f_on),
    /// as fast as without one: the inverted law (E4), and a delay of 1.5× the App. D limit
    /// with the compensation off, each after a tap on the mass, with and without the
    /// forcing. "As fast": within 5 of the rig's periods of the residual stage's start.
    #[test]
    fn instability_under_forcing_still_latches_within_five_cycles() {
        let preset = Preset::Nylon12V;
        let rig = preset.params();
        let f = 1.25 * rig.f_on_hz();
        let limit = rig_control::delay_limit_s(&cfg(
            preset,
            EstimatorKind::Observer,
            ResidualForm::DispVel,
        ));
        let mut cases = Vec::new();
        for forced in [false, true] {
            for inverted in [false, true] {
                cases.push((forced, inverted));
            }
        }
        let results = crate::sweep::par_map(&cases, |&(forced, inverted)| {
            let mut c = cfg(preset, EstimatorKind::Observer, ResidualForm::DispVel);
            let mut sc = Scenario {
                duration_s: 3.0,
                ..Default::default()
            };
            if inverted {
                c.residual.law = ResidualForm::Inverted;
            } else {
                c.delay.compensation = rig_control::config::Compensation::None;
                c.delay.use_measured = false;
                sc.actuation_delay_s = (1.5 * limit * 1e4).round() / 1e4;
            }
            if forced {
                // The forcing alone stays under the start amplitude: the tap starts the law.
                sc.pulse = "sine".into();
                sc.freq_hz = Some(f);
                sc.amplitude = Some(0.6);
            } else {
                sc.pulse = "impulse".into();
            }
            crate::closed_loop::run_scenario(&sc, c, Mode::Residual, &mut |_| {}).unwrap()
        });
        for (&(forced, inverted), r) in cases.iter().zip(&results) {
            let (t, code, text) = r
                .fault
                .clone()
                .unwrap_or_else(|| panic!("forced {forced} inverted {inverted}: no fault"));
            let start = r.residual_at_s.expect("the law started");
            let cycles = (t - start) / rig.period_on();
            eprintln!(
                "forced {forced} inverted {inverted}: {code} {cycles:.2} periods after the law started: {text}"
            );
            assert!(cycles <= 5.0, "{cycles}");
            assert!(
                matches!(
                    code,
                    rig_protocol::FaultCode::EnergyGrowth | rig_protocol::FaultCode::SwitchRate
                ),
                "{code}"
            );
        }
    }

    /// A 5-40 Hz log sweep over 16 s (1.6 s an octave), every preset, both modes: in every
    /// sixth of an octave of the sweep's instantaneous frequency the controlled response
    /// stays within 10 % of the stiff rig's (the response lags the frequency alike in both),
    /// and no fault.
    #[test]
    fn a_sweep_is_never_worse_than_the_stiff_rig_in_any_band() {
        let (f1, f2, span): (f64, f64, f64) = (5.0, 40.0, 16.0);
        let bands = (6.0 * (f2 / f1).log2()).ceil() as usize;
        let mut cases = Vec::new();
        for preset in Preset::ALL {
            for mode in [Mode::PassiveOn, Mode::Residual, Mode::Combined] {
                cases.push((preset, mode));
            }
        }
        let envelopes = crate::sweep::par_map(&cases, |&(preset, mode)| {
            let sc = Scenario {
                preset: preset.name().into(),
                pulse: "sweep".into(),
                from_hz: Some(f1),
                to_hz: Some(f2),
                amplitude: Some(0.6),
                duration_s: 0.2 + span,
                ..Default::default()
            };
            let mut env = vec![0.0f64; bands];
            let c = cfg(preset, EstimatorKind::Observer, ResidualForm::DispVel);
            let r = crate::closed_loop::run_scenario(&sc, c, mode, &mut |p| {
                let f = rig_model::pulse::sweep_freq(f1, f2, span, p.t_s - 0.2);
                let b = ((6.0 * (f / f1).log2()) as usize).min(bands - 1);
                env[b] = env[b].max(p.truth.z.abs());
            })
            .unwrap();
            (env, r.fault)
        });
        for (k, preset) in Preset::ALL.into_iter().enumerate() {
            let on = &envelopes[3 * k].0;
            for m in 1..3 {
                let (env, fault) = &envelopes[3 * k + m];
                assert_eq!(*fault, None, "{} {:?}", preset.name(), cases[3 * k + m].1);
                let worst = (0..bands)
                    .map(|b| (env[b] / on[b], b))
                    .fold((0.0, 0), |a, x| if x.0 > a.0 { x } else { a });
                eprintln!(
                    "{} {}: worst band {:.1} Hz at {:.3} of the stiff rig",
                    preset.name(),
                    cases[3 * k + m].1,
                    f1 * 2f64.powf(worst.1 as f64 / 6.0),
                    worst.0
                );
                assert!(worst.0 <= 1.1, "{}", preset.name());
            }
        }
    }
}
