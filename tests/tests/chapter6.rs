//! The chapter-6 study against the real processes: the three rows of Table 6.1 with the
//! thesis's shaker and its lab drive, rigd finding the pulse by the circuit's two minima
//! (`shock.detect = "minima"`), plant-sim in lock-step. The study runs the same pipeline in
//! one process; rigd and plant-sim over iceoryx2 must give its numbers.

use std::time::Duration;

use rig_model::Preset;
use rig_tests::{Rig, run_bin, text};

/// The study's value of `quantity` for `source` in `window` of Table 6.1, row `row`.
fn study_cell(csv: &str, row: &str, source: &str, window: &str) -> f64 {
    csv.lines()
        .find(|l| {
            l.starts_with(&format!("6.1,{row},"))
                && l.contains(&format!("\"{source}\""))
                && l.contains(&format!("\"{window}\""))
        })
        .unwrap_or_else(|| panic!("no cell {row} {source} {window} in\n{csv}"))
        .rsplit(',')
        .next()
        .unwrap()
        .parse()
        .unwrap()
}

fn during_pulse_accel(summary: &serde_json::Value) -> f64 {
    summary["during_pulse"]["abs_accel_mps2"]
        .as_f64()
        .expect("during_pulse")
}

#[test]
fn table_6_1_through_rigd_with_the_minima_detector_is_the_studys() {
    let out = run_bin("plant-sim", &["study", "chapter-6"]);
    let (csv, err) = text(&out);
    assert!(out.status.success(), "plant-sim study chapter-6: {err}");
    for (row, added) in [("0.443", "0"), ("0.532", "1"), ("0.621", "2")] {
        let plant = [
            "--pulse",
            "shaker",
            "--added-mass-kg",
            added,
            "--onset",
            "0.2",
            "--duration",
            "2",
            "--json",
        ];
        // The passive stiff rig: coils held on, no controller.
        let mut passive = Rig::new(&format!("ch6p{added}"));
        let mut args = vec!["--coil", "on", "--speed", "100"];
        args.extend_from_slice(&plant);
        let reference = during_pulse_accel(&passive.plant_json(&args, Duration::from_secs(60)));
        drop(passive);
        // The shock stage with the circuit's detection.
        let mut rig = Rig::new(&format!("ch6s{added}"));
        let cfg = rig.write(
            "rigd.toml",
            &(rig_tests::rig_toml(Preset::Nylon12V) + "[shock]\ndetect = \"minima\"\n"),
        );
        rig.rigd(&[
            "--config",
            cfg.to_str().unwrap(),
            "--arm",
            "--mode",
            "shock",
        ]);
        let mut args = vec!["--lockstep"];
        args.extend_from_slice(&plant);
        let summary = rig.plant_json(&args, Duration::from_secs(120));
        let switched = during_pulse_accel(&summary);
        let ours = 100.0 * (1.0 - switched / reference);
        let study = study_cell(
            &csv,
            row,
            &format!("shaker +{added} kg; lab drive; minima detection"),
            "during the pulse",
        );
        eprintln!("τ/T {row}: rigd + plant-sim {ours:.2} %, the study {study:.2} %");
        // The same pipeline, plant and noise in lock-step: the same number (0.1 % of the
        // passive maximum leaves the last digits; the bound was 1 %).
        assert!(
            (ours - study).abs() <= 0.1,
            "τ/T {row}: rigd + plant-sim {ours:.2} %, the study {study:.2} %\n{}",
            rig.logs()
        );
        assert!(
            summary["switch_count"].as_u64().unwrap() >= 2,
            "the coils went off and on: {summary}"
        );
    }
}
