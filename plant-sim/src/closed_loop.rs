//! The real controller pipeline (rig-control) against the simulated rig, in one process and
//! in sample time: the same scenario, sensors, actuation delay and summary as
//! `plant-sim run --lockstep` with rigd, without the transport. Used by
//! `plant-sim sweep closed-loop` (the robustness envelope) and by the tests.

use rig_control::config::Config;
use rig_control::{Operator, Outcome, Pipeline, SampleIn};
use rig_protocol::{EventKind, FaultCode, Mode, Stage};
use serde_json::{Value, json};

use crate::scenario::Built;
use crate::sim::SimCore;

/// How the controller is started.
#[derive(Debug, Clone, Copy)]
pub struct Start {
    /// Mode set before arming (`None`: the configuration's).
    pub mode: Option<Mode>,
    /// Arm before the first sample (as `rigd --arm`).
    pub arm: bool,
}

impl Default for Start {
    fn default() -> Self {
        Self {
            mode: None,
            arm: true,
        }
    }
}

/// What one closed-loop run gave.
#[derive(Debug, Clone)]
pub struct LoopResult {
    /// The simulator's summary (same JSON as `plant-sim run --json`).
    pub summary: Value,
    /// Residual total damping ratio from the true relative displacement (None: no decay).
    pub zeta: Option<f64>,
    pub switches: u64,
    pub end_stage: Stage,
    /// First fault latched: (sample time s, code, text).
    pub fault: Option<(f64, FaultCode, String)>,
    /// Stages in the order they were entered.
    pub stages: Vec<Stage>,
    /// When the residual stage was first entered, s of sample time.
    pub residual_at_s: Option<f64>,
    /// Every event but the switches: (sample time s, kind, text).
    pub events: Vec<(f64, EventKind, String)>,
    /// The sensor alarms (clipped, frozen, dead, noisy channels and their return): (sample
    /// time s, text).
    pub sensor_alarms: Vec<(f64, String)>,
    /// Actuation delay the controller measured from the read-back, s.
    pub measured_delay_s: f64,
    /// Coil level at the plant at the end.
    pub final_coil_on: bool,
}

/// Runs `built` (rate, duration, onset, plant delay and seed given) against a pipeline with
/// `cfg`, in lock-step: the command answering sample n reaches the plant at its sample time
/// plus the plant's actuation delay, exactly as with `plant-sim run --lockstep`.
#[allow(clippy::too_many_arguments)]
pub fn run(
    built: &Built,
    rate_hz: f64,
    duration_s: f64,
    onset_s: f64,
    plant_delay_s: f64,
    seed: u64,
    cfg: Config,
    start: Start,
) -> LoopResult {
    let mut none = |_: &crate::sim::Produced| {};
    run_watched(
        built,
        (rate_hz, duration_s, onset_s, plant_delay_s, seed),
        cfg,
        start,
        &mut none,
    )
}

/// [`run`] with every sample shown to `watch` (the plant's true state with it): the
/// studies measure the response from it. `run`: rate Hz, duration s, onset s, plant
/// delay s and seed.
pub fn run_watched(
    built: &Built,
    run: (f64, f64, f64, f64, u64),
    cfg: Config,
    start: Start,
    watch: &mut dyn FnMut(&crate::sim::Produced),
) -> LoopResult {
    run_faulted(built, run, &[], cfg, start, watch)
}

/// [`run_watched`] with `faults` injected. In sample time: the sensor faults and `drop`
/// act as with `plant-sim run`; `stall` and `crash`, which are about wall time and
/// processes, do nothing here.
pub fn run_faulted(
    built: &Built,
    run: (f64, f64, f64, f64, u64),
    faults: &[crate::scenario::Fault],
    cfg: Config,
    start: Start,
    watch: &mut dyn FnMut(&crate::sim::Produced),
) -> LoopResult {
    let (rate_hz, duration_s, onset_s, plant_delay_s, seed) = run;
    let mut core = SimCore::new(
        built,
        rate_hz,
        duration_s,
        onset_s,
        plant_delay_s,
        faults,
        seed,
    );
    let mut pipe = Pipeline::new(cfg);
    let mut out = Outcome::default();
    if let Some(m) = start.mode {
        let _ = pipe.operator(Operator::SetMode(m), &mut out);
    }
    if start.arm {
        let _ = pipe.operator(Operator::Arm, &mut out);
    }
    let mut fault = None;
    let mut stages = vec![pipe.stage()];
    let mut residual_at_s = None;
    let mut events = Vec::new();
    let mut sensor_alarms = Vec::new();
    while let Some(p) = core.next_sample() {
        watch(&p);
        if !p.send {
            continue;
        }
        let s = SampleIn {
            seq: p.seq,
            t_ns: (p.t_s * 1e9).round() as u64,
            base_accel_mps2: p.base_mps2,
            mass_accel_mps2: p.mass_mps2,
            flags: p.flags,
        };
        pipe.process(&s, &mut out);
        for e in out.events() {
            if e.kind != EventKind::Switch {
                events.push((e.t_ns as f64 * 1e-9, e.kind, e.text().to_owned()));
            }
            if e.kind == EventKind::Fault && fault.is_none() {
                fault = Some((e.t_ns as f64 * 1e-9, e.code, e.text().to_owned()));
            }
            if e.code == FaultCode::Sensor && e.kind == EventKind::Alarm {
                sensor_alarms.push((e.t_ns as f64 * 1e-9, e.text().to_owned()));
            }
        }
        if stages.last() != Some(&pipe.stage()) {
            stages.push(pipe.stage());
            if pipe.stage() == Stage::Residual && residual_at_s.is_none() {
                residual_at_s = Some(p.t_s);
            }
        }
        core.summary.commands_received += 1;
        core.command(out.command.level(), p.t_s);
    }
    let stats = core.plant().stats();
    let switches = stats.switches;
    let summary = core.summary.finish_json(json!({}), switches, stats.impacts);
    let zeta = summary["residual"]["zeta_eq"].as_f64();
    LoopResult {
        zeta,
        switches,
        end_stage: pipe.stage(),
        fault,
        stages,
        residual_at_s,
        events,
        sensor_alarms,
        measured_delay_s: pipe.measured_delay_s(),
        final_coil_on: summary["final_coil"] == "on",
        summary,
    }
}

/// [`run_watched`] of a scenario as it is (its rate, duration, onset, plant delay and seed),
/// with the controller armed in `mode`.
pub fn run_scenario(
    sc: &crate::scenario::Scenario,
    cfg: Config,
    mode: Mode,
    watch: &mut dyn FnMut(&crate::sim::Produced),
) -> anyhow::Result<LoopResult> {
    let built = sc.build()?;
    let run = (
        sc.rate_hz,
        sc.duration_s,
        sc.onset_s,
        sc.actuation_delay_s,
        sc.seed,
    );
    let start = Start {
        mode: Some(mode),
        arm: true,
    };
    Ok(run_faulted(&built, run, &sc.faults, cfg, start, watch))
}

/// One configuration of the closed-loop sweep.
#[derive(Debug, Clone)]
pub struct Case {
    pub preset: String,
    pub estimator: rig_control::config::EstimatorKind,
    pub law: rig_model::ResidualForm,
    pub noise_g_rms: f64,
    /// Plant actuation delay over the App. D limit of the plant's preset.
    pub delay_over_limit: f64,
    /// The plant's noise seed.
    pub seed: u64,
}

/// One row of the sweep.
#[derive(Debug, Clone)]
pub struct Row {
    pub case: Case,
    /// The controller's rig model (preset name).
    pub model: String,
    pub delay_s: f64,
    pub delay_limit_s: f64,
    pub result: LoopResult,
}

/// The common part of every case of a sweep.
#[derive(Debug, Clone)]
pub struct SweepBase {
    /// The plant's scenario (its preset and noise are set per case).
    pub scenario: crate::scenario::Scenario,
    /// rigd's configuration (its rig model follows the case's preset unless `fixed_model`).
    pub config: Config,
    /// Keep `config.rig` as given instead of the case's preset (model-mismatch studies).
    pub fixed_model: bool,
    pub start: Start,
}

/// Runs one case of the sweep.
pub fn run_case(base: &SweepBase, case: &Case) -> anyhow::Result<Row> {
    let mut sc = base.scenario.clone();
    sc.preset = case.preset.clone();
    sc.noise_g_rms = case.noise_g_rms;
    sc.seed = case.seed;
    let mut cfg = base.config.clone();
    let preset = rig_model::Preset::parse(&case.preset)?;
    if !base.fixed_model {
        cfg.rig = rig_control::config::RigConfig::from_preset(preset);
    }
    cfg.estimator.kind = case.estimator;
    cfg.residual.law = case.law;
    cfg.validate()
        .map_err(|e| anyhow::anyhow!("configuration: {e}"))?;
    let cfg_model_name = cfg.rig.preset.clone();
    // The limit of the plant as it really is (its own preset), not of the model.
    let mut plant_cfg = Config {
        rig: rig_control::config::RigConfig::from_preset(preset),
        ..Default::default()
    };
    if let Some(z) = sc.zeta {
        plant_cfg.rig.zeta_on = z;
        plant_cfg.rig.zeta_off = z;
    }
    let delay_limit_s = rig_control::delay_limit_s(&plant_cfg);
    let delay_s = case.delay_over_limit * delay_limit_s;
    sc.actuation_delay_s = delay_s;
    let built = sc.build()?;
    let result = run(
        &built,
        sc.rate_hz,
        sc.duration_s,
        sc.onset_s,
        delay_s,
        sc.seed,
        cfg,
        base.start,
    );
    Ok(Row {
        model: cfg_model_name,
        case: case.clone(),
        delay_s,
        delay_limit_s,
        result,
    })
}
