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

    // A fresh rigd, same configuration: every answer the same.
    let replay = |rig: &mut Rig, set: Option<&str>| -> (bool, Value) {
        let d = rig.rigd(&[]);
        assert!(rig.rigctl(&["arm"]).status.success());
        if let Some(a) = set {
            let out = rig.rigctl(&["set", a]);
            assert!(out.status.success(), "{}", text(&out).1);
        }
        let out = rig.rigctl(&["replay", file, "--check", "--json"]);
        rig.proc(d).signal(libc::SIGTERM);
        rig.wait(d, Duration::from_secs(10));
        let (stdout, stderr) = text(&out);
        eprintln!("{stderr}");
        let report: Value =
            serde_json::from_str(&stdout).unwrap_or_else(|e| panic!("{e}: {stdout}\n{stderr}"));
        (out.status.success(), report)
    };
    // The recorded rigd is gone: a new one may take its place.
    let first = 0;
    rig.proc(first).signal(libc::SIGTERM);
    rig.wait(first, Duration::from_secs(10));

    let (ok, r) = replay(&mut rig, None);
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
    let (ok, r) = replay(&mut rig, Some("residual.hysteresis=0.2"));
    eprintln!("residual.hysteresis=0.2: {r:#}");
    assert!(!ok, "--check exits 1 on mismatches");
    assert!(r["mismatches"].as_u64().unwrap() > 0, "{r:#}");
    let m = &r["first_mismatch"];
    assert_ne!(m["recorded"]["state"], m["replayed"]["state"], "{r:#}");
    assert_eq!(m["recorded"]["reason"], "law", "{r:#}");
}
