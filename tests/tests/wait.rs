//! rigd's anticipating wait (`timing.wait = "anticipate"`, docs/architecture.md, *Timing
//! rules*) through the real processes: in lock-step it decides exactly as the event wake-up
//! (nothing periodic to anticipate, every wait an event one), and in real time it takes
//! every sample of a source whose clock drifts, whose samples come with jitter, that stalls
//! and that restarts, in order, falling back to the event wake-up where the schedule
//! breaks, with the fallbacks in the status.

use std::time::Duration;

use rig_tests::{Rig, text};
use serde_json::Value;

/// rigd `--arm --mode residual` with `wait`, plant-sim lock-step with an impulse.
fn lockstep(name: &str, wait: &str) -> (Value, Value) {
    let mut rig = Rig::new(name);
    rig.rigd(&["--arm", "--mode", "residual", "--wait", wait]);
    let plant = rig.plant_json(
        &[
            "--lockstep",
            "--json",
            "--pulse",
            "impulse",
            "--duration",
            "1.5",
        ],
        Duration::from_secs(120),
    );
    let status = settled_status(&rig, plant["samples_sent"].as_u64().unwrap());
    (plant, status)
}

/// rigd's status once its 10 Hz status has counted `samples` (or after 5 s: the count it
/// reached then, for the assertion to show).
fn settled_status(rig: &Rig, samples: u64) -> Value {
    let mut s = Value::Null;
    rig_runtime::wait_until(Duration::from_secs(5), || {
        s = rig.status_json();
        s["samples"].as_u64() >= Some(samples)
    });
    s
}

#[test]
fn in_lock_step_the_anticipating_wait_decides_as_the_event_wake_up() {
    let (pe, se) = lockstep("wait-ls-event", "event");
    let (pa, sa) = lockstep("wait-ls-anticipate", "anticipate");
    // Lock-step is deterministic in sample time: the same samples, the same switches, the
    // same decay to the last digit.
    for key in ["samples_sent", "commands_received", "switch_count"] {
        assert_eq!(pe[key], pa[key], "{key}: event {pe:#}\nanticipate {pa:#}");
    }
    assert_eq!(pe["residual"]["zeta_eq"], pa["residual"]["zeta_eq"]);
    for s in [&se, &sa] {
        assert_eq!(s["lost_samples"], 0, "{s:#}");
        assert_eq!(s["rejected_samples"], 0, "{s:#}");
        assert_eq!(s["samples"], pe["samples_sent"], "{s:#}");
    }
    // Samples that come when the last command is answered have no period of their own: the
    // schedule never locks, so no wait expected a sample and none fell back.
    assert_eq!(sa["wait_fallbacks"], 0, "{sa:#}");
}

/// The counters of rigd's exit line "anticipating wait: N waits anticipated: M samples
/// caught polling, …".
fn exit_counters(log: &str) -> (u64, u64) {
    let line = log
        .lines()
        .find_map(|l| l.split_once("anticipating wait: ").map(|(_, r)| r))
        .unwrap_or_else(|| panic!("no anticipating-wait line in rigd's log:\n{log}"));
    let mut n = line
        .split(|c: char| !c.is_ascii_digit())
        .filter(|w| !w.is_empty())
        .map(|w| w.parse::<u64>().unwrap());
    (n.next().unwrap(), n.next().unwrap())
}

#[test]
fn the_anticipating_wait_takes_every_sample_of_a_drifting_jittery_stalling_restarting_source() {
    let mut rig = Rig::new("wait-rt");
    let d = rig.rigd(&["--arm", "--mode", "residual", "--wait", "anticipate"]);
    // 5 kHz real time, the source's clock 200 ppm fast against the PC's, every sample up to
    // 40 µs late (a fifth of the period), a 200 ms stall of the source at 1 s (its samples
    // stop: rigd's sample timeout makes the coils safe), taps every 0.8 s.
    let common = [
        "--json",
        "--rate",
        "5000",
        "--pulse",
        "impulse",
        "--repeat",
        "0.8",
        "--jitter-us",
        "40",
    ];
    let mut first = common.to_vec();
    first.extend_from_slice(&[
        "--speed",
        "1.0002",
        "--duration",
        "2.5",
        "--fault",
        "stall@1.0+0.2",
    ]);
    let p1 = rig.plant_json(&first, Duration::from_secs(60));
    // The source restarts (a new session, its seq from 0), its clock now 200 ppm slow.
    let mut second = common.to_vec();
    second.extend_from_slice(&["--speed", "0.9998", "--duration", "1.5", "--seed", "9"]);
    let p2 = rig.plant_json(&second, Duration::from_secs(60));
    let sent = |p: &Value| p["samples_sent"].as_u64().unwrap();
    let status = settled_status(&rig, sent(&p1) + sent(&p2));
    let events = text(&rig.rigctl(&["events"])).0;
    // Every sample taken, none lost, none out of order (the intake rejects a sample older
    // than the last), every one answered (the last one's command may be in flight when a
    // run ends).
    assert_eq!(
        status["samples"].as_u64().unwrap(),
        sent(&p1) + sent(&p2),
        "{status:#}\n{events}"
    );
    assert_eq!(status["lost_samples"], 0, "{status:#}\n{events}");
    assert_eq!(status["rejected_samples"], 0, "{status:#}\n{events}");
    for p in [&p1, &p2] {
        let answered = p["commands_received"].as_u64().unwrap();
        assert!(
            answered + 1 >= sent(p),
            "{} of {} answered: {p:#}",
            answered,
            sent(p)
        );
    }
    // The stall and the restart broke the schedule: waits that expected a sample fell back
    // to the event wake-up, and the status counts them.
    let fallbacks = status["wait_fallbacks"].as_u64().unwrap();
    assert!(fallbacks >= 2, "{fallbacks} fallbacks: {status:#}");
    // Between the breaks the schedule was learnt and samples were caught by polling.
    rig.proc(d).signal(libc::SIGTERM);
    rig.wait(d, Duration::from_secs(10));
    let log = rig.proc(d).stderr_text();
    let (anticipated, caught) = exit_counters(&log);
    eprintln!(
        "samples {}, {fallbacks} fallbacks, {anticipated} waits anticipated, {caught} caught",
        status["samples"]
    );
    assert!(anticipated > 0 && caught > 0, "{log}");
}
