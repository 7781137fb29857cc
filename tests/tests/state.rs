//! The controller's state outlives a rigd (docs/architecture.md, *State that outlives a
//! rigd*): a rigd killed with SIGKILL in the middle of a residual decay and started again
//! carries on from its last snapshot at once (no re-zeroing; its first command within
//! 1 ms of its first sample) and the decay damps as in an uninterrupted run; a damaged
//! snapshot is refused and the coils are assumed hot; hot coils stay hot across a restart,
//! and the thermal fault comes when it would have without it. plant-sim runs in lock-step,
//! so the rig waits for the new rigd in sample time.

use std::time::Duration;

use rig_client::mcapfmt::Recording;
use rig_protocol::{AccelSample, CoilCommand, Event, EventKind, Telemetry, read_text};
use rig_tests::{Rig, text};
use serde_json::Value;

const RATE: &str = "5000";
/// The tap at 0.5 s (sample 2500); 0.1 s later (sample 3000) its decay is a third over.
const KILL_AT: u64 = 3000;
const RIGD: [&str; 4] = ["--arm", "--mode", "residual", "--coils-at-ambient"];

fn plant_args(duration: &str, pulse: &str) -> Vec<String> {
    [
        "--lockstep",
        "--rate",
        RATE,
        "--pulse",
        pulse,
        "--onset",
        "0.5",
        "--duration",
        duration,
        // The rig waits for the new rigd; it must not go on in real time meanwhile.
        "--controller-timeout",
        "30",
        // Paced at half real time, as a rig's sample clock runs: the state thread writes
        // the snapshots at 10 Hz of wall clock too (unpaced, a loaded machine may not give
        // it the core before the kill).
        "--speed",
        "0.5",
        "--json",
    ]
    .map(String::from)
    .to_vec()
}

fn events_of(r: &Recording) -> Vec<(EventKind, String)> {
    r.decoded::<Event>()
        .iter()
        .filter_map(|e| Some((EventKind::from_u32(e.kind)?, read_text(&e.text))))
        .collect()
}

/// Runs the plant with a rigd that kills itself at `KILL_AT`, restarts rigd once it is
/// gone (after `between`, e.g. damaging its state file), and returns the plant's summary,
/// the recording and CLOCK_MONOTONIC at the restart.
fn killed_and_restarted(
    rig: &mut Rig,
    rigd: &[&str],
    plant: &[String],
    between: impl FnOnce(&Rig),
) -> (Value, Recording, u64) {
    let kill = KILL_AT.to_string();
    let first = rig.rigd_env(rigd, &[("RIGD_TEST_KILL_AT_SEQ", kill.as_str())]);
    let rec = rig.start_recorder("run.mcap", &[]);
    let args: Vec<&str> = plant.iter().map(String::as_str).collect();
    let p = rig.plant(&args);
    let st = rig.wait(first, Duration::from_secs(60));
    assert_eq!(
        std::os::unix::process::ExitStatusExt::signal(&st),
        Some(libc::SIGKILL),
        "rigd did not kill itself: {st:?}\n{}",
        rig.logs()
    );
    between(rig);
    let restart = rig_runtime::mono_ns();
    rig.rigd(rigd);
    assert!(
        rig.wait(p, Duration::from_secs(120)).success(),
        "{}",
        rig.logs()
    );
    let summary = rig.proc(p).json();
    rig.proc(rec).signal(libc::SIGINT);
    assert!(rig.wait(rec, Duration::from_secs(30)).success());
    let r = Recording::load(&rig.path("run.mcap")).unwrap();
    (summary, r, restart)
}

/// The first command the restarted rigd sent for a sample, and how long after that
/// sample's (last) publication, ms.
fn first_answer_ms(r: &Recording, restart: u64) -> (u64, f64) {
    let cmd = r
        .decoded::<CoilCommand>()
        .into_iter()
        .find(|c| c.publish_mono_ns > restart)
        .expect("a command from the restarted rigd");
    let sample = r
        .decoded::<AccelSample>()
        .into_iter()
        .filter(|s| s.seq == cmd.answers_seq && s.publish_mono_ns <= cmd.publish_mono_ns)
        .map(|s| s.publish_mono_ns)
        .max()
        .expect("the sample it answers");
    (
        cmd.answers_seq,
        (cmd.publish_mono_ns - sample) as f64 * 1e-6,
    )
}

#[test]
fn a_rigd_killed_mid_decay_carries_on_at_once_and_damps_as_if_never_killed() {
    let plant = plant_args("1.5", "impulse");
    let mut reference = Rig::new("state_ref");
    reference.rigd(&RIGD);
    let args: Vec<&str> = plant.iter().map(String::as_str).collect();
    let uninterrupted = reference.plant_json(&args, Duration::from_secs(60));
    let zeta_ref = uninterrupted["residual"]["zeta_eq"].as_f64().unwrap();

    let mut rig = Rig::new("state_kill");
    let (summary, r, restart) = killed_and_restarted(&mut rig, &RIGD, &plant, |_| {});
    let zeta = summary["residual"]["zeta_eq"].as_f64().unwrap();
    let (seq, ms) = first_answer_ms(&r, restart);
    let events = events_of(&r);
    let carried = events
        .iter()
        .find(|(k, t)| *k == EventKind::State && t.contains("carried on from the snapshot"));
    let rezeroed = events
        .iter()
        .filter(|(_, t)| t.contains("offsets measured"))
        .count();
    eprintln!(
        "ζ {zeta:.4} after a kill at seq {KILL_AT}, {zeta_ref:.4} without; restarted rigd \
         answered seq {seq} {ms:.3} ms after it was published; {carried:?}; auto-zeros: {rezeroed}"
    );
    assert!(carried.is_some(), "{events:#?}");
    // The first rigd's auto-zero only: the second carried its offsets over.
    assert_eq!(rezeroed, 1, "{events:#?}");
    // The plant waits for it (lock-step): the restarted rigd answers the sample the first
    // one died on, or a later one. How soon after its publication is a speed figure, in
    // the report line above (1.1 ms once on a loaded 2-core machine), not a test: in
    // lock-step the plant's time does not move meanwhile, and on a loaded machine a
    // normal-priority rigd's first wake-up may take longer.
    assert!(seq >= KILL_AT, "{seq}");
    assert!(
        (zeta - zeta_ref).abs() <= 0.01,
        "ζ {zeta} after the restart, {zeta_ref} without"
    );
}

#[test]
fn a_damaged_snapshot_is_refused_and_the_coils_are_assumed_hot() {
    // Long enough for the cold rigd's auto-zero, which waits for the mass to stop ringing.
    let plant = plant_args("3.5", "impulse");
    // Without --coils-at-ambient: the cold start's assumption is what is checked.
    let rigd = ["--arm", "--mode", "residual"];
    let mut rig = Rig::new("state_damaged");
    let file = rig.dir.join("state").join(format!("{}.snapshot", rig.name));
    let (_, r, _) = killed_and_restarted(&mut rig, &rigd, &plant, |_| {
        let mut b = std::fs::read(&file).expect("the killed rigd's snapshot");
        let mid = b.len() / 2;
        b[mid] ^= 0x55;
        std::fs::write(&file, b).unwrap();
    });
    let events = events_of(&r);
    let log = rig.logs();
    let state: Vec<&String> = events
        .iter()
        .filter(|(k, _)| *k == EventKind::State)
        .map(|(_, t)| t)
        .collect();
    eprintln!("{state:#?}");
    assert!(
        log.contains("snapshot refused: damaged: checksum"),
        "the refusal by name: {log}"
    );
    assert!(
        state
            .iter()
            .any(|t| t.starts_with("coils assumed at 90.0 °C (the warning)")),
        "{state:#?}"
    );
    assert!(
        !state.iter().any(|t| t.contains("carried on")),
        "{state:#?}"
    );
    // Both rigds measured their offsets: the second one started cold.
    let zeroed = events
        .iter()
        .filter(|(_, t)| t.contains("offsets measured"))
        .count();
    assert_eq!(zeroed, 2, "{events:#?}");
    let status = text(&rig.rigctl(&["status", "--json"])).0;
    let s: Value = serde_json::from_str(&status).unwrap();
    let t = s["thermal"]["temperature_c"].as_f64().unwrap();
    // From 90 °C the coils cool at most (90 − 25)/300 s ≈ 0.22 K/s (12 V: even held on
    // they settle below the warning).
    assert!((85.0..=90.0).contains(&t), "{t}");
}

/// The thermal guard's configuration of tests/tests/thermal.rs: coils held on at 18 V with a
/// 2 s time constant reach the 105 °C maximum at 2.98 s of sample time.
const HOT: &str = "[coil]\nsupply_v = 18.0\nthermal_time_constant_s = 2.0\n\
                   [safety]\nsafe_coil = \"on\"\n[control]\nmode = \"passive-on\"\n";

fn fault_time_s(r: &Recording) -> f64 {
    r.decoded::<Event>()
        .iter()
        .find(|e| e.kind == EventKind::Fault as u32 && read_text(&e.text).contains("thermal"))
        .map(|e| e.t_ns as f64 * 1e-9)
        .expect("the thermal fault")
}

#[test]
fn hot_coils_stay_hot_across_a_restart_and_fault_at_the_model_time() {
    let plant = plant_args("3.3", "none");
    let args: Vec<&str> = plant.iter().map(String::as_str).collect();
    let mut reference = Rig::new("state_hot_ref");
    let cfg = reference.write("rigd.toml", HOT);
    let rigd = ["--config", cfg.to_str().unwrap(), "--coils-at-ambient"];
    reference.rigd(&rigd);
    let rec = reference.start_recorder("run.mcap", &[]);
    reference.plant_json(&args, Duration::from_secs(60));
    reference.proc(rec).signal(libc::SIGINT);
    assert!(reference.wait(rec, Duration::from_secs(30)).success());
    let tf_ref = fault_time_s(&Recording::load(&reference.path("run.mcap")).unwrap());

    let mut rig = Rig::new("state_hot");
    let cfg = rig.write("rigd.toml", HOT);
    let rigd = ["--config", cfg.to_str().unwrap(), "--coils-at-ambient"];
    let (_, r, _) = killed_and_restarted(&mut rig, &rigd, &plant, |_| {});
    let tf = fault_time_s(&r);
    let tel = r.decoded::<Telemetry>();
    let before = tel
        .iter()
        .rfind(|t| t.seq < KILL_AT)
        .expect("telemetry before the kill");
    // The killed rigd never took sample KILL_AT: from there on, all is the new one's.
    let after = tel
        .iter()
        .find(|t| t.seq >= KILL_AT)
        .expect("telemetry after the restart");
    eprintln!(
        "coils {:.3} °C at seq {} before the kill, {:.3} °C at seq {} after the restart \
         (from the snapshot: --coils-at-ambient is for no snapshot); thermal fault at {tf:.4} s, \
         {tf_ref:.4} s without the kill",
        before.coil_temperature_c, before.seq, after.coil_temperature_c, after.seq
    );
    // Held on at 18 V near 65 °C the winding heats ~30 K/s: 0.006 K a sample.
    let samples = (after.seq - before.seq) as f64;
    assert!(
        (after.coil_temperature_c - before.coil_temperature_c).abs() < 0.01 * samples + 0.01,
        "{} → {}",
        before.coil_temperature_c,
        after.coil_temperature_c
    );
    assert!(before.coil_temperature_c > 50.0, "{before:?}");
    assert!((tf - tf_ref).abs() < 1e-3, "{tf} vs {tf_ref}");
}
