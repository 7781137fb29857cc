//! The coil thermal guard in the pipeline, in closed loop with the plant model in
//! sample time: the warning and the fault at the times the first-order model gives, the
//! coils de-energised, the reset refused while hot, and no decision changed by a warning.

use rig_control::config::{CoilConfig, Config};
use rig_control::thermal::ThermalModel;
use rig_control::{Event, Operator, Outcome, Pipeline, Refusal, SampleIn};
use rig_model::sensor::{Accelerometer, SensorParams};
use rig_model::{Plant, Preset, Pulse};
use rig_protocol::{CoilState, EventKind, FaultCode, Mode, Stage};

const RATE: f64 = 10_000.0;

/// The pipeline on the nylon 12 V rig with its RL coils and noisy sensors.
struct Loop {
    pipe: Pipeline,
    plant: Plant,
    mass: Accelerometer,
    base: Accelerometer,
    out: Outcome,
    i: u64,
    /// Every event, with the commanded coil state of each sample.
    events: Vec<Event>,
    coil: Vec<CoilState>,
    /// The model's winding temperature at each sample, °C.
    temperature_c: Vec<f64>,
}

impl Loop {
    fn new(cfg: Config, pulse: Pulse, onset_s: f64) -> Self {
        let rig = Preset::Nylon12V.params();
        Self {
            pipe: Pipeline::new(cfg),
            plant: Plant::new(rig, pulse, onset_s, 1.0),
            mass: Accelerometer::new(SensorParams::mass_default(), 11),
            base: Accelerometer::new(SensorParams::base_default(), 12),
            out: Outcome::default(),
            i: 0,
            events: Vec::new(),
            coil: Vec::new(),
            temperature_c: Vec::new(),
        }
    }

    fn t(&self) -> f64 {
        self.i as f64 / RATE
    }

    /// Runs until sample time `until_s`, or until `stop` says so after a sample.
    fn run(&mut self, until_s: f64, stop: impl Fn(&Outcome) -> bool) {
        while self.t() < until_s {
            let t = self.t();
            self.plant.advance_to(t);
            let o = self.plant.observe();
            let s = SampleIn::simulated(
                self.i,
                (t * 1e9).round() as u64,
                self.base.measure(o.base.accel_mps2).accel_mps2,
                self.mass.measure(o.vdd).accel_mps2,
                o.coil_on(),
            );
            self.pipe.process(&s, &mut self.out);
            self.events.extend_from_slice(self.out.events());
            self.coil.push(self.out.command.state);
            self.temperature_c.push(self.out.report.coil_temperature_c);
            self.plant.schedule().at(t, self.out.command.level());
            self.i += 1;
            if stop(&self.out) {
                break;
            }
        }
    }

    fn first(&self, kind: EventKind, code: FaultCode) -> Option<&Event> {
        self.events
            .iter()
            .find(|e| e.kind == kind && e.code == code)
    }
}

fn fast_coils(safe_coil: CoilState, mode: Mode) -> Config {
    let mut cfg = Config {
        coil: CoilConfig {
            supply_v: 18.0,
            thermal_time_constant_s: 2.0,
            ..CoilConfig::default()
        },
        ..Config::default()
    };
    cfg.safety.safe_coil = safe_coil;
    cfg.control.mode = mode;
    cfg
}

/// The sample time the model reaches `to_c` from ambient with the coils held on, s.
fn predicted(c: &CoilConfig, to_c: f64) -> f64 {
    ThermalModel::new(c)
        .time_to(c.ambient_c, to_c, 1.0)
        .unwrap()
}

#[test]
fn held_on_coils_warn_then_fault_at_the_model_times_and_reset_waits_for_cooling() {
    // The configured safe state is "on": a thermal fault de-energises the coils anyway.
    let cfg = fast_coils(CoilState::On, Mode::PassiveOn);
    let c = cfg.coil.clone();
    let mut l = Loop::new(cfg, Pulse::Impulse { velocity_mps: 0.0 }, 100.0);
    l.run(5.0, |o| o.report.fault == FaultCode::Thermal);
    let warn = l
        .first(EventKind::Alarm, FaultCode::Thermal)
        .expect("warning");
    let fault = l
        .first(EventKind::Fault, FaultCode::Thermal)
        .expect("fault");
    let (tw, tf) = (warn.t_ns as f64 * 1e-9, fault.t_ns as f64 * 1e-9);
    let (pw, pf) = (
        predicted(&c, c.warn_temperature_c),
        predicted(&c, c.max_temperature_c),
    );
    eprintln!("warning at {tw:.4} s (model {pw:.4} s), fault at {tf:.4} s (model {pf:.4} s)");
    eprintln!("{}\n{}", warn.text(), fault.text());
    // One sample of resolution: 1e-4 s in about 2 s.
    assert!((tw / pw - 1.0).abs() < 1e-3 && (tf / pf - 1.0).abs() < 1e-3);
    assert!(fault.text().contains("coils off"), "{}", fault.text());
    assert_eq!(
        (l.out.command.state, l.pipe.stage()),
        (CoilState::Off, Stage::Fault)
    );
    let st = l.pipe.status();
    assert_eq!((st.thermal.state, st.fault), (2, FaultCode::Thermal));
    assert!(st.thermal.temperature_c > c.max_temperature_c);
    assert!((st.thermal.power_w - 18.0 * 18.0 / 18.82).abs() < 1e-9);

    // Hot: the reset is refused with the temperature, the coils stay off.
    let e = l
        .pipe
        .operator(Operator::ResetFault, &mut l.out)
        .unwrap_err();
    assert!(matches!(e, Refusal::Hot { .. }));
    let text = e.to_string();
    assert!(
        text.contains("above the warning 90 °C: wait until they cool"),
        "{text}"
    );
    let hot_until = l.i;
    l.run(10.0, |o| o.report.coil_temperature_c < 90.0);
    assert!(
        l.coil[hot_until as usize..]
            .iter()
            .all(|&s| s == CoilState::Off)
    );
    let st = l.pipe.status();
    assert_eq!((st.thermal.power_w, st.thermal.state), (0.0, 2));
    // Cooling from the maximum to the warning takes τ ln((T_max − T_a)/(T_warn − T_a)).
    let cool = (l.i - hot_until) as f64 / RATE;
    let want = 2.0 * ((105.0_f64 - 25.0) / (90.0 - 25.0)).ln();
    assert!((cool / want - 1.0).abs() < 0.05, "{cool} vs {want}");

    // Cooled below the warning: accepted, back to passive-on.
    l.pipe.operator(Operator::ResetFault, &mut l.out).unwrap();
    assert_eq!(l.pipe.status().thermal.state, 0);
    l.run(l.t() + 0.01, |_| false);
    assert_eq!(
        (l.pipe.stage(), l.pipe.coil()),
        (Stage::Passive, CoilState::On)
    );
}

/// A versed-sine base shock with the combined strategy; the coils stay on for the first
/// 5 ms of the shock stage (`Δt1`), so that the windings heat during it.
fn shock(mut cfg: Config) -> Loop {
    let rig = Preset::Nylon12V.params();
    let pulse = Pulse::VersedSine {
        amplitude_m: 0.5e-3,
        tau_s: 0.44 * rig.period_on(),
    };
    cfg.shock.onset_delay_s = 0.005;
    let mut l = Loop::new(cfg, pulse, 0.1);
    l.pipe.operator(Operator::Arm, &mut l.out).unwrap();
    l.run(1.0, |_| false);
    l
}

/// The sample time of the first sample in stage `stage`, s.
fn entered(l: &Loop, stage: Stage) -> f64 {
    l.events
        .iter()
        .find(|e| e.kind == EventKind::StageChange && e.stage_to == stage)
        .map(|e| e.t_ns as f64 * 1e-9)
        .unwrap()
}

#[test]
fn a_warning_mid_pulse_changes_no_decision_and_the_maximum_stops_the_shock() {
    let mut cfg = fast_coils(CoilState::Off, Mode::Combined);
    cfg.coil.supply_v = 12.0;
    let plain = shock(cfg.clone());
    assert!(plain.first(EventKind::Alarm, FaultCode::Thermal).is_none());
    // The windings' temperature 2.5 ms into the shock stage, the coils still on.
    let onset = (entered(&plain, Stage::Shock) * RATE).round() as usize;
    let mid_pulse_c = plain.temperature_c[onset + 25];
    assert!(
        plain.coil[onset..onset + 40]
            .iter()
            .all(|&s| s == CoilState::On)
    );

    cfg.coil.warn_temperature_c = mid_pulse_c;
    let warned = shock(cfg.clone());
    let w = warned.first(EventKind::Alarm, FaultCode::Thermal).unwrap();
    eprintln!(
        "{:.4} s: {} (stage {})",
        w.t_ns as f64 * 1e-9,
        w.text(),
        w.stage_to
    );
    assert_eq!(w.stage_to, Stage::Shock);
    assert_eq!(warned.coil, plain.coil, "every sample's coil state");
    assert!(warned.first(EventKind::Fault, FaultCode::Thermal).is_none());
    assert!(plain.events.iter().any(|e| e.stage_to == Stage::Residual));

    // The maximum there instead: the shock stage is stopped, the coils are off to the end.
    cfg.coil.max_temperature_c = mid_pulse_c;
    cfg.coil.warn_temperature_c = mid_pulse_c - 0.1;
    let tripped = shock(cfg);
    let f = tripped.first(EventKind::Fault, FaultCode::Thermal).unwrap();
    eprintln!("{:.4} s: {}", f.t_ns as f64 * 1e-9, f.text());
    assert_eq!(f.stage_from, Stage::Shock);
    let at = (f.t_ns as f64 * 1e-9 * RATE).round() as usize;
    assert_eq!(at, onset + 26, "the sample after the maximum was reached");
    assert!(tripped.coil[at..].iter().all(|&s| s == CoilState::Off));
    assert_eq!(tripped.pipe.stage(), Stage::Fault);
}
