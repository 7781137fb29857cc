//! rigctl against a running rigd and plant-sim: every command's effect and error messages,
//! the plain monitor, events.

use std::time::{Duration, Instant};

use rig_tests::{Rig, run_bin, text};

fn ok(rig: &Rig, args: &[&str]) -> String {
    let out = rig.rigctl(args);
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "rigctl {args:?} failed: {stderr}");
    stdout
}

fn refused(rig: &Rig, args: &[&str]) -> String {
    let out = rig.rigctl(args);
    let (_, stderr) = text(&out);
    assert!(
        !out.status.success(),
        "rigctl {args:?} should have been refused"
    );
    stderr
}

fn status(rig: &Rig) -> serde_json::Value {
    serde_json::from_str(&ok(rig, &["status", "--json"])).unwrap()
}

#[test]
fn commands_change_the_controller_and_explain_refusals() {
    let mut rig = Rig::new("commands");
    // Not running yet: a clear message, not a hang.
    let e = refused(&rig, &["status"]);
    assert!(e.contains("rigd is not running"), "{e}");
    let e = refused(&rig, &["arm"]);
    assert!(e.contains("rigd is not running"), "{e}");

    rig.rigd(&[]);
    let s = status(&rig);
    assert_eq!(s["stage"], "idle");
    assert_eq!(s["mode"], "combined");
    assert!(s["delay_limit_s"].as_f64().unwrap() > 0.005);
    assert!(ok(&rig, &["status"]).contains("stage idle"));

    assert!(ok(&rig, &["arm"]).contains("armed"));
    assert_eq!(status(&rig)["stage"], "armed");
    assert!(ok(&rig, &["mode", "passive-on"]).contains("mode passive-on"));
    let s = status(&rig);
    assert_eq!(
        (s["stage"].as_str(), s["coil"].as_str()),
        (Some("passive"), Some("on"))
    );
    let e = refused(&rig, &["arm"]);
    assert!(e.contains("not-allowed") && e.contains("passive"), "{e}");
    assert!(ok(&rig, &["mode", "passive-off"]).contains("passive-off"));
    assert_eq!(status(&rig)["coil"], "off");
    let e = refused(&rig, &["mode", "sideways"]);
    assert!(e.contains("use combined, shock, residual"), "{e}");
    ok(&rig, &["mode", "combined"]);
    assert_eq!(status(&rig)["stage"], "armed", "still armed from before");

    assert!(ok(&rig, &["set", "residual.hysteresis=0.03"]).contains("applied"));
    assert!(ok(&rig, &["get", "residual.hysteresis"]).contains("= 0.03"));
    assert!(ok(&rig, &["set", "residual.law=accel-vel"]).contains("applied"));
    assert!(ok(&rig, &["get", "residual.law"]).contains("= 1"));
    let e = refused(&rig, &["set", "residual.min_dwell_s=5"]);
    assert!(
        e.contains("residual.min_dwell_s = 5 is out of range: [0, 0.1] s"),
        "{e}"
    );
    let e = refused(&rig, &["set", "residual.colour=3"]);
    assert!(
        e.contains("unknown parameter") && e.contains("residual.colour"),
        "{e}"
    );
    let e = refused(&rig, &["set", "residual.hysteresis"]);
    assert!(e.contains("KEY=VALUE"), "{e}");
    let e = refused(&rig, &["set", "residual.hysteresis=lots"]);
    assert!(e.contains("must be a number"), "{e}");
    let e = refused(&rig, &["reset"]);
    assert!(e.contains("no fault is latched"), "{e}");

    assert!(ok(&rig, &["disarm"]).contains("disarmed"));
    assert_eq!(status(&rig)["stage"], "idle");

    // The history of what happened, for a client that connects late.
    let ev = ok(&rig, &["events"]);
    for needle in ["armed", "mode passive-on", "parameters changed", "disarmed"] {
        assert!(ev.contains(needle), "events lack {needle:?}:\n{ev}");
    }
}

#[test]
fn parameters_and_modes_are_refused_while_a_shock_is_handled() {
    let mut rig = Rig::new("busy");
    rig.rigd(&["--arm", "--mode", "residual"]);
    // Lock-step with a 3 s stall inside the residual stage: the controller stays in it.
    let p = rig.plant(&[
        "--lockstep",
        "--pulse",
        "impulse",
        "--duration",
        "1",
        "--fault",
        "stall@0.3+3",
        "--json",
    ]);
    let start = Instant::now();
    while status(&rig)["stage"] != "residual" {
        assert!(
            start.elapsed() < Duration::from_secs(10),
            "never reached the residual stage: {}",
            rig.logs()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let e = refused(&rig, &["set", "residual.hysteresis=0.05"]);
    assert!(
        e.contains("busy") && e.contains("shock is being handled"),
        "{e}"
    );
    let e = refused(&rig, &["mode", "passive-on"]);
    assert!(e.contains("busy"), "{e}");
    rig.wait(p, Duration::from_secs(30));
    // After it settled, the same change is accepted.
    let start = Instant::now();
    while status(&rig)["stage"] == "residual" {
        assert!(start.elapsed() < Duration::from_secs(10));
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(ok(&rig, &["set", "residual.hysteresis=0.05"]).contains("applied"));
}

#[test]
fn plain_monitor_prints_one_line_per_interval() {
    let mut rig = Rig::new("monitor");
    rig.rigd(&["--arm"]);
    let name = rig.name.clone();
    let m = rig.spawn(
        "monitor",
        "rigctl",
        &[
            "monitor",
            "--rig",
            &name,
            "--plain",
            "--interval",
            "0.5",
            "--duration",
            "2.2",
        ],
        &[],
    );
    rig.plant(&[
        "--pulse",
        "versed-sine",
        "--tau-hat",
        "0.44",
        "--duration",
        "2.5",
    ]);
    rig.wait(m, Duration::from_secs(20));
    let out = rig.proc(m).stdout_text();
    let lines: Vec<&str> = out.lines().collect();
    assert!(lines.len() >= 3, "{out}");
    for l in &lines {
        assert!(
            l.contains("stage=") && l.contains("rate=") && l.contains("lost="),
            "{l}"
        );
    }
    // Samples were flowing at the plant's 10 kHz for at least one interval.
    assert!(
        lines
            .iter()
            .any(|l| l.contains("rate=99") || l.contains("rate=100")),
        "{out}"
    );
}

#[test]
fn help_is_helpful() {
    for (bin, needle) in [
        ("rigctl", "monitor"),
        ("rigd", "--config"),
        ("plant-sim", "sweep"),
    ] {
        let out = run_bin(bin, &["--help"]);
        let (stdout, _) = text(&out);
        assert!(
            out.status.success() && stdout.contains(needle),
            "{bin}: {stdout}"
        );
    }
}
