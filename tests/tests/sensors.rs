//! Sensor faults through the real processes (docs/sensors.md): rigd against plant-sim in
//! lock-step with accelerometers that clip, freeze, die and turn noisy. The envelope (four
//! presets, both estimators, the noise range, seeds) is swept in sample time by plant-sim's
//! `sensor_faults` tests; these check that the processes, the configuration, the events and
//! the status carry it.

use std::time::Duration;

use rig_client::mcapfmt::Recording;
use rig_model::Preset;
use rig_model::sensor::G;
use rig_protocol::{CoilCommand, CommandReason};
use rig_tests::{Rig, text};

/// What a run left: the plant's summary, rigd's status, its events and, when recorded, its
/// commands.
struct Run {
    plant: serde_json::Value,
    status: serde_json::Value,
    events: String,
    commands: Vec<CoilCommand>,
}

impl Run {
    fn zeta(&self) -> f64 {
        self.plant["residual"]["zeta_eq"].as_f64().unwrap_or(0.0)
    }

    fn fault(&self) -> &str {
        self.status["fault"].as_str().unwrap()
    }
}

/// rigd armed in `mode` with `[rig]` of `preset` and `extra`, plant-sim in lock-step with
/// `plant_args`; `sensor_faults`: the test injects them (their alarms are expected).
fn run(
    name: &str,
    preset: Preset,
    extra: &str,
    mode: &str,
    plant_args: &[&str],
    sensor_faults: bool,
) -> Run {
    let mut rig = Rig::new(name);
    if sensor_faults {
        rig.expect_sensor_alarms();
    }
    let cfg = rig.write("rigd.toml", &(rig_tests::rig_toml(preset) + extra));
    rig.rigd(&["--config", cfg.to_str().unwrap(), "--arm", "--mode", mode]);
    let rec = rig.start_recorder("run.mcap", &[]);
    let mut args = vec!["--lockstep", "--json", "--preset", preset.name()];
    args.extend_from_slice(plant_args);
    let plant = rig.plant_json(&args, Duration::from_secs(120));
    let status = rig.status_json();
    let events = text(&rig.rigctl(&["events"])).0;
    std::thread::sleep(Duration::from_millis(300));
    rig.proc(rec).signal(libc::SIGINT);
    assert!(
        rig.wait(rec, Duration::from_secs(30)).success(),
        "{}",
        rig.logs()
    );
    let commands = Recording::load(&rig.path("run.mcap"))
        .expect("the recording")
        .decoded();
    Run {
        plant,
        status,
        events,
        commands,
    }
}

/// The calibration sections giving the base channel an accelerometer range of `g`.
fn base_range(g: f64) -> String {
    format!("[calibration_base]\nsensitivity_mv_per_g = 9.90\nfull_scale_g = {g}\n")
}

/// A versed sine (τ/T 0.7) clipped on the base channel for 1, 5 and 10 ms (its longest
/// clip), on two presets: the accelerometer's range in rigd's `[calibration_base]` and
/// plant-sim's `--base-full-scale-g` alike. Ridden through: no fault, the clip reported with
/// its length, ζ within 0.01 of the unclipped run with the same noise.
#[test]
fn shocks_clipped_for_1_5_and_10_ms_are_ridden_through() {
    for preset in [Preset::Nylon12V, Preset::Titanium18V] {
        let pulse = [
            "--pulse",
            "versed-sine",
            "--tau-hat",
            "0.7",
            "--duration",
            "1.5",
        ];
        let name = format!("clip{}", preset.name());
        let clean = run(&format!("{name}a"), preset, "", "combined", &pulse, false);
        let a = clean.plant["maximax"]["peak_base_accel_mps2"]
            .as_f64()
            .unwrap();
        let tau = clean.plant["pulse_tau_s"].as_f64().unwrap();
        for ms in [1, 5, 10] {
            let range_g = a * (std::f64::consts::PI * ms as f64 * 1e-3 / tau).cos() / G;
            let range = format!("{range_g:.4}");
            let mut args = pulse.to_vec();
            args.extend_from_slice(&["--base-full-scale-g", &range]);
            let clipped = run(
                &format!("{name}{ms}"),
                preset,
                &base_range(range_g),
                "combined",
                &args,
                true,
            );
            eprintln!(
                "{} clipped {ms} ms: range {range_g:.3} g under a {a:.2} m/s² peak: ζ {:.4} (unclipped {:.4}), fault {}",
                preset.name(),
                clipped.zeta(),
                clean.zeta(),
                clipped.fault()
            );
            assert_eq!(clipped.fault(), "none", "{}", clipped.events);
            assert!(
                clipped.events.contains("base channel clipped for"),
                "{}",
                clipped.events
            );
            assert!(
                (clipped.zeta() - clean.zeta()).abs() <= 0.01,
                "{ms} ms: ζ {} vs {}",
                clipped.zeta(),
                clean.zeta()
            );
            assert_eq!(
                clipped.status["sensors"]["base"], "ok",
                "{}",
                clipped.status
            );
        }
    }
}

/// The base channel at its rail for 30 ms in a shock, past its 10 ms bound: the
/// invalid-samples fault, the safe state, and the channel dead while it lasted.
#[test]
fn a_clip_past_its_bound_latches_the_fault() {
    let r = run(
        "clippast",
        Preset::Nylon12V,
        "",
        "combined",
        &[
            "--pulse",
            "versed-sine",
            "--fault",
            "saturate:base@0.205+0.03",
        ],
        true,
    );
    assert_eq!(r.fault(), "invalid-samples", "{}", r.events);
    assert!(r.events.contains("past the"), "{}", r.events);
    assert!(
        r.commands
            .iter()
            .any(|c| c.reason == CommandReason::Fault as u32 && c.state == 0),
        "no safe-state command"
    );
}

/// The mass channel frozen for 0.3 s in the decay of a tap: an alarm, the coils held off
/// (commands with reason sensor-fault, all off) until it is back, then the law again.
#[test]
fn a_frozen_mass_channel_holds_the_coils_safe_until_it_is_back() {
    let r = run(
        "frozen",
        Preset::Nylon12V,
        "",
        "residual",
        &[
            "--pulse",
            "impulse",
            "--amplitude",
            "0.2",
            "--fault",
            "freeze:mass@0.25+0.3",
        ],
        true,
    );
    assert_eq!(r.fault(), "none", "{}", r.events);
    assert!(
        r.events.contains("mass channel frozen") || r.events.contains("mass channel dead"),
        "{}",
        r.events
    );
    assert!(r.events.contains("mass channel back"), "{}", r.events);
    let blind: Vec<&CoilCommand> = r
        .commands
        .iter()
        .filter(|c| c.reason == CommandReason::SensorFault as u32)
        .collect();
    let last_blind = blind.last().expect("sensor-fault commands").answers_seq;
    eprintln!(
        "{} commands in the safe state while blind ({:.1} ms at 10 kHz)",
        blind.len(),
        blind.len() as f64 * 0.1
    );
    assert!(blind.iter().all(|c| c.state == 0), "coils on while blind");
    // 0.3 s of freeze, less the detection (two blocks of 7 ms at most) and the return.
    assert!((2700..=3000).contains(&blind.len()), "{}", blind.len());
    let law_after = r
        .commands
        .iter()
        .filter(|c| c.answers_seq > last_blind && c.reason == CommandReason::Law as u32)
        .count();
    assert!(law_after > 100, "the law did not act again: {law_after}");
}

/// A dead base channel (an exact constant for 0.5 s) and a noisy one (8× its noise for 1 s):
/// alarms, the dead one with the safe state, the noisy one with control going on; each
/// back with an event; the status shows each channel's health.
#[test]
fn dead_and_noisy_base_channels_raise_alarms() {
    let dead = run(
        "deadbase",
        Preset::Nylon12V,
        "",
        "combined",
        &["--pulse", "none", "--fault", "stuck:base@0.4+0.5"],
        true,
    );
    assert!(dead.events.contains("base channel dead"), "{}", dead.events);
    assert!(dead.events.contains("base channel back"), "{}", dead.events);
    assert!(
        dead.commands
            .iter()
            .any(|c| c.reason == CommandReason::SensorFault as u32 && c.state == 0)
    );
    let noisy = run(
        "noisybase",
        Preset::Nylon12V,
        "",
        "combined",
        &[
            "--pulse",
            "impulse",
            "--duration",
            "2.5",
            "--fault",
            "noise:base@0.4+1*8",
        ],
        true,
    );
    assert!(
        noisy.events.contains("base channel noisy"),
        "{}",
        noisy.events
    );
    assert!(
        noisy.events.contains("base channel calm again"),
        "{}",
        noisy.events
    );
    assert_eq!(noisy.fault(), "none", "{}", noisy.events);
    assert_eq!(noisy.status["sensors"]["base"], "ok", "{}", noisy.status);
    assert!(
        !noisy
            .commands
            .iter()
            .any(|c| c.reason == CommandReason::SensorFault as u32),
        "a noisy channel still measures: no safe state for it"
    );
}

/// While a channel is dead, `rigctl status` says so (the health of each channel).
#[test]
fn status_shows_each_channels_health() {
    let mut rig = Rig::new("sensorstatus");
    rig.expect_sensor_alarms();
    rig.rigd(&["--arm", "--mode", "combined"]);
    // Real time: the mass channel stuck from 0.5 s to the end of a 6 s run.
    let p = rig.plant(&[
        "--pulse",
        "none",
        "--duration",
        "6",
        "--fault",
        "stuck:mass@0.5+10",
    ]);
    let start = std::time::Instant::now();
    let mut seen = None;
    while start.elapsed() < Duration::from_secs(30) && seen.is_none() {
        std::thread::sleep(Duration::from_millis(200));
        let out = rig.rigctl(&["status", "--json"]);
        if let Ok(v) = serde_json::from_slice::<serde_json::Value>(&out.stdout)
            && v["sensors"]["mass"] == "dead"
        {
            seen = Some(v);
        }
    }
    let v = seen.unwrap_or_else(|| panic!("never dead in the status: {}", rig.logs()));
    assert_eq!(v["sensors"]["base"], "ok", "{v}");
    let out = rig.rigctl(&["status"]);
    assert!(
        text(&out).0.contains("sensors: base ok, mass dead"),
        "{}",
        text(&out).0
    );
    rig.proc(p).signal(libc::SIGINT);
    let _ = rig.wait(p, Duration::from_secs(20));
}
