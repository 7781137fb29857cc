//! rigd with its default configuration against an imperfect simulated rig (lock-step,
//! nylon 12 V): an actuation delay nobody configured, sensor noise, the thesis's own
//! integrator estimator, a tap on the mass in combined mode, and a delay past the App. D
//! limit that must still fault. The default configuration's robustness envelope
//! (`plant-sim sweep closed-loop`) through the real processes.

use std::time::Duration;

use rig_tests::{Rig, text};

/// App. D stability limit of nylon 12 V (σ = 0.484): 0.1094 T_m, T_m = 67.4 ms.
const LIMIT_S: f64 = 0.00736;

struct Outcome {
    plant: serde_json::Value,
    status: serde_json::Value,
    events: String,
}

impl Outcome {
    fn zeta(&self) -> f64 {
        self.plant["residual"]["zeta_eq"]
            .as_f64()
            .unwrap_or_else(|| panic!("no residual decay:\n{:#}", self.plant))
    }

    fn fault(&self) -> &str {
        self.status["fault"].as_str().unwrap()
    }
}

/// One rig: rigd with `rigd_cfg` (TOML, may be empty) and `rigd_args`, plant-sim lock-step
/// with `plant_args`; returns the plant's summary, rigd's status and events after the run.
fn run(name: &str, rigd_cfg: &str, rigd_args: &[&str], plant_args: &[&str]) -> Outcome {
    let mut rig = Rig::new(name);
    let cfg = rig.write("rigd.toml", rigd_cfg);
    let mut args = vec!["--config", cfg.to_str().unwrap(), "--arm"];
    args.extend_from_slice(rigd_args);
    rig.rigd(&args);
    let mut pargs = vec!["--lockstep", "--json"];
    if !plant_args.contains(&"--duration") {
        pargs.extend_from_slice(&["--duration", "1.5"]);
    }
    pargs.extend_from_slice(plant_args);
    let plant = rig.plant_json(&pargs, Duration::from_secs(120));
    let status = rig.status_json();
    let events = text(&rig.rigctl(&["events"])).0;
    Outcome {
        plant,
        status,
        events,
    }
}

#[test]
fn unknown_delays_up_to_0_65_of_the_limit_damp_without_a_fault() {
    for frac in [0.0, 0.136, 0.4, 0.65] {
        // Whole samples: the plant applies the delay in sample time.
        let delay = (frac * LIMIT_S * 1e4).round() / 1e4;
        let d = delay.to_string();
        let o = run(
            &format!("delay{}", (frac * 100.0) as u32),
            "",
            &["--mode", "residual"],
            &["--pulse", "impulse", "--delay", &d],
        );
        let zeta = o.zeta();
        let measured = o.status["measured_delay_s"].as_f64().unwrap();
        let in_use = o.status["actuation_delay_s"].as_f64().unwrap();
        eprintln!(
            "plant delay {:.2} ms ({:.0} % of the limit): ζ {zeta:.4}, {} switches, measured {:.2} ms, in use {:.2} ms, fault {}",
            delay * 1e3,
            frac * 100.0,
            o.plant["switch_count"],
            measured * 1e3,
            in_use * 1e3,
            o.fault()
        );
        assert_eq!(o.fault(), "none", "{}", o.events);
        assert!(zeta >= 0.12, "delay {delay}: ζ = {zeta}\n{}", o.events);
        // The read-back measurement: the transport delay plus the RL coil's rise to half
        // current (0.09 ms) rounded up to the next sample.
        assert!(
            measured >= delay && measured <= delay + 0.0003,
            "measured {measured} for a delay of {delay}"
        );
        assert!((in_use - measured).abs() < 2e-4, "{in_use} vs {measured}");
    }
}

#[test]
fn sensor_noise_is_measured_and_the_law_works_from_the_floor_to_0_03_g() {
    for (noise, band) in [
        (0.002, Some((0.13, 0.16))),
        (0.006, Some((0.13, 0.16))),
        (0.012, Some((0.13, 0.16))),
        (0.03, None),
    ] {
        let n = noise.to_string();
        let o = run(
            &format!("noise{}", (noise * 1000.0) as u32),
            "",
            &["--mode", "residual"],
            &["--pulse", "impulse", "--noise", &n],
        );
        let zeta = o.zeta();
        eprintln!(
            "noise {noise} g rms: ζ {zeta:.4}, {} switches, fault {}",
            o.plant["switch_count"],
            o.fault()
        );
        assert_eq!(o.fault(), "none", "noise {noise}:\n{}", o.events);
        // The noise was measured at rest and the thresholds follow it.
        let line = o
            .events
            .lines()
            .find(|l| l.contains("noise"))
            .unwrap_or_else(|| panic!("no noise measurement:\n{}", o.events));
        let rms = noise * 9.80665;
        let pair = line
            .split("noise ")
            .nth(1)
            .and_then(|r| r.split_whitespace().next())
            .unwrap_or_else(|| panic!("{line}"));
        for v in pair.split('/') {
            let v: f64 = v.parse().unwrap_or_else(|_| panic!("{line}"));
            // 500 samples estimate a standard deviation to ±3 % (1σ): 15 % is 5σ.
            assert!(
                (v / rms - 1.0).abs() < 0.15,
                "measured noise {v} vs {rms:.4} m/s²: {line}"
            );
        }
        if let Some((lo, hi)) = band {
            assert!((lo..=hi).contains(&zeta), "noise {noise}: ζ = {zeta}");
        }
    }
}

#[test]
fn the_integrator_estimator_reaches_the_thesis_band_on_the_shaker_pulse_and_a_tap() {
    for pulse in ["shaker-matched", "impulse"] {
        let o = run(
            &format!("integ{pulse}"),
            "[estimator]\nkind = \"integrator\"\n",
            &["--mode", "residual"],
            &["--pulse", pulse],
        );
        let zeta = o.zeta();
        eprintln!(
            "integrator, {pulse}: ζ {zeta:.4}, {} switches, fault {}",
            o.plant["switch_count"],
            o.fault()
        );
        assert_eq!(o.fault(), "none", "{}", o.events);
        assert!((0.12..=0.16).contains(&zeta), "{pulse}: ζ = {zeta}");
    }
}

#[test]
fn combined_mode_damps_a_tap_on_the_mass_without_a_base_shock() {
    // rigd's default mode is combined; the tap moves the mass, not the base.
    let o = run("tapcombined", "", &[], &["--pulse", "impulse"]);
    let zeta = o.zeta();
    eprintln!(
        "combined, tap: ζ {zeta:.4}, {} switches",
        o.plant["switch_count"]
    );
    assert!(
        o.events.contains("vibration above the start amplitude"),
        "{}",
        o.events
    );
    assert!(!o.events.contains("onset"), "no base shock: {}", o.events);
    assert_eq!(o.fault(), "none");
    assert!((0.13..=0.16).contains(&zeta), "ζ = {zeta}");
}

#[test]
fn a_delay_of_1_4_limits_without_compensation_is_latched_within_5_cycles() {
    let t_m = 0.5 * (1.0 / 17.75 + 1.0 / 12.75);
    let delay = ((1.4 * LIMIT_S * 1e4).round() / 1e4).to_string();
    let o = run(
        "delay140",
        "[rig]\nzeta_on = 0.005\nzeta_off = 0.005\n[delay]\ncompensation = \"none\"\n",
        &["--mode", "residual"],
        &[
            "--pulse",
            "impulse",
            "--zeta",
            "0.005",
            "--delay",
            &delay,
            "--duration",
            "2",
        ],
    );
    let fault = o
        .events
        .lines()
        .find(|l| l.contains(" fault "))
        .unwrap_or_else(|| panic!("no fault event:\n{}", o.events));
    eprintln!("{fault}");
    assert!(fault.contains("energy-growth"), "{fault}");
    let t_fault: f64 = fault.split_whitespace().next().unwrap().parse().unwrap();
    let cycles = (t_fault - 0.2) / t_m;
    assert!(cycles <= 5.0, "fault after {cycles:.2} cycles");
    assert_eq!(o.fault(), "energy-growth");
    assert_eq!(o.plant["final_coil"], "off", "coils safe: {:#}", o.plant);
}

#[test]
fn a_source_started_again_is_controlled_again_without_restarting_rigd() {
    // The new-session handling's first failure: the second plant-sim run (seq from 0 again)
    // was taken for duplicates and never controlled.
    let mut rig = Rig::new("restart");
    rig.rigd(&["--arm", "--mode", "residual"]);
    for run in 0..2 {
        let p = rig.plant(&[
            "--lockstep",
            "--json",
            "--pulse",
            "impulse",
            "--duration",
            "1.5",
        ]);
        let st = rig.wait(p, Duration::from_secs(120));
        assert!(st.success(), "plant-sim failed: {}", rig.logs());
        let j = rig.proc(p).json();
        let zeta = j["residual"]["zeta_eq"].as_f64().unwrap();
        eprintln!("run {run}: ζ {zeta:.4}, {} switches", j["switch_count"]);
        assert!(
            (0.13..=0.16).contains(&zeta),
            "run {run}: ζ = {zeta}\n{j:#}"
        );
    }
    let events = text(&rig.rigctl(&["events"])).0;
    assert!(events.contains("source restarted"), "{events}");
}

/// Lock-step with the controller lost: plant-sim waits `--controller-timeout`, puts the coils
/// in the safe state, runs on in real time, and resumes lock-step when a new rigd answers;
/// the taps after that are damped as before.
#[test]
fn lockstep_resumes_when_a_restarted_rigd_answers() {
    let mut rig = Rig::new("lockstep_resume");
    let d = rig.rigd(&["--arm", "--mode", "residual"]);
    let p = rig.plant(&[
        "--lockstep",
        "--pulse",
        "impulse",
        "--repeat",
        "2.0",
        "--onset",
        "0.5",
        "--duration",
        "6.5",
        "--controller-timeout",
        "0.3",
        "--json",
    ]);
    std::thread::sleep(Duration::from_millis(500));
    rig.proc(d).signal(libc::SIGKILL);
    rig.wait(d, Duration::from_secs(5));
    std::thread::sleep(Duration::from_millis(600));
    rig.rigd(&["--arm", "--mode", "residual"]);
    let st = rig.wait(p, Duration::from_secs(60));
    assert!(st.success(), "{}", rig.logs());
    let j = rig.proc(p).json();
    assert_eq!(j["lockstep_resumed"], 1, "{j:#}");
    assert_eq!(j["controller_lost"], false, "{j:#}");
    assert!(j["watchdog_trips"].as_u64().unwrap() >= 1, "{j:#}");
    let last = j["pulses"].as_array().unwrap().last().unwrap().clone();
    let zeta = last["zeta_eq"].as_f64().unwrap_or(0.0);
    assert!(
        (0.13..=0.16).contains(&zeta),
        "last tap after the resume: {last}\n{}",
        rig.logs()
    );
}
