//! The coil thermal guard end to end: rigd in passive-on (coils held on) with a
//! 2 s thermal time constant at 18 V, plant-sim as the source in real time. The warning
//! alarm and the thermal fault come at the sample times the first-order model predicts
//! (±10 %), the coils go off at the plant although `safety.safe_coil = "on"`, `rigctl
//! status --json` shows the fault, and `rigctl reset` is refused while the windings are
//! above the warning and accepted once they cooled.

use std::time::Duration;

use rig_tests::{Rig, text};
use serde_json::Value;

const CONFIG: &str = "[coil]\nsupply_v = 18.0\nthermal_time_constant_s = 2.0\n\
                      [safety]\nsafe_coil = \"on\"\n[control]\nmode = \"passive-on\"\n";

/// The first-order model of one winding held on from 25 °C: R_th 6 K/W (the default),
/// P = 18²/18.82 W, τ 2 s; the time to reach `c`, t = −τ ln(1 − (T − T_a)/(R_th P)), s.
fn model_time_s(c: f64) -> f64 {
    let rise = 6.0 * 18.0 * 18.0 / 18.82;
    -2.0 * (1.0 - (c - 25.0) / rise).ln()
}

/// The sample time of the first event line containing `what`, s (`rigctl events` prints
/// it first).
fn event_time(events: &str, what: &str) -> Option<f64> {
    let line = events.lines().find(|l| l.contains(what))?;
    line.split_whitespace().next()?.parse().ok()
}

fn status(rig: &Rig) -> Value {
    let out = rig.rigctl(&["status", "--json"]);
    assert!(out.status.success(), "{:?}", text(&out));
    serde_json::from_slice(&out.stdout).unwrap()
}

/// `rigctl status --json` says this fault, coil state and thermal state; the temperature.
fn expect_status(rig: &Rig, [fault, coil, thermal]: [&str; 3]) -> f64 {
    eprintln!("{}", text(&rig.rigctl(&["status"])).0);
    let s = status(rig);
    let got = [&s["fault"], &s["coil"], &s["thermal"]["state"]].map(|v| v.as_str());
    assert_eq!(got, [Some(fault), Some(coil), Some(thermal)], "{s}");
    s["thermal"]["temperature_c"].as_f64().unwrap()
}

/// Runs the plant at rest (no pulse) for `seconds` of sample time; its summary.
fn plant(rig: &mut Rig, seconds: &str) -> Value {
    let i = rig.plant(&[
        "--pulse",
        "none",
        "--rate",
        "5000",
        "--duration",
        seconds,
        "--json",
    ]);
    let st = rig.wait(i, Duration::from_secs(30));
    assert!(st.success(), "plant failed: {}", rig.logs());
    rig.proc(i).json()
}

#[test]
fn held_on_coils_warn_and_fault_at_the_model_times_and_reset_waits_until_cooled() {
    let mut rig = Rig::new("thermal_guard");
    let cfg_path = rig.write("rigd.toml", CONFIG);
    let (warn_s, max_s) = (model_time_s(90.0), model_time_s(105.0));
    // A fresh rig's coils are at the ambient temperature (else rigd assumes them hot).
    rig.rigd(&["--config", cfg_path.to_str().unwrap(), "--coils-at-ambient"]);

    // 3.3 s of sample time: the fault (model: 2.98 s) and a little cooling, not below 90 °C.
    let p = plant(&mut rig, "3.3");
    let events = text(&rig.rigctl(&["events", "--alarms"])).0;
    eprintln!("{events}");
    let tw = event_time(&events, "above the warning").expect("the warning alarm");
    let tf = event_time(&events, "thermal: coil winding").expect("the thermal fault");
    eprintln!(
        "warning at {tw:.4} s (model {warn_s:.4} s), fault at {tf:.4} s (model {max_s:.4} s)"
    );
    assert!((tw / warn_s - 1.0).abs() < 0.1, "{tw} vs {warn_s}");
    assert!((tf / max_s - 1.0).abs() < 0.1, "{tf} vs {max_s}");

    // At the plant: the coils went off once and stayed off (the watchdog's safe state and
    // the configured safe state are "on"; the thermal fault overrides it).
    let tr = p["coil_transitions_mono_ns"].as_array().unwrap();
    let last = tr.last().expect("a coil transition");
    assert_eq!(last[1].as_bool(), Some(false), "{tr:?}");

    let hot = expect_status(&rig, ["thermal", "off", "maximum"]);
    assert!(hot > 90.0 && hot < 105.0, "{hot}");

    let refused = rig.rigctl(&["reset"]);
    let (out, err) = text(&refused);
    eprintln!("reset while hot: {out}{err}");
    assert!(!refused.status.success());
    assert!(
        format!("{out}{err}").contains("above the warning 90 °C: wait until they cool"),
        "{out}{err}"
    );

    // 1 s of samples with the coils off: 25 + 75 e^(−0.5) ≈ 70 °C, below the warning.
    plant(&mut rig, "1.0");
    let cool = status(&rig)["thermal"]["temperature_c"].as_f64().unwrap();
    assert!(cool < 90.0, "{cool}");
    let accepted = rig.rigctl(&["reset"]);
    assert!(accepted.status.success(), "{:?}", text(&accepted));
    expect_status(&rig, ["none", "on", "normal"]);
}
