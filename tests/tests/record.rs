//! Recording and offline analysis: 60 s of 10 kHz telemetry without a gap, export to CSV,
//! plots, `analyze` against plant-sim's own summary, and the chapter-5 identification from
//! broadband recordings. The tests of this file run one at a time: they pace plant-sim in
//! real time and must not share the two cores with each other.

use std::sync::Mutex;
use std::time::Duration;

use rig_tests::{Pause, Rig, run_bin, text};

static SERIAL: Mutex<()> = Mutex::new(());

#[test]
fn sixty_seconds_of_10_khz_telemetry_lose_nothing_and_analyze_matches_the_plant() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let mut rig = Rig::new("record60");
    // Passive (coils held on): real-time control on a loaded 2-core machine is not what is
    // tested here; recording and analysis are, with rigd publishing its telemetry.
    rig.rigd(&["--mode", "passive-on"]);
    let rec = rig.start_recorder("run.mcap", &["--duration", "61"]);
    let p = rig.plant(&[
        "--pulse",
        "shaker-matched",
        "--tau",
        "0.025",
        "--onset",
        "0.5",
        "--duration",
        "60",
        "--json",
    ]);
    assert!(
        rig.wait(p, Duration::from_secs(120)).success(),
        "{}",
        rig.logs()
    );
    assert!(
        rig.wait(rec, Duration::from_secs(60)).success(),
        "{}",
        rig.logs()
    );
    let plant = rig.proc(p).json();
    let summary = rig.proc(rec).json();
    eprintln!("recorder: {summary}");
    assert_eq!(summary["recorder_gaps"], 0, "{summary:#}");
    assert_eq!(summary["accel_sequence_gaps"], 0, "{summary:#}");
    let messages = |stream: &str| summary["streams"][stream]["messages"].as_u64().unwrap();
    for stream in ["accel", "truth"] {
        assert!(
            messages(stream) >= 599_000,
            "{stream}: {} messages",
            messages(stream)
        );
    }
    // rigd lost nothing: it answered every sample with its telemetry, or skipped it as too
    // old (each run of such samples one event), and counts none lost.
    let status = rig.rigctl(&["status", "--json"]);
    let status: serde_json::Value = serde_json::from_slice(&status.stdout).unwrap();
    assert_eq!(status["lost_samples"], 0, "{status:#}");

    // Export: one CSV per stream, every message a row.
    let csv = rig.path("csv");
    let out = run_bin(
        "rigctl",
        &[
            "export",
            rig.path("run.mcap").to_str().unwrap(),
            "--csv",
            csv.to_str().unwrap(),
        ],
    );
    assert!(out.status.success(), "{}", text(&out).1);
    let tel = std::fs::read_to_string(csv.join("telemetry.csv")).unwrap();
    let mut lines = tel.lines();
    assert!(
        lines
            .next()
            .unwrap()
            .starts_with("seq,t_ns,base_accel_mps2,mass_accel_mps2,mass_disp_m")
    );
    assert_eq!(lines.count() as u64, messages("telemetry"));
    let skips = skipped_runs(&std::fs::read_to_string(csv.join("events.csv")).unwrap());
    let skipped: u64 = skips.iter().map(|s| s.last - s.first + 1).sum();
    assert_eq!(
        messages("telemetry") + skipped,
        messages("accel"),
        "every sample answered or skipped: {skips:?}"
    );
    assert_eq!(summary["skipped_by_rigd"], skipped, "{summary:#}");
    // A sample is skipped when it waited past the 50 ms sample timeout: rigd's loop did not
    // run that long. That is charged to rigd unless the machine stood still for a good part
    // of it just before (the run's event comes with the first fresh sample after it).
    for s in &skips {
        let before = Pause::between(s.mono_ns.saturating_sub(500_000_000), s.mono_ns);
        assert!(
            before.frozen_ms >= 25.0,
            "rigd skipped seq {}..={} with the machine running: the 0.5 s before it {before}",
            s.first,
            s.last
        );
    }
    eprintln!(
        "telemetry {} + skipped {skipped} (in {} runs, each after a freeze of the machine) = \
         accel {}; {}",
        messages("telemetry"),
        skips.len(),
        messages("accel"),
        rig_tests::freezes_since(rig.started_ns)
    );
    assert!(
        std::fs::read_to_string(csv.join("events.csv"))
            .unwrap()
            .contains("offsets measured")
    );

    // Every channel as a ROS 2 tool reads it: names by rosidl's rules, every message decoded
    // from the schema text alone (rig_tests::ros2), none left out.
    let decoded = rig_tests::ros2::check_recording(&rig.path("run.mcap"))
        .unwrap_or_else(|e| panic!("not a valid ROS 2 recording: {e}"));
    eprintln!("decoded from the schemas: {decoded:?}");
    for stream in ["accel", "telemetry", "truth", "coil", "events", "status"] {
        let topic = format!("/{}/{stream}", rig.name);
        assert_eq!(
            decoded.get(&topic).copied(),
            summary["streams"][stream]["messages"].as_u64(),
            "{topic}"
        );
    }

    // Plots: valid PNG and SVG.
    for ext in ["png", "svg"] {
        let img = rig.path(&format!("run.{ext}"));
        let out = run_bin(
            "rigctl",
            &[
                "plot",
                rig.path("run.mcap").to_str().unwrap(),
                "-o",
                img.to_str().unwrap(),
            ],
        );
        assert!(out.status.success(), "{}", text(&out).1);
        let bytes = std::fs::read(&img).unwrap();
        if ext == "png" {
            assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
            assert!(bytes.len() > 20_000);
        } else {
            let s = String::from_utf8(bytes).unwrap();
            assert!(
                s.starts_with("<svg")
                    && s.contains("phase plane")
                    && s.trim_end().ends_with("</svg>")
            );
        }
    }

    // Analyze: the same numbers as the plant's own summary (both from the simulator's truth).
    let out = run_bin(
        "rigctl",
        &["analyze", rig.path("run.mcap").to_str().unwrap(), "--json"],
    );
    assert!(out.status.success(), "{}", text(&out).1);
    let a: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let rel = |x: f64, y: f64| (x - y).abs() / y.abs();
    let pm = &plant["maximax"];
    assert!(
        rel(
            a["maximax"]["true_abs_accel_mps2"].as_f64().unwrap(),
            pm["abs_accel_mps2"].as_f64().unwrap()
        ) < 1e-9
    );
    assert!(
        rel(
            a["maximax"]["true_abs_disp_m"].as_f64().unwrap(),
            pm["abs_disp_m"].as_f64().unwrap()
        ) < 1e-9
    );
    assert!(
        rel(
            a["maximax"]["true_rel_disp_m"].as_f64().unwrap(),
            pm["rel_disp_m"].as_f64().unwrap()
        ) < 1e-9
    );
    let za = a["residual"]["zeta_eq"].as_f64().unwrap();
    let zp = plant["residual"]["zeta_eq"].as_f64().unwrap();
    eprintln!("residual ζ_eq: analyze {za:.4}, plant {zp:.4}");
    assert!((za - zp).abs() < 0.01, "{za} vs {zp}");
    assert!(a["srs"]["points"].as_array().unwrap().len() > 50);
    // The SRS of the recorded base pulse at the rig's own frequency and damping is the
    // rig's maximax absolute acceleration: an independent check of both.
    let out = run_bin(
        "rigctl",
        &[
            "analyze",
            rig.path("run.mcap").to_str().unwrap(),
            "--srs-zeta",
            "0.045",
            "--srs-fmin",
            "17.7503",
            "--srs-fmax",
            "17.7503",
            "--json",
        ],
    );
    let a: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let srs = a["srs"]["peak"]["maximax_mps2"].as_f64().unwrap();
    let maximax = pm["abs_accel_mps2"].as_f64().unwrap();
    eprintln!("SRS(17.75 Hz, ζ 0.045) = {srs:.4} m/s², rig maximax {maximax:.4} m/s²");
    assert!(rel(srs, maximax) < 0.02, "{srs} vs {maximax}");
}

#[test]
fn broadband_recordings_identify_the_rig_like_chapter_5() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    // Coils held on and off, broadband base excitation (0-200 Hz), 80 s at 2 kHz paced at
    // 4x real time: 19 Welch averages of 8 s segments.
    let mut on = Rig::new("ident_on");
    let mut off = Rig::new("ident_off");
    let r_on = on.start_recorder("on.mcap", &["--duration", "30"]);
    let r_off = off.start_recorder("off.mcap", &["--duration", "30"]);
    let args = |coil: &'static str| {
        vec![
            "--coil",
            coil,
            "--pulse",
            "random",
            "--rate",
            "2000",
            "--onset",
            "0.1",
            "--duration",
            "80",
            "--speed",
            "4",
            "--json",
        ]
    };
    let p_on = on.plant(&args("on"));
    let p_off = off.plant(&args("off"));
    assert!(
        on.wait(p_on, Duration::from_secs(120)).success(),
        "{}",
        on.logs()
    );
    assert!(
        off.wait(p_off, Duration::from_secs(120)).success(),
        "{}",
        off.logs()
    );
    for (rig, i) in [(&mut on, r_on), (&mut off, r_off)] {
        rig.proc(i).signal(libc::SIGINT);
        assert!(rig.wait(i, Duration::from_secs(30)).success());
        assert_eq!(rig.proc(i).json()["accel_sequence_gaps"], 0);
    }
    let out = run_bin(
        "rigctl",
        &[
            "analyze",
            "--on",
            on.path("on.mcap").to_str().unwrap(),
            "--off",
            off.path("off.mcap").to_str().unwrap(),
            "--segment",
            "8",
            "--json",
        ],
    );
    assert!(out.status.success(), "{}", text(&out).1);
    let a: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    eprintln!("{a:#}");
    let f_on = a["coils_on"]["natural_frequency_hz"].as_f64().unwrap();
    let f_off = a["coils_off"]["natural_frequency_hz"].as_f64().unwrap();
    let z_on = a["coils_on"]["zeta_half_power"].as_f64().unwrap();
    let z_off = a["coils_off"]["zeta_half_power"].as_f64().unwrap();
    let sigma = a["sigma"].as_f64().unwrap();
    // Table 5.1, nylon 12 V: 17.75 / 12.75 Hz, ζ 0.045 / 0.034, σ 0.484. The peak of the
    // absolute transmissibility sits ~0.2 % below f_n; 19 averages leave a few % of scatter.
    assert!((f_on / 17.75 - 1.0).abs() < 0.015, "{f_on}");
    assert!((f_off / 12.75 - 1.0).abs() < 0.015, "{f_off}");
    assert!((z_on / 0.045 - 1.0).abs() < 0.2, "{z_on}");
    assert!((z_off / 0.034 - 1.0).abs() < 0.2, "{z_off}");
    assert!((sigma - 0.484).abs() < 0.02, "{sigma}");
}

/// One `samples-skipped` event of an exported `events.csv`.
#[derive(Debug)]
struct Skipped {
    first: u64,
    last: u64,
    mono_ns: u64,
}

fn skipped_runs(events_csv: &str) -> Vec<Skipped> {
    let mut lines = events_csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .unwrap_or_else(|| panic!("no {name} in {header:?}"))
    };
    let (kind, a, b, mono) = (col("kind"), col("value_a"), col("value_b"), col("mono_ns"));
    let skipped = (rig_protocol::EventKind::SamplesSkipped as u32).to_string();
    lines
        .map(|l| l.split(',').collect::<Vec<_>>())
        .filter(|f| {
            f.get(kind)
                .is_some_and(|k| *k == skipped || *k == "samples-skipped")
        })
        .map(|f| Skipped {
            first: f[a].parse::<f64>().unwrap() as u64,
            last: f[b].parse::<f64>().unwrap() as u64,
            mono_ns: f[mono].parse().unwrap(),
        })
        .collect()
}
