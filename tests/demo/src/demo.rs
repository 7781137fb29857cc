//! The demo: the controller against an embedded simulated rig.
//!
//! Two runs of the thesis's shaker pulse (τ/T = 0.44, nylon 12 V): first with rigd holding
//! the coils on (the passive rig), then with the combined strategy (6.6). Both go through
//! the real paths: rigd's control thread and server, plant-sim's simulator, iceoryx2 shared
//! memory between them. The comparison is printed at the end; in a terminal the live monitor
//! shows the runs (paced at real time), otherwise they run in lock-step as fast as possible.

use std::io::IsTerminal;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{Context, Result, anyhow};
use plant_sim::ipc::{IpcOptions, WaitMode as PlantWait};
use plant_sim::scenario::Scenario;
use plant_sim::sim::SimCore;
use rig_control::config::Config;
use rig_protocol::RigName;
use serde_json::{Value, json};

use rig_daemon::{DaemonOptions, start};

#[derive(Debug, clap::Args, Clone)]
pub struct DemoArgs {
    /// Pulse: shaker-matched (the thesis's two-impulse pulse, matched to a shaker of half
    /// period τ; default), shaker (the thesis's shaker and lab drive), versed-sine, ...
    #[arg(long, default_value = "shaker-matched")]
    pub pulse: String,
    /// Pulse duration over the coils-on period, τ/T (0.44 is the thesis's shortest pulse).
    #[arg(long, default_value_t = 0.44)]
    pub tau_hat: f64,
    /// Length of each run, s.
    #[arg(long, default_value_t = 2.0)]
    pub duration: f64,
    /// Never show the live monitor (and run as fast as possible).
    #[arg(long)]
    pub no_monitor: bool,
    /// Print the comparison as JSON.
    #[arg(long)]
    pub json: bool,
}

fn one_run(
    rig: &RigName,
    cfg: Config,
    scenario: &Scenario,
    paced: bool,
    stop: &Arc<AtomicBool>,
    monitor: bool,
) -> Result<Value> {
    let run_stop = Arc::new(AtomicBool::new(false));
    let daemon = start(
        cfg,
        DaemonOptions {
            rig: rig.clone(),
            hooks: Default::default(),
            // Each run is a rig of its own, simulated from rest: nothing to carry over, and
            // its coils start at the ambient temperature by construction.
            state_dir: None,
            coils_at_ambient: true,
        },
        run_stop.clone(),
    )?;
    let built = scenario.build()?;
    let mut core = SimCore::new(
        &built,
        scenario.rate_hz,
        scenario.duration_s,
        scenario.onset_s,
        0.0,
        &[],
        scenario.seed,
    );
    let opts = IpcOptions {
        rig: rig.clone(),
        lockstep: true,
        speed: 1.0,
        speed_paced_lockstep: paced,
        passive_level: None,
        wait: PlantWait::Event,
        resend_after: Duration::from_millis(200),
        controller_timeout: Duration::from_secs(5),
        watchdog: Duration::from_millis(100),
        safe_level: 0.0,
        connect_timeout: Duration::from_secs(10),
        quiet: true,
        event_pacing: false,
        jitter: Duration::ZERO,
        jitter_seed: 0,
    };
    let plant_stop = stop.clone();
    let done = Arc::new(AtomicBool::new(false));
    let plant_done = done.clone();
    let plant = std::thread::Builder::new()
        .name("demo-plant".into())
        .spawn(move || {
            let r = plant_sim::ipc::run(&mut core, &opts, plant_stop);
            plant_done.store(true, Ordering::Relaxed);
            (r, core)
        })?;
    if monitor {
        let args = rig_client::monitor::MonitorArgs {
            plain: false,
            interval: 1.0,
            duration: None,
            window: scenario.duration_s.min(3.0),
        };
        // The dashboard closes when the run is over (or on q / Ctrl-C).
        rig_client::monitor::run_with_stop(rig, &args, done.clone(), stop.clone())?;
    }
    let (result, mut core) = plant
        .join()
        .map_err(|_| anyhow!("the simulator thread panicked"))?;
    result?;
    run_stop.store(true, Ordering::Relaxed);
    daemon.join()?;
    let stats = core.plant().stats();
    Ok(core
        .summary
        .finish_json(json!({}), stats.switches, stats.impacts))
}

fn pct(before: f64, after: f64) -> String {
    if before > 0.0 {
        format!("{:+.1} %", (after / before - 1.0) * 100.0)
    } else {
        "-".into()
    }
}

pub fn run(a: &DemoArgs) -> Result<()> {
    let rig = RigName::new(&format!("demo{}", std::process::id()))?;
    let prefix = rig.iceoryx2_prefix();
    let stop = Arc::new(AtomicBool::new(false));
    {
        let s = stop.clone();
        ctrlc::set_handler(move || s.store(true, Ordering::Relaxed))
            .context("cannot install the Ctrl-C handler")?;
    }
    let terminal = std::io::stdout().is_terminal() && !a.no_monitor && !a.json;
    let scenario = Scenario {
        pulse: a.pulse.clone(),
        tau_hat: Some(a.tau_hat),
        duration_s: a.duration,
        onset_s: 0.3,
        ..Scenario::default()
    };
    scenario.build().context("demo scenario")?;
    let result = (|| -> Result<(Value, Value)> {
        let mut passive = Config::default();
        passive.control.mode = rig_protocol::Mode::PassiveOn;
        rig_runtime::say!(
            "demo: 1/2 passive rig (coils held on), {} pulse, τ/T = {}",
            a.pulse,
            a.tau_hat
        );
        let p = one_run(&rig, passive, &scenario, terminal, &stop, terminal)?;
        if stop.load(Ordering::Relaxed) {
            return Err(anyhow!("interrupted"));
        }
        let mut combined = Config::default();
        combined.control.start_armed = true;
        rig_runtime::say!(
            "demo: 2/2 combined strategy (shock stage, then the residual on-off law)"
        );
        let c = one_run(&rig, combined, &scenario, terminal, &stop, terminal)?;
        Ok((p, c))
    })();
    let _ = rig_runtime::remove_prefix_resources(&prefix);
    let (p, c) = result?;
    print_comparison(a, &p, &c)
}

/// The passive and switching runs side by side, as text or JSON.
fn print_comparison(a: &DemoArgs, p: &Value, c: &Value) -> Result<()> {
    let get = |v: &Value, path: &[&str]| {
        path.iter()
            .fold(v, |v, k| &v[*k])
            .as_f64()
            .unwrap_or(f64::NAN)
    };
    let rows = [
        (
            "maximax absolute acceleration (m/s²)",
            ["maximax", "abs_accel_mps2"],
            1.0,
        ),
        (
            "  during the pulse (Table 6.1's measure)",
            ["during_pulse", "abs_accel_mps2"],
            1.0,
        ),
        (
            "maximax absolute displacement (mm)",
            ["maximax", "abs_disp_m"],
            1e3,
        ),
        (
            "maximax relative displacement (mm)",
            ["maximax", "rel_disp_m"],
            1e3,
        ),
    ];
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&json!({"passive": p, "combined": c}))?
        );
        return Ok(());
    }
    println!();
    println!(
        "demo — nylon 12 V rig (σ = 0.484), {} pulse, τ/T = {}",
        a.pulse, a.tau_hat
    );
    println!(
        "{:<44} {:>12} {:>12} {:>9}",
        "", "passive", "switching", "change"
    );
    for (label, path, scale) in rows {
        let (x, y) = (get(p, &path) * scale, get(c, &path) * scale);
        println!("{label:<44} {x:>12.4} {y:>12.4} {:>9}", pct(x, y));
    }
    let (zp, zc) = (
        get(p, &["residual", "zeta_eq"]),
        get(c, &["residual", "zeta_eq"]),
    );
    println!(
        "{:<44} {zp:>12.4} {zc:>12.4} {:>9}",
        "residual damping ratio ζ (from the peaks)",
        format!("×{:.1}", zc / zp)
    );
    println!(
        "{:<44} {:>12} {:>12}",
        "coil switches",
        p["switch_count"].as_u64().unwrap_or(0),
        c["switch_count"].as_u64().unwrap_or(0)
    );
    println!(
        "{:<44} {:>12} {:>12}",
        "loop latency p50 / p99 (µs, lock-step)",
        format!(
            "{:.0} / {:.0}",
            get(p, &["latency_us", "p50"]),
            get(p, &["latency_us", "p99"])
        ),
        format!(
            "{:.0} / {:.0}",
            get(c, &["latency_us", "p50"]),
            get(c, &["latency_us", "p99"])
        )
    );
    println!();
    println!(
        "thesis (ch. 6): residual ζ 0.150 predicted, 0.134 measured (Table 6.3); combined 0.133."
    );
    Ok(())
}
