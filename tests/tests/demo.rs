//! The README's first command, `cargo run --release -- demo`: the rig-demo binary with the
//! word `demo`, off a terminal (lock-step), as JSON. The switching must do what chapter 6
//! says it does on this pulse, through rigd's real threads and shared memory.

use std::time::Duration;

use rig_tests::{run_bin, text, witness};

/// A stop of the machine this long inside the run can have outlasted rigd's 50 ms sample
/// timeout (the demo is lock-step in sample time, the timeout is wall time): the safe state
/// then switched the passive rig's coils off and on again, the machine's doing.
const INCONCLUSIVE_FREEZE_MS: f64 = 30.0;

/// The demo's JSON: run again (twice at most) when its passive rig switched while the
/// machine stood still for the sample timeout, which is no fault of the demo's.
fn demo_json() -> serde_json::Value {
    for attempt in 0..3 {
        let from = rig_runtime::mono_ns();
        let out = run_bin("rig-demo", &["demo", "--json", "--duration", "1.5"]);
        let (stdout, stderr) = text(&out);
        assert!(out.status.success(), "rig-demo failed: {stderr}");
        let v: serde_json::Value = serde_json::from_str(&stdout).expect("demo JSON");
        let to = rig_runtime::mono_ns();
        witness().catch_up(to, Duration::from_secs(2));
        let frozen = witness().summary(from, to);
        let switched = v["passive"]["switch_count"].as_u64() != Some(0);
        if !switched || attempt == 2 || frozen.max_ms < INCONCLUSIVE_FREEZE_MS {
            return v;
        }
        eprintln!(
            "the passive rig switched while the machine stood still ({}): repeating",
            frozen.describe()
        );
    }
    unreachable!("the third attempt returns")
}

#[test]
fn the_demo_reproduces_the_thesis_comparison() {
    let v = demo_json();
    let get = |run: &str, a: &str, b: &str| v[run][a][b].as_f64().unwrap();
    // Passive rig: the wires' own damping (Table 5.1, nylon 12 V: ζ_on = 0.045).
    let z_passive = get("passive", "residual", "zeta_eq");
    assert!((0.035..0.06).contains(&z_passive), "passive ζ {z_passive}");
    // The on-off law: 0.150 predicted (6.4 with σ = 0.484), 0.134 measured (Table 6.3).
    let z_combined = get("combined", "residual", "zeta_eq");
    assert!(
        (0.12..0.16).contains(&z_combined),
        "combined ζ {z_combined}"
    );
    // The shock stage: 61 % less acceleration during the pulse predicted, 53 % measured
    // (Table 6.1); the simulated rig with sensor noise and delay gives about 60 %.
    let during = |run| get(run, "during_pulse", "abs_accel_mps2");
    let reduction = 1.0 - during("combined") / during("passive");
    assert!(reduction > 0.45, "during-pulse reduction {reduction}");
    assert_eq!(v["passive"]["switch_count"].as_u64(), Some(0));
    assert!(v["combined"]["switch_count"].as_u64().unwrap() > 5);
}

#[test]
fn the_demo_refuses_bad_options_clearly() {
    let out = run_bin("rig-demo", &["demo", "--pulse", "square-wave"]);
    let (_, stderr) = text(&out);
    assert!(!out.status.success());
    assert!(stderr.contains("square-wave"), "{stderr}");
}
