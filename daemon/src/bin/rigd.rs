//! rigd: the real-time controller of the switchable-stiffness rig.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{Context, Result};
use clap::Parser;
use rig_control::config::Config;
use rig_daemon::notify::Notifier;
use rig_daemon::{Daemon, DaemonOptions};
use rig_protocol::{Mode, RigName, Stage};
use rig_runtime::config::{self, TimingOverrides};

#[derive(Debug, Parser)]
#[command(
    name = "rigd",
    version,
    about = "Real-time controller of the switchable-stiffness shock-isolation rig",
    long_about = "rigd reads accelerometer samples from <rig>/accel (rig-daq or plant-sim), \
        runs the thesis's switching laws (shock stage 3.3, residual on-off law 4.3/6.3, \
        combined 6.6) with delay handling and an instability monitor, and publishes \
        <rig>/coil, <rig>/telemetry, <rig>/events and <rig>/status; operators talk to it \
        through <rig>/control (rigctl).\n\n\
        The coils go to the configured safe state on SIGINT, SIGTERM, SIGHUP, a panic, a \
        sample timeout, a stall of the control thread and a latched fault; while rigd is \
        gone or stuck, rig-daq and the board (or plant-sim) drop them by their watchdogs. \
        A source that starts again is a new session. Only one rigd may run per rig.\n\n\
        `cargo run --release -- demo` (the rig-demo package) runs the whole thing against an \
        embedded simulated rig and prints what the switching achieved."
)]
struct Cli {
    /// Rig name: the services are <rig>/accel, <rig>/coil, ...
    #[arg(long, default_value = "rig")]
    rig: String,
    /// Configuration file (TOML); missing keys take the nylon 12 V defaults.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Print the effective configuration (TOML) and exit.
    #[arg(long)]
    print_config: bool,
    /// Arm at start (otherwise wait for `rigctl arm`).
    #[arg(long)]
    arm: bool,
    /// Operating mode: combined, shock, residual, passive-on, passive-off.
    #[arg(long)]
    mode: Option<String>,
    /// How the control thread waits for samples: event, anticipate or busy (overrides
    /// timing.wait).
    #[arg(long)]
    wait: Option<String>,
    /// Real-time options of the control thread: auto (ask for SCHED_FIFO and mlockall, run
    /// on with what is granted), require (refuse to start without them) or off (overrides
    /// timing.realtime).
    #[arg(long, value_name = "auto|require|off")]
    realtime: Option<String>,
    /// Pin the control thread to this CPU (overrides timing.cpu).
    #[arg(long, value_name = "CPU")]
    cpu: Option<u16>,
    /// Where rigd keeps its state between runs (`<rig>.snapshot`, written atomically at
    /// 10 Hz): a restarted rigd carries on from it without re-zeroing, and takes the coils'
    /// temperature from it. Default: $STATE_DIRECTORY (systemd), else
    /// $XDG_STATE_HOME/rigd, else ~/.local/state/rigd; `none` keeps no state.
    #[arg(long, value_name = "DIR|none")]
    state_dir: Option<PathBuf>,
    /// With no snapshot to trust, take the coils as at the ambient temperature (the rig
    /// stood unpowered for several coil.thermal_time_constant_s) instead of at
    /// coil.warn_temperature_c until the model has cooled them. A trusted snapshot's
    /// temperature always wins.
    #[arg(long)]
    coils_at_ambient: bool,
    /// Log filter (tracing syntax), e.g. info, debug, rig_daemon=debug.
    #[arg(long, default_value = "info")]
    log: String,
}

fn load_config(cli: &Cli) -> Result<Config> {
    let mut cfg = config::load(cli.config.as_deref(), Config::from_toml)?;
    if cli.arm {
        cfg.control.start_armed = true;
    }
    if let Some(m) = &cli.mode {
        cfg.control.mode = Mode::parse(m).ok_or_else(|| {
            anyhow::anyhow!(
                "--mode {m:?}: use combined, shock, residual, passive-on or passive-off"
            )
        })?;
    }
    TimingOverrides {
        wait: cli.wait.as_deref(),
        realtime: cli.realtime.as_deref(),
        cpu: cli.cpu,
    }
    .apply(&mut cfg.timing)?;
    cfg.validate().map_err(config::LoadError::from)?;
    Ok(cfg)
}

fn run(cli: Cli) -> Result<i32> {
    let cfg = load_config(&cli)?;
    if cli.print_config {
        print!("{}", cfg.to_toml());
        return Ok(0);
    }
    let rig = RigName::new(&cli.rig)?;
    let limit = rig_control::pipeline::delay_limit_s(&cfg);
    let delay = cfg.delay.actuation_delay_s;
    tracing::info!(
        "rig {rig}: preset {}, σ = {:.3}, mode {}, law {}, estimator {:?}, safe coil {}",
        cfg.rig.preset,
        cfg.rig.sigma(),
        cfg.control.mode,
        cfg.residual.law.name(),
        cfg.estimator.kind,
        cfg.safety.safe_coil
    );
    if let Some(w) = cfg.rig.preset_disagreement() {
        tracing::warn!("{w}");
    }
    let margin = if limit.is_finite() && limit > 0.0 {
        delay / limit * 100.0
    } else {
        0.0
    };
    let comp = format!("{:?}", cfg.delay.compensation).to_lowercase();
    let margin_line = format!(
        "delay margin: actuation delay {:.2} ms is {margin:.0} % of the stability limit {:.2} ms \
         ({:.4} T_m for σ = {:.3}, App. D); compensation {comp}{}",
        delay * 1e3,
        limit * 1e3,
        limit / cfg.rig.mean_period(),
        cfg.rig.sigma(),
        if cfg.delay.use_measured {
            "; the delay measured from the coil read-back replaces it once stable"
        } else {
            ""
        }
    );
    if delay > limit {
        tracing::warn!("{margin_line}");
    } else {
        tracing::info!("{margin_line}");
    }
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        ctrlc::set_handler(move || stop.store(true, Ordering::Relaxed))
            .context("cannot install the SIGINT/SIGTERM handler")?;
    }
    let hooks = rig_daemon::rt::TestHooks::from_env();
    let anticipates = cfg.timing.wait == rig_runtime::WaitMode::Anticipate;
    let sample_timeout = Duration::from_millis(cfg.safety.sample_timeout_ms);
    // Before any thread starts: they inherit it, and the control thread pins itself there.
    if rig_runtime::realtime::keep_off_cpu(cfg.timing.cpu) {
        tracing::info!(
            "rigd's other threads keep off CPU {}: the control thread has it to itself",
            cfg.timing.cpu
        );
    }
    let daemon = rig_daemon::start(
        cfg,
        DaemonOptions {
            rig: rig.clone(),
            hooks,
            state_dir: match &cli.state_dir {
                Some(d) if d.as_os_str() == "none" => None,
                Some(d) => Some(d.clone()),
                None => rig_daemon::state::default_state_dir(),
            },
            coils_at_ambient: cli.coils_at_ambient,
        },
        stop.clone(),
    )?;
    if daemon.rt_report.contains("refused") || daemon.rt_report.contains("skipped") {
        tracing::warn!("{}", daemon.rt_report);
    } else {
        tracing::info!("{}", daemon.rt_report);
    }
    match &daemon.witness {
        Some(w) => tracing::info!(
            "freeze witness: {} (a stall of the control thread is told from the machine's)",
            w.how()
        ),
        None => tracing::warn!(
            "freeze witness: could not start its threads; every stall is reported as rigd's"
        ),
    }
    tracing::info!(
        "rigd running on rig {rig}; Ctrl-C or SIGTERM stops it (coils to the safe state)"
    );
    let mut notifier = Notifier::from_env();
    notifier.ready(&service_status(&daemon));
    if let Some(w) = notifier.watchdog() {
        tracing::info!(
            "systemd watchdog {:.0} ms: pinged while the control loop turns",
            w.as_secs_f64() * 1e3
        );
    }
    supervise(&daemon, &stop, sample_timeout, &mut notifier);
    notifier.stopping();
    stop.store(true, Ordering::Relaxed);
    match daemon.join() {
        Ok(stats) => {
            if anticipates {
                tracing::info!("anticipating wait: {stats}");
            }
            tracing::info!("rigd stopped; safe coil state commanded");
            Ok(0)
        }
        Err(e) => {
            tracing::error!("{e}");
            Ok(3)
        }
    }
}

/// Supervision of the control thread until the stop request or its end: it cannot command
/// anything while it is stuck, but its silence is what the downstream watchdogs (rig-daq, the
/// board, plant-sim) act on; here it is reported, and the thread itself goes safe when it
/// runs again.
fn supervise(
    daemon: &Daemon,
    stop: &AtomicBool,
    sample_timeout: Duration,
    notifier: &mut Notifier,
) {
    let mut stuck_since: Option<Duration> = None;
    let mut stale_reported = 0;
    while !stop.load(Ordering::Relaxed) && !daemon.is_finished() {
        std::thread::sleep(Duration::from_millis(20));
        if stop.load(Ordering::Relaxed) || daemon.is_finished() {
            break;
        }
        let silence = daemon.control_silence();
        let stuck = silence > sample_timeout.max(Duration::from_millis(20));
        notifier.tick(!stuck, || service_status(daemon));
        if stuck {
            if stuck_since.is_none() {
                let frozen = daemon.witness.as_ref().and_then(|w| w.standing_still());
                match frozen {
                    Some((cpu, last)) => tracing::warn!(
                        "the control thread has not run for {:.0} ms while CPU {cpu} of the \
                         machine has stood still for {:.0} ms (freeze witness): no commands go \
                         out, so the coils' watchdog puts them in the safe state",
                        silence.as_secs_f64() * 1e3,
                        rig_runtime::mono_ns().saturating_sub(last) as f64 * 1e-6
                    ),
                    None => tracing::error!(
                        "the control thread has not run for {:.0} ms: no commands go out, so \
                         the coils' watchdog (rig-daq and the board, or plant-sim) puts them in \
                         the safe state",
                        silence.as_secs_f64() * 1e3
                    ),
                }
            }
            stuck_since = Some(silence);
        } else if let Some(s) = stuck_since.take() {
            tracing::warn!(
                "the control thread runs again (stuck for at least {:.0} ms)",
                s.as_secs_f64() * 1e3
            );
        }
        let stale = daemon.shared.stale_skipped.load(Ordering::Relaxed);
        if stale > stale_reported {
            tracing::warn!(
                "{} samples older than the sample timeout skipped ({stale} in all)",
                stale - stale_reported
            );
            stale_reported = stale;
        }
    }
}

/// The service manager's status line: the controller's stage and sample rate.
fn service_status(daemon: &Daemon) -> String {
    let stage =
        Stage::from_u32(daemon.shared.stage.load(Ordering::Relaxed)).map_or("?", |s| s.as_str());
    let rate = f64::from_bits(daemon.shared.rate_hz_bits.load(Ordering::Relaxed));
    format!("stage {stage}, {rate:.0} samples/s")
}

fn main() {
    let cli = Cli::parse();
    rig_runtime::log::init(&cli.log, "info");
    match run(cli) {
        Ok(code) => std::process::exit(code),
        Err(e) => {
            rig_runtime::say!("rigd: error: {e:#}");
            std::process::exit(2);
        }
    }
}
