//! The pipeline in closed loop with the exact plant model, in-process and in sample time:
//! the thesis's results checked on the controller's own code before any IPC is involved.

use rig_analysis::{DecayOptions, DecayPeaks, log_decrement};
use rig_control::config::{Compensation, Config};
use rig_control::{Operator, Outcome, Pipeline, SampleIn};
use rig_model::ResidualForm;
use rig_model::sensor::{Accelerometer, SensorParams};
use rig_model::studies::{self, Damping, Model};
use rig_model::{Plant, Preset, Pulse};
use rig_protocol::{EventKind, FaultCode, Mode, Stage, sample_flags};

const RATE: f64 = 10_000.0;

struct Run {
    z: Vec<f64>,
    z_est: Vec<f64>,
    max_abs_accel: f64,
    max_abs_disp: f64,
    stages: Vec<Stage>,
    faults: Vec<(u64, FaultCode, String)>,
    switches: u64,
    coil: Vec<bool>,
    onset: f64,
}

struct Scenario {
    pulse: Pulse,
    onset: f64,
    duration: f64,
    zeta: Option<f64>,
    plant_delay: f64,
    noise: bool,
    nan_at: Option<(f64, f64)>,
    repeat: Option<f64>,
}

impl Default for Scenario {
    fn default() -> Self {
        Self {
            pulse: Pulse::Impulse { velocity_mps: 0.05 },
            onset: 0.1,
            duration: 1.5,
            zeta: None,
            plant_delay: 0.0,
            noise: true,
            nan_at: None,
            repeat: None,
        }
    }
}

fn run(cfg: Config, sc: Scenario, control: Option<Mode>) -> Run {
    let mut rig = Preset::Nylon12V.params();
    if let Some(z) = sc.zeta {
        rig.c_on_nspm = rig_model::params::damping_constant(z, rig.k_on_npm, rig.mass_kg);
        rig.c_off_nspm = rig_model::params::damping_constant(z, rig.k_off_npm, rig.mass_kg);
    }
    let mut plant = Plant::new(rig, sc.pulse.clone(), sc.onset, 1.0);
    if let Some(p) = sc.repeat {
        plant.set_repeat(p).unwrap();
    }
    let (mut ms, mut bs) = (SensorParams::mass_default(), SensorParams::base_default());
    if !sc.noise {
        ms = ms.noiseless();
        bs = bs.noiseless();
    }
    let mut mass = Accelerometer::new(ms, 11);
    let mut base = Accelerometer::new(bs, 12);
    let mut pipe = Pipeline::new(cfg);
    let mut out = Outcome::default();
    if let Some(mode) = control {
        pipe.operator(Operator::SetMode(mode), &mut out).unwrap();
        if !matches!(mode, Mode::PassiveOn | Mode::PassiveOff) {
            pipe.operator(Operator::Arm, &mut out).unwrap();
        }
    }
    let n = (sc.duration * RATE) as u64;
    let mut r = Run {
        z: Vec::new(),
        z_est: Vec::new(),
        max_abs_accel: 0.0,
        max_abs_disp: 0.0,
        stages: Vec::new(),
        faults: Vec::new(),
        switches: 0,
        coil: Vec::new(),
        onset: sc.onset,
    };
    for i in 0..n {
        let t = i as f64 / RATE;
        plant.advance_to(t);
        let o = plant.observe();
        let mut m = mass.measure(o.vdd).accel_mps2;
        if let Some((a, b)) = sc.nan_at
            && t >= a
            && t < b
        {
            m = f64::NAN;
        }
        let s = SampleIn::simulated(
            i,
            (t * 1e9).round() as u64,
            base.measure(o.base.accel_mps2).accel_mps2,
            m,
            o.coil_on(),
        );
        pipe.process(&s, &mut out);
        for e in out.events() {
            if e.kind == EventKind::Fault {
                r.faults.push((i, e.code, e.text().to_owned()));
            }
        }
        plant.schedule().at(t + sc.plant_delay, out.command.level());
        r.z.push(o.z);
        r.z_est.push(out.report.estimate.z);
        r.max_abs_accel = r.max_abs_accel.max(o.vdd.abs());
        r.max_abs_disp = r.max_abs_disp.max(o.v.abs());
        let st = out.report.stage;
        if r.stages.last() != Some(&st) {
            r.stages.push(st);
        }
        r.coil.push(out.command.level() > 0.5);
        r.switches = out.report.counters.switches;
    }
    r
}

fn zeta_from_truth(r: &Run, from_s: f64) -> f64 {
    let start = ((from_s) * RATE) as usize;
    let d = log_decrement(
        &r.z[start..],
        1.0 / RATE,
        &DecayOptions {
            peaks: DecayPeaks::Positive,
            min_relative_amplitude: 0.05,
            ..Default::default()
        },
    )
    .expect("decay");
    d.zeta
}

fn residual_config(form: ResidualForm) -> Config {
    let mut c = Config::default();
    c.residual.law = form;
    c
}

#[test]
fn residual_law_gives_the_table_6_3_damping_for_both_forms() {
    for form in [ResidualForm::DispVel, ResidualForm::AccelVel] {
        let r = run(
            residual_config(form),
            Scenario::default(),
            Some(Mode::Residual),
        );
        let zeta = zeta_from_truth(&r, r.onset);
        eprintln!(
            "{form:?}: total damping {zeta:.4}, {} switches, stages {:?}, faults {:?}",
            r.switches, r.stages, r.faults
        );
        assert!((0.13..=0.16).contains(&zeta), "{form:?}: ζ_t = {zeta}");
        assert!(r.faults.is_empty(), "{:?}", r.faults);
        assert!(r.stages.contains(&Stage::Settled), "{:?}", r.stages);
        // The observer's displacement error stays within a few µm of a ~0.4 mm motion once it
        // has caught up with the impulse (a velocity jump of the mass that no accelerometer
        // sample announces: it takes the filter ~10 ms to converge).
        let settle = (r.onset * RATE) as usize + 200;
        let worst =
            r.z.iter()
                .zip(&r.z_est)
                .skip(settle)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
        let at =
            r.z.iter()
                .zip(&r.z_est)
                .enumerate()
                .skip(settle)
                .max_by(|a, b| (a.1.0 - a.1.1).abs().total_cmp(&(b.1.0 - b.1.1).abs()))
                .map(|(i, (a, b))| (i as f64 / RATE, *a, *b));
        eprintln!(
            "{form:?}: worst estimator error {:.2} µm at {at:?}",
            worst * 1e6
        );
        assert!(worst < 10e-6, "estimator error {worst}");
    }
}

#[test]
fn a_controller_started_on_a_ringing_mass_waits_for_rest_and_then_damps() {
    // rigd restarted in the middle of a ring-down: zeroing on the moving mass would take
    // the vibration for offset and noise, raise the start amplitude above it, and never
    // switch (ζ 0.045 instead of 0.14). The tap at 0 rings on passively; the next one comes
    // at 1.5 s.
    let tap = Pulse::Hammer {
        velocity_mps: 0.05,
        width_s: 0.001,
    };
    let r = run(
        Config::default(),
        Scenario {
            pulse: tap,
            onset: 0.0,
            duration: 3.0,
            repeat: Some(1.5),
            ..Default::default()
        },
        Some(Mode::Residual),
    );
    let zeta = zeta_from_truth(&r, 1.5);
    eprintln!(
        "second tap: ζ_t = {zeta:.4}, {} switches, faults {:?}",
        r.switches, r.faults
    );
    assert!((0.13..=0.16).contains(&zeta), "ζ_t = {zeta}");
    assert!(r.faults.is_empty(), "{:?}", r.faults);
}

#[test]
fn passive_rig_decays_with_its_own_damping() {
    let r = run(
        Config::default(),
        Scenario::default(),
        Some(Mode::PassiveOn),
    );
    let zeta = zeta_from_truth(&r, r.onset);
    assert!((zeta - 0.045).abs() < 0.002, "{zeta}");
    assert_eq!(r.switches, 0);
}

fn shock_ratio(tau_hat: f64) -> (f64, f64) {
    let rig = Preset::Nylon12V.params();
    let pulse = Pulse::VersedSine {
        amplitude_m: 0.5e-3,
        tau_s: tau_hat * rig.period_on(),
    };
    let sc = || Scenario {
        pulse: pulse.clone(),
        duration: 0.8,
        ..Default::default()
    };
    let passive = run(Config::default(), sc(), Some(Mode::PassiveOn));
    let switched = run(Config::default(), sc(), Some(Mode::Shock));
    let measured = 1.0 - switched.max_abs_accel / passive.max_abs_accel;
    let ideal = studies::shock_point(
        Model::Simple,
        0.0,
        tau_hat,
        0.0,
        0.0,
        0.0,
        Damping::Preset(Preset::Nylon12V),
    );
    (measured, 1.0 - ideal.abs_accel_ratio)
}

#[test]
fn shock_stage_reaches_90_percent_of_the_ideal_reduction() {
    for tau_hat in [0.25, 0.44] {
        let (measured, ideal) = shock_ratio(tau_hat);
        eprintln!("τ/T = {tau_hat}: reduction {measured:.4}, ideal {ideal:.4}");
        assert!(
            measured >= 0.9 * ideal,
            "τ/T {tau_hat}: {measured} vs ideal {ideal}"
        );
    }
}

#[test]
fn combined_strategy_reduces_the_shock_and_damps_the_residual() {
    let rig = Preset::Nylon12V.params();
    let pulse = Pulse::VersedSine {
        amplitude_m: 0.5e-3,
        tau_s: 0.44 * rig.period_on(),
    };
    let sc = || Scenario {
        pulse: pulse.clone(),
        duration: 1.5,
        ..Default::default()
    };
    let passive = run(Config::default(), sc(), Some(Mode::PassiveOn));
    let r = run(Config::default(), sc(), Some(Mode::Combined));
    let reduction = 1.0 - r.max_abs_accel / passive.max_abs_accel;
    let tau = 0.44 * rig.period_on();
    let zeta = zeta_from_truth(&r, r.onset + tau + 0.25 * rig.period_on());
    eprintln!(
        "combined: reduction {reduction:.3}, residual ζ {zeta:.4}, stages {:?}",
        r.stages
    );
    assert!(zeta >= 0.13, "{zeta}");
    let (_, ideal) = shock_ratio(0.44);
    assert!(reduction >= 0.9 * ideal, "{reduction} vs {ideal}");
    assert!(r.stages.contains(&Stage::Shock) && r.stages.contains(&Stage::Residual));
}

fn delay_config(delay: f64, comp: Compensation) -> Config {
    let mut c = Config::default();
    c.rig.zeta_on = 0.005;
    c.rig.zeta_off = 0.005;
    c.delay.actuation_delay_s = delay;
    c.delay.compensation = comp;
    c
}

#[test]
fn delay_past_the_limit_latches_a_fault_and_prediction_restores_stability() {
    let cfg = delay_config(0.0, Compensation::None);
    let limit = Pipeline::new(cfg.clone()).delay_limit_s();
    let delay = 1.6 * limit;
    let t_m = cfg.rig.mean_period();
    eprintln!(
        "stability limit {:.2} ms, delay {:.2} ms",
        limit * 1e3,
        delay * 1e3
    );
    let sc = |d| Scenario {
        zeta: Some(0.005),
        plant_delay: d,
        duration: 2.0,
        ..Default::default()
    };
    // No delay: the reference ζ_eq.
    let r0 = run(
        delay_config(0.0, Compensation::None),
        sc(0.0),
        Some(Mode::Residual),
    );
    let zeta0 = zeta_from_truth(&r0, r0.onset);
    // Delay, no compensation: unstable, caught within 5 cycles.
    let r1 = run(
        delay_config(delay, Compensation::None),
        sc(delay),
        Some(Mode::Residual),
    );
    let (at, code, text) = r1.faults.first().cloned().expect("a fault");
    let cycles = (at as f64 / RATE - r1.onset) / t_m;
    eprintln!("fault {code:?} after {cycles:.2} cycles: {text}");
    assert_eq!(code, FaultCode::EnergyGrowth);
    assert!(cycles <= 5.0, "{cycles}");
    assert!(!*r1.coil.last().unwrap(), "safe state (off) commanded");
    // Prediction one delay ahead: stable, with at least 80 % of the no-delay damping.
    let r2 = run(
        delay_config(delay, Compensation::Predictive),
        sc(delay),
        Some(Mode::Residual),
    );
    assert!(r2.faults.is_empty(), "{:?}", r2.faults);
    let zeta2 = zeta_from_truth(&r2, r2.onset);
    eprintln!("ζ_eq no delay {zeta0:.4}, predictive {zeta2:.4}");
    assert!(zeta2 >= 0.8 * zeta0, "{zeta2} vs {zeta0}");
}

#[test]
fn the_actuation_delay_is_measured_from_the_coil_read_back_and_used() {
    // Combined strategy: the shock stage's switches measure the delay before the residual
    // law needs it. Configured delay 0; the plant's is 12 ms, past the 7.4 ms limit.
    let rig = Preset::Nylon12V.params();
    let pulse = Pulse::VersedSine {
        amplitude_m: 0.5e-3,
        tau_s: 0.44 * rig.period_on(),
    };
    let sc = |delay| Scenario {
        pulse: pulse.clone(),
        zeta: Some(0.005),
        plant_delay: delay,
        duration: 2.0,
        ..Default::default()
    };
    let mut cfg = delay_config(0.0, Compensation::Predictive);
    cfg.delay.use_measured = true;
    let r = run(cfg, sc(0.012), Some(Mode::Combined));
    assert!(r.faults.is_empty(), "{:?}", r.faults);
    let r0 = run(
        delay_config(0.0, Compensation::None),
        sc(0.0),
        Some(Mode::Combined),
    );
    let from = r.onset + 0.44 * rig.period_on() + 0.25 * rig.period_on();
    let (zeta, zeta0) = (
        zeta_from_truth(&r, from + 0.012),
        zeta_from_truth(&r0, from),
    );
    eprintln!("measured-delay prediction: residual ζ_eq {zeta:.4} vs no delay {zeta0:.4}");
    assert!(zeta >= 0.8 * zeta0, "{zeta} vs {zeta0}");
    // Without the measurement the same plant goes unstable.
    let mut blind = delay_config(0.0, Compensation::Predictive);
    blind.delay.use_measured = false;
    let r1 = run(blind, sc(0.012), Some(Mode::Combined));
    assert!(
        !r1.faults.is_empty(),
        "expected a fault without the measured delay"
    );
}

#[test]
fn inverted_law_is_caught() {
    let cfg = residual_config(ResidualForm::Inverted);
    let r = run(cfg, Scenario::default(), Some(Mode::Residual));
    let (_, code, _) = r.faults.first().cloned().expect("a fault");
    assert_eq!(code, FaultCode::EnergyGrowth);
}

#[test]
fn nan_samples_never_reach_the_law_and_a_run_of_them_faults() {
    // A short NaN burst: held, no fault.
    let r = run(
        Config::default(),
        Scenario {
            nan_at: Some((0.2, 0.2005)),
            ..Default::default()
        },
        Some(Mode::Residual),
    );
    assert!(r.faults.is_empty(), "{:?}", r.faults);
    // A long one: fault, safe state.
    let r = run(
        Config::default(),
        Scenario {
            nan_at: Some((0.2, 0.5)),
            ..Default::default()
        },
        Some(Mode::Residual),
    );
    assert_eq!(
        r.faults.first().map(|f| f.1),
        Some(FaultCode::InvalidSamples)
    );
}

#[test]
fn a_source_that_starts_again_is_a_new_session_and_duplicates_are_still_answered() {
    let mut pipe = Pipeline::new(Config::default());
    let mut out = Outcome::default();
    let sample = |seq: u64, t_ns: u64| SampleIn {
        seq,
        t_ns,
        base_accel_mps2: 0.01,
        mass_accel_mps2: -0.02,
        flags: sample_flags::COIL_ON,
    };
    let texts =
        |o: &Outcome| -> Vec<String> { o.events().iter().map(|e| e.text().to_owned()).collect() };
    let mut zeroed = 0;
    for i in 0..2000u64 {
        pipe.process(&sample(i, i * 100_000), &mut out);
        zeroed += texts(&out)
            .iter()
            .filter(|t| t.contains("offsets measured"))
            .count();
    }
    assert_eq!(zeroed, 1);
    // A lock-step resend of a recent sample: answered, nothing else.
    pipe.process(&sample(1990, 1990 * 100_000), &mut out);
    assert!(out.duplicate && out.events().is_empty());
    assert_eq!(out.command.answers_seq, 1990);
    // The source starts again from 0: a new session, conditioning again.
    pipe.process(&sample(0, 0), &mut out);
    assert!(!out.duplicate);
    assert!(
        texts(&out)
            .iter()
            .any(|t| t.starts_with("source restarted")),
        "{:?}",
        texts(&out)
    );
    for i in 1..1000u64 {
        pipe.process(&sample(i, i * 100_000), &mut out);
        assert!(
            !out.duplicate,
            "seq {i} of the new session taken for a duplicate"
        );
        zeroed += texts(&out)
            .iter()
            .filter(|t| t.contains("offsets measured"))
            .count();
    }
    assert_eq!(zeroed, 2, "auto-zero again in the new session");
    assert_eq!(pipe.status().last_seq, 999);
}

/// Found by the fuzz target control_request: with samples stopped (the coils commanded to
/// the safe state), an operator's mode change, disarm or fault reset set the coil state of
/// the new stage, so status reported coils on that were off (and the fuzzer's invariant,
/// the safe state until samples come again, failed). The stage changes; the coils wait.
#[test]
fn operator_commands_while_samples_are_stopped_keep_the_coils_safe_until_they_resume() {
    let sample = |seq: u64, mass: f64| SampleIn {
        seq,
        t_ns: seq * 100_000,
        base_accel_mps2: 0.0,
        mass_accel_mps2: mass,
        flags: sample_flags::COIL_ON,
    };
    let mut cfg = Config::default();
    cfg.control.start_armed = true;
    let safe = cfg.safety.safe_coil;
    assert_ne!(safe, cfg.safety.idle_coil, "the test needs safe != idle");
    let mut pipe = Pipeline::new(cfg);
    let mut out = Outcome::default();
    let mut seq = 0;
    let mut feed = |pipe: &mut Pipeline, out: &mut Outcome, n: u64, mass: f64| {
        for _ in 0..n {
            seq += 1;
            pipe.process(&sample(seq, mass), out);
        }
    };
    feed(&mut pipe, &mut out, 100, 0.0);
    let ops = [
        Operator::SetMode(Mode::PassiveOn),
        Operator::SetMode(Mode::Combined),
        Operator::Disarm,
        Operator::Arm,
        Operator::SetMode(Mode::Residual),
    ];
    for op in ops {
        assert!(pipe.samples_stopped(&mut out), "{op:?}: a stop");
        assert_eq!(out.command.state, safe);
        pipe.operator(op, &mut out)
            .unwrap_or_else(|r| panic!("{op:?} refused: {r}"));
        assert_eq!(pipe.coil(), safe, "{op:?} while stopped moved the coils");
        assert!(!pipe.status().samples_flowing);
        // Samples again: the coils as the new stage holds them.
        feed(&mut pipe, &mut out, 10, 0.0);
        let expect = match op {
            Operator::SetMode(Mode::PassiveOn) => rig_protocol::CoilState::On,
            _ => pipe.config().safety.idle_coil,
        };
        assert_eq!(pipe.coil(), expect, "{op:?} after samples resumed");
    }
    // A latched fault (a run of invalid samples), samples stop, the operator resets.
    feed(&mut pipe, &mut out, 50, f64::NAN);
    assert_eq!(pipe.status().stage, Stage::Fault);
    assert!(pipe.samples_stopped(&mut out));
    pipe.operator(Operator::ResetFault, &mut out)
        .expect("reset");
    assert_eq!(pipe.coil(), safe, "reset while stopped moved the coils");
    feed(&mut pipe, &mut out, 10, 0.0);
    assert_eq!(pipe.coil(), pipe.config().safety.idle_coil);
}

/// Online identification: the pipeline's feed through the collector, the fit back
/// into the pipeline, as rigd's identification thread does; plant, sensors and noise as
/// above. Returns the status's identification and the mismatch events' texts.
fn identify_online(
    configured: Preset,
    plant_preset: Preset,
) -> (rig_control::Identified, Vec<String>) {
    use rig_control::config::RigConfig;
    use rig_control::identify::Collector;
    let cfg = Config {
        rig: RigConfig::from_preset(configured),
        ..Default::default()
    };
    // A hammer tap on the mass (plant-sim's `--pulse impulse`): its force is not part of a
    // free decay, and the stretches it acts in must not be fitted as one.
    let tap = Pulse::Hammer {
        velocity_mps: 0.05,
        width_s: 1e-3,
    };
    let mut plant = Plant::new(plant_preset.params(), tap, 0.1, 1.0);
    let mut mass = Accelerometer::new(SensorParams::mass_default(), 11);
    let mut base = Accelerometer::new(SensorParams::base_default(), 12);
    let mut pipe = Pipeline::new(cfg);
    let (mut out, mut between) = (Outcome::default(), Outcome::default());
    pipe.operator(Operator::Arm, &mut out).unwrap();
    let mut collector = Collector::default();
    let mut mismatches = Vec::new();
    for i in 0..(2.0 * RATE) as u64 {
        let t = i as f64 / RATE;
        plant.advance_to(t);
        let o = plant.observe();
        let s = SampleIn::simulated(
            i,
            (t * 1e9).round() as u64,
            base.measure(o.base.accel_mps2).accel_mps2,
            mass.measure(o.vdd).accel_mps2,
            o.coil_on(),
        );
        pipe.process(&s, &mut out);
        plant.schedule().at(t, out.command.level());
        if let Some(fit) = collector.push(out.ident, Some(pipe.model())) {
            pipe.identified(fit.as_ref(), &mut between);
            for e in between.events() {
                if e.kind == EventKind::ModelMismatch {
                    mismatches.push(e.text().to_owned());
                }
            }
        }
    }
    (pipe.status().identified, mismatches)
}

#[test]
fn one_impulse_s_residual_decay_identifies_every_preset_online() {
    for preset in [
        Preset::Nylon12V,
        Preset::Nylon18V,
        Preset::Titanium12V,
        Preset::Titanium18V,
    ] {
        let (id, mismatches) = identify_online(preset, preset);
        let p = preset.params();
        let tau = std::f64::consts::TAU;
        let (f_on, f_off) = (p.omega_on() / tau, p.omega_off() / tau);
        eprintln!(
            "{preset:?}: f_on {:.3} ({f_on:.3}) ±{:.3}, f_off {:.3} ({f_off:.3}) ±{:.3}, σ {:.4} ({:.4}), ζ {:.4}/{:.4} ({:.4}/{:.4}), offset {:.2} ms, {} decay(s), {} samples",
            id.f_on_hz,
            id.f_on_sd_hz,
            id.f_off_hz,
            id.f_off_sd_hz,
            id.sigma,
            p.sigma(),
            id.zeta_on,
            id.zeta_off,
            p.zeta_on(),
            p.zeta_off(),
            id.switch_offset_s * 1e3,
            id.decays,
            id.samples
        );
        assert!(id.decays >= 1, "{preset:?}: no decay identified");
        assert!((id.f_on_hz / f_on - 1.0).abs() < 0.02, "{preset:?} f_on");
        assert!((id.f_off_hz / f_off - 1.0).abs() < 0.02, "{preset:?} f_off");
        assert!((id.sigma - p.sigma()).abs() < 0.03, "{preset:?} σ");
        assert!(mismatches.is_empty(), "{preset:?}: {mismatches:?}");
    }
}

#[test]
fn a_rig_that_is_not_the_configured_one_raises_a_model_mismatch_with_the_settings_to_use() {
    // Configured nylon 12 V, the rig titanium 12 V (f_on +21 %, f_off +38 %).
    let (id, mismatches) = identify_online(Preset::Nylon12V, Preset::Titanium12V);
    assert_ne!(
        id.flags & rig_protocol::ident_flags::MODEL_MISMATCH,
        0,
        "{id:?}"
    );
    assert_eq!(
        mismatches.len(),
        1,
        "raised once, not per decay: {mismatches:?}"
    );
    let t = Preset::Titanium12V.params();
    let k_on = format!("k_on_npm = {:.0}", t.k_on_npm);
    eprintln!("{}", mismatches[0]);
    assert!(
        mismatches[0].contains("[rig] k_on_npm = "),
        "{}",
        mismatches[0]
    );
    // The suggested k_on within 2 % of the true one (the frequency's error, doubled).
    let suggested: f64 = mismatches[0]
        .split("k_on_npm = ")
        .nth(1)
        .and_then(|s| s.split(',').next())
        .and_then(|s| s.trim().parse().ok())
        .unwrap();
    assert!(
        (suggested / t.k_on_npm - 1.0).abs() < 0.04,
        "{suggested} vs {k_on}"
    );
}
