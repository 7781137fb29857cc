//! `rigctl replay`: a real-time recording (a shock, lost samples, a source stall, an invalid
//! sample, and a stall of rigd's own loop after which it skipped the samples that came too
//! old, as it does when the machine stands still) replayed through a fresh rigd gives rigd's
//! recorded commands bit for bit; with a changed threshold the report shows where and how the
//! decisions differ.

use std::time::Duration;

use rig_tests::{Rig, text};
use serde_json::Value;

#[test]
fn a_recorded_real_time_run_replays_bit_for_bit_and_a_changed_threshold_shows() {
    let mut rig = Rig::new("replayrec");
    // The control thread holds 80 ms at sample 12 000 (1.2 s): what waits behind it past the
    // 50 ms sample timeout (~300 samples at 10 kHz; the queue holds 4096) is skipped, the
    // same as after a freeze of the machine, which a real-time run may meet too.
    rig.rigd_env(&[], &[("RIGD_TEST_STALL_AT_SEQ", "12000:80")]);
    assert!(rig.rigctl(&["arm"]).status.success());
    let rec = rig.start_recorder("run.mcap", &["--duration", "6"]);
    let p = rig.plant(&[
        "--pulse",
        "versed-sine",
        "--onset",
        "0.5",
        "--duration",
        "4",
        // 100 samples lost, a 200 ms silence of the source (rigd's 50 ms sample timeout
        // fires), one NaN sample.
        "--fault",
        "drop@2.0+0.01",
        "--fault",
        "stall@2.6+0.2",
        "--fault",
        "nan@3.2",
        "--json",
    ]);
    assert!(
        rig.wait(p, Duration::from_secs(60)).success(),
        "{}",
        rig.logs()
    );
    assert!(
        rig.wait(rec, Duration::from_secs(30)).success(),
        "{}",
        rig.logs()
    );
    let summary = rig.proc(rec).json();
    assert_eq!(summary["recorder_gaps"], 0, "{summary:#}");
    let file = rig.path("run.mcap");
    let file = file.to_str().unwrap();

    // The recorded rigd is gone: a new one may take its place.
    let first = 0;
    rig.proc(first).signal(libc::SIGTERM);
    rig.wait(first, Duration::from_secs(10));

    // A fresh rigd, same configuration: every answer the same.
    let (ok, r) = replay_into(&mut rig, file, None, &[]);
    eprintln!("same configuration: {r:#}");
    assert!(ok, "{r:#}");
    let samples = r["samples"].as_u64().unwrap();
    assert!(samples > 20_000 && samples == 40_000 - 100, "{r:#}");
    assert_eq!(r["mismatches"], 0, "{r:#}");
    assert_eq!(r["unanswered"], 0, "{r:#}");
    // The recorded rigd skipped what came too old after its stall (and after any freeze of
    // the machine); the replay skipped the same, and compared every other sample.
    let skipped = r["skipped_samples"].as_u64().unwrap();
    assert!(skipped >= 250, "{r:#}");
    assert_eq!(r["compared"].as_u64().unwrap(), samples - skipped, "{r:#}");
    assert_eq!(r["recording_gaps"], 100, "{r:#}");
    // rigd saw the same gaps and the same silence.
    assert_eq!(
        r["lost_samples"]["recorded"], r["lost_samples"]["replayed"],
        "{r:#}"
    );
    assert!(r["sample_stops"].as_u64().unwrap() >= 1, "{r:#}");
    let sw = &r["switching"]["recorded"];
    assert!(
        sw["switches"].as_u64().unwrap() >= 4 && sw["shocks"] == 1,
        "{r:#}"
    );
    assert_eq!(
        r["switching"]["recorded"], r["switching"]["replayed"],
        "{r:#}"
    );

    // A wider hysteresis band: the residual law switches at other samples.
    let (ok, r) = replay_into(&mut rig, file, Some("residual.hysteresis=0.2"), &[]);
    eprintln!("residual.hysteresis=0.2: {r:#}");
    assert!(!ok, "--check exits 1 on mismatches");
    assert!(r["mismatches"].as_u64().unwrap() > 0, "{r:#}");
    let m = &r["first_mismatch"];
    assert_ne!(m["recorded"]["state"], m["replayed"]["state"], "{r:#}");
    assert_eq!(m["recorded"]["reason"], "law", "{r:#}");
}

/// Starts `rigctl record` into `file` once `rigd`'s status says `stage` (polled), for the
/// rest of the run; returns its index.
fn record_from(rig: &mut Rig, file: &str, stage: Option<&str>) -> usize {
    if let Some(want) = stage {
        let t0 = std::time::Instant::now();
        while rig.status_json()["stage"].as_str() != Some(want) {
            assert!(
                t0.elapsed() < Duration::from_secs(60),
                "rigd never reached stage {want}: {}",
                rig.logs()
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    }
    rig.start_recorder(file, &[])
}

/// Replays `file` into a fresh rigd on `rig` (`set`: a parameter changed first; `extra`:
/// replay options); the exit status and the JSON report.
fn replay_into(rig: &mut Rig, file: &str, set: Option<&str>, extra: &[&str]) -> (bool, Value) {
    let d = rig.rigd(&["--state-dir", "none"]);
    assert!(rig.rigctl(&["arm"]).status.success());
    if let Some(a) = set {
        let out = rig.rigctl(&["set", a]);
        assert!(out.status.success(), "{}", text(&out).1);
    }
    let mut args = vec!["replay", file, "--check", "--json"];
    args.extend_from_slice(extra);
    let out = rig.rigctl(&args);
    rig.proc(d).signal(libc::SIGTERM);
    rig.wait(d, Duration::from_secs(10));
    let (stdout, stderr) = text(&out);
    eprintln!("{stderr}");
    let report: Value =
        serde_json::from_str(&stdout).unwrap_or_else(|e| panic!("{e}: {stdout}\n{stderr}"));
    (out.status.success(), report)
}

#[test]
fn recordings_begun_at_any_point_of_a_session_replay_bit_for_bit_from_their_snapshots() {
    let mut rig = Rig::new("replaymid");
    rig.rigd(&["--arm"]);
    // Lock-step paced at 0.15 of real time, so that the recorders start where they are
    // meant to: in the auto-zero, inside the shock stage (a 0.1 s half-sine of 2 g is 0.67 s
    // of wall clock), inside the residual decay. The shock at 0.25 s, 10
    // samples lost at 1.5 s, a 200 ms silence of the source at 2.0 s (rigd's sample timeout
    // fires).
    let p = rig.plant(&[
        "--lockstep",
        "--speed",
        "0.15",
        "--pulse",
        "half-sine",
        "--tau",
        "0.1",
        "--amplitude",
        "20",
        "--onset",
        "0.25",
        "--duration",
        "3.5",
        "--noise",
        "0.004",
        "--fault",
        "drop@1.5+0.001",
        "--fault",
        "stall@2.0+0.2",
        "--json",
    ]);
    let early = record_from(&mut rig, "early.mcap", Some("armed"));
    let shock = record_from(&mut rig, "shock.mcap", Some("shock"));
    let residual = record_from(&mut rig, "residual.mcap", Some("residual"));
    assert!(
        rig.wait(p, Duration::from_secs(120)).success(),
        "{}",
        rig.logs()
    );
    for r in [early, shock, residual] {
        rig.proc(r).signal(libc::SIGINT);
        assert!(rig.wait(r, Duration::from_secs(30)).success());
    }
    rig.proc(0).signal(libc::SIGTERM);
    rig.wait(0, Duration::from_secs(10));

    for (file, stage) in [
        ("early.mcap", ["idle", "armed"]),
        ("shock.mcap", ["shock", "shock"]),
        ("residual.mcap", ["residual", "residual"]),
    ] {
        let path = rig.path(file);
        let (ok, r) = replay_into(&mut rig, path.to_str().unwrap(), None, &[]);
        eprintln!("{file}: {r:#}");
        assert!(ok, "{file}: {r:#}");
        let seeded = r["seeded"]["stage"].as_str().unwrap_or("cold");
        assert!(stage.contains(&seeded), "{file}: seeded in {seeded}: {r:#}");
        assert_eq!(r["mismatches"], 0, "{file}: {r:#}");
        assert_eq!(r["unanswered"], 0, "{file}: {r:#}");
        assert!(r["compared"].as_u64().unwrap() > 20_000, "{file}: {r:#}");
        assert!(r["sample_stops"].as_u64().unwrap() >= 1, "{file}: {r:#}");
        assert!(r["recording_gaps"].as_u64().unwrap() >= 10, "{file}: {r:#}");
    }

    // From halfway through: the last snapshot before it.
    let early = rig.path("early.mcap");
    let early = early.to_str().unwrap();
    let (ok, r) = replay_into(&mut rig, early, None, &["--from", "1.7"]);
    eprintln!("--from 1.7: {r:#}");
    assert!(ok, "{r:#}");
    assert_eq!(r["mismatches"], 0, "{r:#}");
    let t = r["seeded"]["t_s"].as_f64().unwrap();
    assert!((1.5..=1.8).contains(&t), "{r:#}");

    // Another hysteresis: the key is named, and the recorded one replays exactly.
    let (ok, r) = replay_into(&mut rig, early, Some("residual.hysteresis=0.2"), &[]);
    assert!(!ok && r["mismatches"].as_u64().unwrap() > 0, "{r:#}");
    assert_eq!(
        r["config_differs"],
        serde_json::json!(["residual.hysteresis"])
    );
    let (ok, r) = replay_into(
        &mut rig,
        early,
        Some("residual.hysteresis=0.2"),
        &["--use-recorded-config"],
    );
    assert!(ok, "{r:#}");
    assert_eq!(r["mismatches"], 0, "{r:#}");
}
