//! rigd in closed loop with plant-sim (lock-step, nylon 12 V preset): the thesis's results
//! through the real processes and iceoryx2, and the daemon's safety behaviour.

use std::time::Duration;

use rig_client::mcapfmt::Recording;
use rig_protocol::{CoilCommand, CommandReason, SimTruth, Telemetry};
use rig_tests::{Pause, Rig, run_bin, text};

const T_ON: f64 = 1.0 / 17.75; // s, coils-on period of nylon 12 V (Table 5.1)

fn plant_json(rig: &mut Rig, args: &[&str]) -> serde_json::Value {
    rig.plant_json(args, Duration::from_secs(120))
}

fn stop_recorder(rig: &mut Rig, i: usize) -> serde_json::Value {
    // Let it drain what is still in the shared-memory buffers.
    std::thread::sleep(Duration::from_millis(300));
    rig.proc(i).signal(libc::SIGINT);
    let st = rig.wait(i, Duration::from_secs(30));
    assert!(st.success(), "recorder failed: {}", rig.logs());
    rig.proc(i).json()
}

fn ideal_reduction(tau_hat: f64) -> f64 {
    let out = run_bin(
        "plant-sim",
        &[
            "sweep",
            "shock",
            "--preset",
            "nylon-12v",
            "--tau-hat",
            &tau_hat.to_string(),
        ],
    );
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stderr}");
    let row: Vec<f64> = stdout
        .lines()
        .nth(1)
        .unwrap()
        .split(',')
        .map(|v| v.parse().unwrap())
        .collect();
    1.0 - row[6]
}

#[test]
fn residual_law_gives_the_measured_total_damping_for_both_forms() {
    for law in ["disp-vel", "accel-vel"] {
        let mut rig = Rig::new(&format!("res{law}"));
        let cfg = rig.write("rigd.toml", &format!("[residual]\nlaw = \"{law}\"\n"));
        rig.rigd(&[
            "--config",
            cfg.to_str().unwrap(),
            "--arm",
            "--mode",
            "residual",
        ]);
        let rec = rig.start_recorder("run.mcap", &[]);
        let j = plant_json(
            &mut rig,
            &[
                "--lockstep",
                "--pulse",
                "impulse",
                "--duration",
                "1.5",
                "--json",
            ],
        );
        let summary = stop_recorder(&mut rig, rec);
        let zeta = j["residual"]["zeta_eq"].as_f64().unwrap();
        eprintln!(
            "{law}: total damping ζ_t = {zeta:.4} (theory 0.150, thesis measured 0.134), {} switches",
            j["switch_count"]
        );
        assert!((0.13..=0.16).contains(&zeta), "{law}: ζ_t = {zeta}\n{j:#}");
        assert_eq!(summary["recorder_gaps"], 0, "{summary:#}");

        // The estimator against the simulator's truth, under the preset's sensor noise
        // (0.003 g rms on both channels), while the law acts.
        let r = Recording::load(&rig.path("run.mcap")).unwrap();
        let tel: Vec<Telemetry> = r.decoded();
        let truth: Vec<SimTruth> = r.decoded();
        let by_seq: std::collections::HashMap<u64, &SimTruth> =
            truth.iter().map(|t| (t.seq, t)).collect();
        let (mut worst, mut sum2, mut n) = (0.0f64, 0.0, 0usize);
        for t in tel
            .iter()
            .filter(|t| t.stage == rig_protocol::Stage::Residual as u32)
        {
            // Skip the first 20 ms after the impulse: no accelerometer announces a velocity jump.
            if t.t_ns < 220_000_000 {
                continue;
            }
            if let Some(x) = by_seq.get(&t.seq) {
                let e = t.rel_disp_m - (x.disp_m - x.base_disp_m);
                worst = worst.max(e.abs());
                sum2 += e * e;
                n += 1;
            }
        }
        assert!(n > 1000, "too few matched samples: {n}");
        let rms = (sum2 / n as f64).sqrt();
        eprintln!(
            "{law}: estimator displacement error rms {:.2} µm, worst {:.2} µm over {n} samples",
            rms * 1e6,
            worst * 1e6
        );
        assert!(
            worst < 10e-6 && rms < 3e-6,
            "estimator error rms {rms}, worst {worst}"
        );
    }
}

#[test]
fn shock_stage_reaches_90_percent_of_the_ideal_reduction() {
    for tau_hat in [0.25, 0.44] {
        let th = tau_hat.to_string();
        let pulse = [
            "--lockstep",
            "--pulse",
            "versed-sine",
            "--tau-hat",
            th.as_str(),
            "--duration",
            "1",
            "--json",
        ];
        let mut rig = Rig::new(&format!("shock{}", (tau_hat * 100.0) as u32));
        let mut passive_args = vec!["--coil", "on"];
        passive_args.extend_from_slice(&pulse);
        let passive = plant_json(&mut rig, &passive_args);
        rig.rigd(&["--arm", "--mode", "shock"]);
        let switched = plant_json(&mut rig, &pulse);
        let a_p = passive["maximax"]["abs_accel_mps2"].as_f64().unwrap();
        let a_s = switched["maximax"]["abs_accel_mps2"].as_f64().unwrap();
        let measured = 1.0 - a_s / a_p;
        let ideal = ideal_reduction(tau_hat);
        eprintln!(
            "τ/T = {tau_hat}: maximax abs accel {a_p:.3} → {a_s:.3} m/s², reduction {:.1} % (ideal {:.1} %, {:.0} % of it)",
            measured * 100.0,
            ideal * 100.0,
            measured / ideal * 100.0
        );
        assert!(
            measured >= 0.9 * ideal,
            "τ/T {tau_hat}: {measured} < 0.9 × {ideal}"
        );
    }
}

#[test]
fn combined_strategy_reduces_the_shock_and_damps_the_residual() {
    let mut rig = Rig::new("combined");
    let pulse = [
        "--lockstep",
        "--pulse",
        "versed-sine",
        "--tau-hat",
        "0.44",
        "--duration",
        "1.5",
        "--json",
    ];
    let mut passive_args = vec!["--coil", "on"];
    passive_args.extend_from_slice(&pulse);
    let passive = plant_json(&mut rig, &passive_args);
    rig.rigd(&["--arm", "--mode", "combined"]);
    let j = plant_json(&mut rig, &pulse);
    let reduction = 1.0
        - j["maximax"]["abs_accel_mps2"].as_f64().unwrap()
            / passive["maximax"]["abs_accel_mps2"].as_f64().unwrap();
    let zeta = j["residual"]["zeta_eq"].as_f64().unwrap();
    let ideal = ideal_reduction(0.44);
    eprintln!(
        "combined: reduction {:.1} % (ideal {:.1} %), residual ζ {zeta:.4}",
        reduction * 100.0,
        ideal * 100.0
    );
    assert!(reduction >= 0.9 * ideal, "{reduction} vs {ideal}");
    assert!(zeta >= 0.13, "{zeta}");
}

fn events_text(rig: &Rig) -> String {
    let out = rig.rigctl(&["events"]);
    text(&out).0
}

fn delay_limit(rig: &Rig) -> f64 {
    let out = rig.rigctl(&["status", "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    v["delay_limit_s"].as_f64().unwrap()
}

#[test]
fn delay_past_the_limit_faults_within_5_cycles_and_prediction_keeps_it_stable() {
    let t_m = 0.5 * (T_ON + 1.0 / 12.75);
    let run = |name: &str, delay: f64, comp: &str| -> (serde_json::Value, String, f64) {
        let mut rig = Rig::new(name);
        let cfg = rig.write(
            "rigd.toml",
            &format!("[rig]\nzeta_on = 0.005\nzeta_off = 0.005\n[delay]\nactuation_delay_s = {delay}\ncompensation = \"{comp}\"\n"),
        );
        rig.rigd(&[
            "--config",
            cfg.to_str().unwrap(),
            "--arm",
            "--mode",
            "residual",
        ]);
        let limit = delay_limit(&rig);
        let d = delay.to_string();
        let j = plant_json(
            &mut rig,
            &[
                "--lockstep",
                "--pulse",
                "impulse",
                "--zeta",
                "0.005",
                "--delay",
                &d,
                "--duration",
                "2",
                "--json",
            ],
        );
        (j, events_text(&rig), limit)
    };
    let (base, _, limit) = run("delay0", 0.0, "none");
    let zeta0 = base["residual"]["zeta_eq"].as_f64().unwrap();
    let delay = (1.6 * limit * 1e4).round() / 1e4; // whole samples
    eprintln!(
        "stability limit {:.2} ms; delay {:.2} ms; ζ_eq without delay {zeta0:.4}",
        limit * 1e3,
        delay * 1e3
    );

    let (j, ev, _) = run("delay1", delay, "none");
    let fault = ev
        .lines()
        .find(|l| l.contains(" fault "))
        .unwrap_or_else(|| panic!("no fault event:\n{ev}"));
    eprintln!("{fault}");
    assert!(fault.contains("energy-growth"), "{fault}");
    let t_fault: f64 = fault.split_whitespace().next().unwrap().parse().unwrap();
    let cycles = (t_fault - 0.2) / t_m;
    assert!(cycles <= 5.0, "fault after {cycles:.2} cycles");
    assert_eq!(
        j["final_coil"], "off",
        "the safe state (off) is applied: {j:#}"
    );

    let (j, ev, _) = run("delay2", delay, "predictive");
    assert!(
        !ev.contains(" fault "),
        "predictive switching faulted:\n{ev}"
    );
    let zeta = j["residual"]["zeta_eq"].as_f64().unwrap();
    eprintln!(
        "predictive: ζ_eq {zeta:.4} = {:.0} % of the no-delay {zeta0:.4}",
        zeta / zeta0 * 100.0
    );
    assert!(zeta >= 0.8 * zeta0, "{zeta} vs {zeta0}");
}

#[test]
fn the_inverted_law_is_caught() {
    let mut rig = Rig::new("inverted");
    let cfg = rig.write("rigd.toml", "[residual]\nlaw = \"inverted\"\n");
    rig.rigd(&[
        "--config",
        cfg.to_str().unwrap(),
        "--arm",
        "--mode",
        "residual",
    ]);
    let j = plant_json(
        &mut rig,
        &[
            "--lockstep",
            "--pulse",
            "impulse",
            "--duration",
            "1",
            "--json",
        ],
    );
    let ev = events_text(&rig);
    assert!(ev.contains("energy-growth"), "{ev}");
    assert_eq!(j["final_coil"], "off");
}

#[test]
fn samples_stopping_commands_the_safe_state_within_the_timeout() {
    let mut rig = Rig::new("stall");
    rig.rigd(&["--arm", "--mode", "residual"]);
    let rec = rig.start_recorder("stall.mcap", &[]);
    // Real time: the plant stops publishing for 1 s at t = 0.5 s, then carries on.
    let j = plant_json(
        &mut rig,
        &[
            "--pulse",
            "impulse",
            "--duration",
            "1.5",
            "--fault",
            "stall@0.5+1.0",
            "--json",
        ],
    );
    stop_recorder(&mut rig, rec);
    let r = Recording::load(&rig.path("stall.mcap")).unwrap();
    let cmds: Vec<CoilCommand> = r.decoded();
    let samples: Vec<rig_protocol::AccelSample> = r.decoded();
    let timeout = cmds
        .iter()
        .find(|c| c.reason == CommandReason::SampleTimeout as u32)
        .expect("a sample-timeout command");
    let last_before = samples
        .iter()
        .filter(|s| s.publish_mono_ns < timeout.publish_mono_ns)
        .map(|s| s.publish_mono_ns)
        .max()
        .unwrap();
    let after = Pause::between(last_before, timeout.publish_mono_ns);
    eprintln!("safe state {after} after the last sample (timeout 50 ms)");
    // Never before the timeout; after it, rigd's share only (a freeze of the machine delays
    // rigd and the plant alike).
    assert!(
        after.ms >= 50.0 && after.share_ms() < 300.0,
        "safe state {after} after the last sample"
    );
    assert_eq!(timeout.state, 0, "safe = off");
    let ev = events_text(&rig);
    assert!(
        ev.contains("samples-stopped") && ev.contains("samples-resumed"),
        "{ev}"
    );
    // After the stall the loop carried on.
    assert!(
        j["commands_received"].as_u64().unwrap() + 100 > j["samples_sent"].as_u64().unwrap(),
        "{j:#}"
    );
}

#[test]
fn sigterm_and_sigint_command_the_safe_state_before_exit() {
    for (sig, name) in [(libc::SIGTERM, "sigterm"), (libc::SIGINT, "sigint")] {
        let mut rig = Rig::new(name);
        let d = rig.rigd(&["--arm", "--mode", "combined"]);
        let p = rig.plant(&[
            "--lockstep",
            "--pulse",
            "impulse",
            // Lock-step runs ahead of real time until the controller is lost; the rest of
            // the run goes at real time.
            "--duration",
            "5",
            "--controller-timeout",
            "1",
            "--json",
        ]);
        std::thread::sleep(Duration::from_millis(600));
        assert!(rig.proc(p).is_running(), "{}", rig.logs());
        rig.proc(d).signal(sig);
        let st = rig.wait(d, Duration::from_secs(10));
        assert!(st.success(), "rigd exit {st:?}: {}", rig.logs());
        let st = rig.wait(p, Duration::from_secs(60));
        assert!(st.success());
        let j = rig.proc(p).json();
        assert_eq!(j["shutdown_command_seen"], true, "{name}: {j:#}");
        assert_eq!(j["last_command_reason"], CommandReason::Shutdown as u32);
        assert_eq!(j["final_coil"], "off");
        assert!(
            rig.proc(d)
                .stderr_text()
                .contains("safe coil state commanded")
        );
    }
}

#[test]
fn a_panic_commands_the_safe_state() {
    let mut rig = Rig::new("panic");
    let name = rig.name.clone();
    let d = rig.spawn(
        "rigd",
        "rigd",
        &["--rig", &name, "--wait", "event", "--arm"],
        &[("RIGD_TEST_PANIC_AT_SEQ", "3000")],
    );
    rig.wait_for_rigd(d);
    let p = rig.plant(&[
        "--lockstep",
        "--pulse",
        "impulse",
        "--duration",
        "2",
        "--controller-timeout",
        "1",
        "--json",
    ]);
    let st = rig.wait(d, Duration::from_secs(20));
    assert_eq!(st.code(), Some(3), "{}", rig.logs());
    assert!(rig.proc(d).stderr_text().contains("panicked"));
    rig.wait(p, Duration::from_secs(30));
    let j = rig.proc(p).json();
    assert_eq!(j["shutdown_command_seen"], true, "{j:#}");
    assert_eq!(j["final_coil"], "off");
}

#[test]
fn a_second_rigd_on_the_same_rig_is_refused() {
    let mut rig = Rig::new("second");
    rig.rigd(&[]);
    let name = rig.name.clone();
    let i = rig.spawn("rigd2", "rigd", &["--rig", &name], &[]);
    let st = rig.wait(i, Duration::from_secs(15));
    assert!(!st.success());
    let err = rig.proc(i).stderr_text();
    assert!(err.contains("only one rigd may run per rig"), "{err}");
}

#[test]
fn a_bad_configuration_is_rejected_naming_the_key() {
    let mut rig = Rig::new("badcfg");
    let name = rig.name.clone();
    for (toml, needle) in [
        (
            "[residual]\nmin_dwell_s = 5.0\n",
            "residual.min_dwell_s = 5 is out of range: [0, 0.1] s",
        ),
        ("[residual]\nhysterisis = 0.1\n", "hysterisis"),
        ("[rig]\nk_off_npm = 2000.0\n", "rig.k_off_npm = 2000"),
        ("[timing]\nwait = \"sleep\"\n", "timing.wait"),
    ] {
        let cfg = rig.write("bad.toml", toml);
        let i = rig.spawn(
            "rigd-bad",
            "rigd",
            &["--rig", &name, "--config", cfg.to_str().unwrap()],
            &[],
        );
        let st = rig.wait(i, Duration::from_secs(10));
        assert_eq!(st.code(), Some(2));
        let err = rig.proc(i).stderr_text();
        assert!(err.contains(needle), "{err}");
    }
    // --print-config shows the effective configuration, which parses back.
    let out = run_bin("rigd", &["--print-config"]);
    let (stdout, _) = text(&out);
    assert!(
        out.status.success() && stdout.contains("preset = \"nylon-12v\""),
        "{stdout}"
    );
}

#[test]
fn real_time_by_default_and_what_the_thread_got_is_in_the_status() {
    // SAFETY: geteuid has no preconditions.
    let root = unsafe { libc::geteuid() } == 0;
    let throttled = rig_runtime::realtime::rt_runtime_us().is_some_and(|us| us >= 0);
    let rt = |rig: &Rig| -> serde_json::Value {
        let out = rig.rigctl(&["status", "--json"]);
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        v["realtime"].clone()
    };
    // The default (auto, asked for explicitly: the harness runs controllers with normal
    // scheduling otherwise): SCHED_FIFO and locked memory where permitted (root here), and
    // the status says so in words too.
    let mut rig = Rig::new("rtdefault");
    let i = rig.rigd(&["--realtime", "auto"]);
    let r = rt(&rig);
    let log = rig.proc(i).stderr_text();
    if root {
        assert_eq!(r["fifo"], true, "{r}\n{log}");
        assert_eq!(r["memory_locked"], true, "{r}");
        assert!(
            log.contains("RT: mlockall: ok; SCHED_FIFO priority 50: ok"),
            "{log}"
        );
        // The CPUs' wake-up latency is held while rigd runs (timing.cpu_latency_us = 0):
        // the device reads the request in force, the lowest anyone holds.
        assert_eq!(r["cpu_latency_held"], true, "{r}\n{log}");
        assert!(log.contains("CPU wake-up latency ≤ 0 µs: ok"), "{log}");
        let held = std::fs::read("/dev/cpu_dma_latency").unwrap();
        assert_eq!(i32::from_ne_bytes(held[..4].try_into().unwrap()), 0);
    } else {
        // Refused: rigd runs on and says why.
        assert_eq!(r["refused"], true, "{r}\n{log}");
        assert!(log.contains("refused"), "{log}");
    }
    let text = text(&rig.rigctl(&["status"])).0;
    assert!(text.contains("control thread: "), "{text}");
    drop(rig);

    // Off: nothing asked for, reported as such.
    let mut rig = Rig::new("rtoff");
    rig.rigd(&["--realtime", "off"]);
    let r = rt(&rig);
    assert_eq!(r["off"], true, "{r}");
    assert_eq!(r["fifo"], false, "{r}");
    drop(rig);

    // Busy-poll under RT throttling: never SCHED_FIFO (the throttling would stop the loop
    // 50 ms a second), the fix named; with realtime = require, rigd refuses to start.
    let mut rig = Rig::new("rtbusy");
    let i = rig.rigd(&["--wait", "busy", "--realtime", "auto"]);
    let r = rt(&rig);
    let log = rig.proc(i).stderr_text();
    if throttled {
        assert_eq!(r["fifo"], false, "{r}");
        assert_eq!(r["fifo_skipped_throttling"], true, "{r}");
        assert!(
            log.contains("sysctl kernel.sched_rt_runtime_us=-1"),
            "{log}"
        );
    } else if root {
        assert_eq!(r["fifo"], true, "{r}");
    }
    drop(rig);
    if throttled {
        let mut rig = Rig::new("rtrequire");
        let name = rig.name.clone();
        let i = rig.spawn(
            "rigd",
            "rigd",
            &["--rig", &name, "--wait", "busy", "--realtime", "require"],
            &[],
        );
        let st = rig.wait(i, Duration::from_secs(15));
        assert!(!st.success());
        let err = rig.proc(i).stderr_text();
        assert!(
            err.contains("timing.realtime = \"require\"") && err.contains("sched_rt_runtime_us"),
            "{err}"
        );
    }
}
