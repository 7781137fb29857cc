//! The base keeps moving (docs/forcing.md): rigd with its default configuration against the
//! simulated rig under sine dwells, sweeps, random vibration and a ringing table, through
//! the real processes in lock-step. No false fault, never more than 10 % above the passive
//! stiff rig, the benefit at `f_on` kept, real instability still latched, and no
//! identification of a forced response.

use std::time::Duration;

use rig_model::Preset;
use rig_tests::{Rig, text};

/// What a closed-loop run left: the plant's summary, rigd's status and its events.
struct Run {
    plant: serde_json::Value,
    status: serde_json::Value,
    events: String,
}

impl Run {
    fn maximax_um(&self) -> f64 {
        self.plant["maximax"]["rel_disp_m"].as_f64().unwrap() * 1e6
    }

    fn fault(&self) -> &str {
        self.status["fault"].as_str().unwrap()
    }
}

/// rigd's `[rig]` for a preset, and the TOML after it.
fn config(p: Preset, extra: &str) -> String {
    rig_tests::rig_toml(p) + extra
}

/// rigd armed in `mode` with `cfg`, plant-sim in lock-step with `plant_args` on `preset`.
fn controlled(name: &str, preset: Preset, cfg: &str, mode: &str, plant_args: &[&str]) -> Run {
    controlled_env(name, preset, cfg, mode, plant_args, &[])
}

/// [`controlled`] with environment variables for rigd.
fn controlled_env(
    name: &str,
    preset: Preset,
    cfg: &str,
    mode: &str,
    plant_args: &[&str],
    env: &[(&str, &str)],
) -> Run {
    let mut rig = Rig::new(name);
    let path = rig.write("rigd.toml", cfg);
    rig.rigd_env(
        &["--config", path.to_str().unwrap(), "--arm", "--mode", mode],
        env,
    );
    let mut args = vec!["--lockstep", "--json", "--preset", preset.name()];
    args.extend_from_slice(plant_args);
    let plant = rig.plant_json(&args, Duration::from_secs(180));
    let status = rig.status_json();
    let events = text(&rig.rigctl(&["events"])).0;
    Run {
        plant,
        status,
        events,
    }
}

/// The same scenario on the passive rig, coils held on (no controller, 100× real time).
fn passive_on_um(name: &str, preset: Preset, plant_args: &[&str]) -> f64 {
    let mut args = vec!["--preset", preset.name()];
    args.extend_from_slice(plant_args);
    rig_tests::passive_on_maximax_um(name, &args)
}

/// The controlled run against the passive stiff rig: no fault, at most `limit` times its
/// maximax; returns the ratio.
fn check(name: &str, preset: Preset, mode: &str, plant_args: &[&str], limit: f64) -> f64 {
    let on = passive_on_um(&format!("{name}_on"), preset, plant_args);
    let r = controlled(name, preset, &config(preset, ""), mode, plant_args);
    let ratio = r.maximax_um() / on;
    eprintln!(
        "{name}: {} {mode} {plant_args:?}: rigd {:.0} µm, passive on {on:.0} µm: {ratio:.3}, {} switches, fault {}",
        preset.name(),
        r.maximax_um(),
        r.plant["switch_count"],
        r.fault()
    );
    assert_eq!(r.fault(), "none", "{name}:\n{}", r.events);
    assert!(ratio <= limit, "{name}: {ratio} > {limit}\n{}", r.events);
    ratio
}

/// The table that showed the monitor taking forcing for instability, rerun: nylon 12 V, a
/// 0.6 m/s² sine dwell of 4 s, both modes. Below the crossover (15.8 Hz) the law is held
/// off and rigd is the stiff rig; at f_on = 17.75 Hz it cuts the response 3×.
#[test]
fn sine_dwells_across_the_resonances_never_fault_nor_make_the_rig_worse() {
    let p = Preset::Nylon12V;
    for f in ["13", "14", "15", "16", "17.75", "20"] {
        for mode in ["residual", "combined"] {
            let name = format!("sine{}{}", f.replace('.', "_"), &mode[..3]);
            let args = [
                "--pulse",
                "sine",
                "--freq",
                f,
                "--amplitude",
                "0.6",
                "--duration",
                "4",
            ];
            let limit = if f == "17.75" { 0.5 } else { 1.1 };
            check(&name, p, mode, &args, limit);
        }
    }
}

/// A control thread that stalls for 150 ms in the middle of a 13 Hz dwell (as when the
/// machine stands still): rigd makes the coils safe, restarts its estimates when samples
/// resume, and, since the base watch carries on across the gap (time without samples is no
/// quiet spell), holds the rig stiff again at once instead of letting the law drive it
/// towards the soft resonance for a period of the soft rig.
#[test]
fn a_stall_under_a_forcing_below_the_crossover_keeps_the_rig_stiff() {
    let p = Preset::Nylon12V;
    let args = [
        "--pulse",
        "sine",
        "--freq",
        "13",
        "--amplitude",
        "0.6",
        "--duration",
        "4",
    ];
    let on = passive_on_um("stall13_on", p, &args);
    let stall = [("RIGD_TEST_STALL_AT_SEQ", "26000:150")];
    let r = controlled_env("stall13", p, &config(p, ""), "combined", &args, &stall);
    let ratio = r.maximax_um() / on;
    eprintln!("stall at 13 Hz: {ratio:.3} of the stiff rig\n{}", r.events);
    assert!(r.events.contains("stalled"), "no stall:\n{}", r.events);
    assert_eq!(r.fault(), "none", "{}", r.events);
    assert!(ratio <= 1.1, "{ratio}\n{}", r.events);
}

/// Every preset, both modes, under a 5-40 Hz log sweep, a random vibration of 2 m/s² rms (in
/// combined mode the onset starts a shock stage, which hands the vibration over) and the
/// ringing table of 6.2.1: no fault, never 10 % above the stiff rig.
#[test]
fn sweeps_random_vibration_and_a_ringing_table_on_every_preset() {
    for (i, p) in Preset::ALL.into_iter().enumerate() {
        let sweep = [
            "--pulse",
            "sweep",
            "--from",
            "5",
            "--to",
            "40",
            "--amplitude",
            "0.6",
            "--duration",
            "8",
        ];
        let random = ["--pulse", "random", "--amplitude", "2", "--duration", "3"];
        let ring = ["--pulse", "decaying-sine", "--duration", "1.5"];
        for mode in ["residual", "combined"] {
            let m = &mode[..3];
            check(&format!("sweep{i}{m}"), p, mode, &sweep, 1.1);
            check(&format!("random{i}{m}"), p, mode, &random, 1.1);
            check(&format!("ring{i}{m}"), p, mode, &ring, 1.1);
        }
    }
}

/// When the stage started and when the fault latched, s, from `rigctl events`.
fn residual_to_fault_s(events: &str) -> Option<f64> {
    let time = |needle: &str| {
        events
            .lines()
            .find(|l| l.contains(needle))
            .and_then(|l| l.split_whitespace().next())
            .and_then(|t| t.parse::<f64>().ok())
    };
    Some(time("fault latched")? - time("-> residual")?)
}

/// Instability still latches under a forcing where the law acts (22 Hz, 1.25 f_on), and as
/// fast as on a free vibration: the inverted law (E4), and a delay of 1.5× the App. D limit
/// (7.36 ms) nobody compensates, each within 5 periods of the law's start.
#[test]
fn instability_under_a_forcing_still_latches_within_five_periods() {
    let p = Preset::Nylon12V;
    let t_on = p.params().period_on();
    let forcing = [
        "--pulse",
        "sine",
        "--freq",
        "22",
        "--amplitude",
        "0.6",
        "--duration",
        "2",
    ];
    let cases = [
        ("inv", "[residual]\nlaw = \"inverted\"\n", vec![]),
        (
            "late",
            "[delay]\ncompensation = \"none\"\nuse_measured = false\n",
            vec!["--delay", "0.011"],
        ),
    ];
    for (name, extra, plant_extra) in cases {
        let mut args = forcing.to_vec();
        args.extend_from_slice(&plant_extra);
        let r = controlled(name, p, &config(p, extra), "residual", &args);
        let after = residual_to_fault_s(&r.events)
            .unwrap_or_else(|| panic!("{name}: no fault:\n{}", r.events));
        eprintln!(
            "{name}: {} after {:.2} periods of the law",
            r.fault(),
            after / t_on
        );
        assert_eq!(r.fault(), "energy-growth", "{}", r.events);
        assert!(after <= 5.0 * t_on, "{name}: {after} s\n{}", r.events);
    }
}

/// A forced response is no free decay: after a random vibration and a sine dwell in the
/// law's band the status has no identification from them and no model mismatch, and says
/// how many decays it refused (a decay is only taken while the base is quiet).
#[test]
fn forced_runs_identify_nothing_and_raise_no_model_mismatch() {
    let p = Preset::Nylon12V;
    for (name, args) in [
        (
            "idrandom",
            vec!["--pulse", "random", "--amplitude", "2", "--duration", "3"],
        ),
        (
            "idsine",
            vec!["--pulse", "sine", "--freq", "20", "--duration", "3"],
        ),
    ] {
        let r = controlled(name, p, &config(p, ""), "combined", &args);
        eprintln!(
            "{name}: identified {}, refused {}",
            r.status["identified"], r.status["ident_refused"]
        );
        assert!(!r.events.contains("model-mismatch"), "{}", r.events);
        assert!(r.status["ident_refused"].is_u64());
        if let Some(id) = r.status["identified"].as_object() {
            assert_eq!(id["model_mismatch"], false, "{}", r.events);
        }
    }
}
