//! Online identification end to end: rigd identifies the rig from the residual
//! decay of one tap, on each of the four presets of Table 5.1, and says so when the rig under
//! it is not the configured one. plant-sim paces in real time; rigd runs as the harness runs
//! it (normal scheduling, event wake-up).

use std::time::Duration;

use rig_model::Preset;
use rig_tests::{Rig, rig_toml};
use serde_json::Value;

const PRESETS: [Preset; 4] = [
    Preset::Nylon12V,
    Preset::Nylon18V,
    Preset::Titanium12V,
    Preset::Titanium18V,
];

/// One tap on the plant (`preset`), rigd armed; returns rigd's status afterwards.
fn tap(rig: &mut Rig, preset: Preset) -> Value {
    assert!(rig.rigctl(&["arm"]).status.success());
    let p = rig.plant(&[
        "--preset",
        preset.name(),
        "--pulse",
        "impulse",
        "--duration",
        "2",
    ]);
    assert!(
        rig.wait(p, Duration::from_secs(30)).success(),
        "{}",
        rig.logs()
    );
    // The fit runs on rigd's identification thread after the decay ends.
    std::thread::sleep(Duration::from_millis(300));
    let out = rig.rigctl(&["status", "--json"]);
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn one_tap_identifies_each_preset_and_another_rig_raises_the_model_mismatch() {
    let tau = std::f64::consts::TAU;
    for preset in PRESETS {
        let mut rig = Rig::new(&format!("ident{}", preset.name()));
        let cfg = rig.write("rig.toml", &rig_toml(preset));
        rig.rigd(&["--config", cfg.to_str().unwrap()]);
        let st = tap(&mut rig, preset);
        let id = &st["identified"];
        let p = preset.params();
        let (f_on, f_off) = (p.omega_on() / tau, p.omega_off() / tau);
        eprintln!("{}: {id}", preset.name());
        assert!(id["decays"].as_u64().unwrap() >= 1, "{st:#}");
        let got = |k: &str| id[k].as_f64().unwrap();
        assert!(
            (got("f_on_hz") / f_on - 1.0).abs() < 0.02,
            "{}: {id}",
            preset.name()
        );
        assert!(
            (got("f_off_hz") / f_off - 1.0).abs() < 0.02,
            "{}: {id}",
            preset.name()
        );
        assert!(
            (got("sigma") - p.sigma()).abs() < 0.03,
            "{}: {id}",
            preset.name()
        );
        assert_eq!(id["model_mismatch"], false, "{}: {id}", preset.name());

        if preset == Preset::Nylon12V {
            // The same rigd, another rig under it: the wires changed to titanium.
            let st = tap(&mut rig, Preset::Titanium12V);
            assert_eq!(st["identified"]["model_mismatch"], true, "{st:#}");
            let ev = rig.rigctl(&["events", "--alarms"]);
            let text = String::from_utf8_lossy(&ev.stdout).to_string();
            eprintln!("{text}");
            let line = text
                .lines()
                .find(|l| l.contains("model-mismatch"))
                .unwrap_or_else(|| panic!("no model-mismatch event: {text}"));
            let k_on: f64 = line
                .split("k_on_npm = ")
                .nth(1)
                .and_then(|s| s.split(',').next())
                .and_then(|s| s.trim().parse().ok())
                .unwrap();
            let t = Preset::Titanium12V.params();
            assert!((k_on / t.k_on_npm - 1.0).abs() < 0.04, "{line}");
            let text = String::from_utf8_lossy(&rig.rigctl(&["status"]).stdout).to_string();
            assert!(text.contains("MODEL MISMATCH"), "{text}");
        }
    }
}
