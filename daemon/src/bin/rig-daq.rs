//! rig-daq: the DAQ board on a serial port, bridged to the rig's iceoryx2 services.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, Result};
use clap::Parser;
use rig_daemon::daq::{DaqConfig, DaqOptions, run};
use rig_protocol::RigName;
use rig_runtime::config::{self, TimingOverrides};

#[derive(Debug, Parser)]
#[command(
    name = "rig-daq",
    version,
    about = "Bridge between the rig's DAQ board (serial/USB) and rigd",
    long_about = "rig-daq reads the DAQ board on a serial port (the wire format of \
        protocol/PROTOCOL.md part 2), converts the ADC counts to m/s² with the rig's \
        calibration and publishes <rig>/accel; it writes rigd's <rig>/coil commands and a \
        heartbeat to the board while rigd's commands keep coming, counts CRC/framing errors and sequence gaps \
        (<rig>/daq_status), and reconnects when the board comes back."
)]
struct Cli {
    /// Rig name (the services are <rig>/accel, <rig>/coil, ...).
    #[arg(long, default_value = "rig")]
    rig: String,
    /// Serial port of the board, e.g. /dev/ttyACM0 (or plant-sim's /dev/pts/N).
    #[arg(long)]
    port: String,
    /// Baud rate (ignored by USB CDC boards and pseudo-terminals).
    #[arg(long, default_value_t = 3_000_000)]
    baud: u32,
    /// rigd's configuration file: rig-daq uses its [calibration_mass], [calibration_base],
    /// [timing] (real-time options) and safety.safe_coil, and ignores the rest.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Wire format: binary (default) or ascii.
    #[arg(long, default_value = "binary")]
    format: String,
    /// ASCII only: refuse lines without a *HH checksum.
    #[arg(long)]
    require_checksum: bool,
    /// rigd counts as gone when none of its coil commands came for this long, ms: rig-daq
    /// then sends the safe coil state once and stops feeding the board's watchdog (so the
    /// board drops the coils by itself within its watchdog time even if rig-daq hangs too).
    /// rigd answers every sample, so keep it well above the sample period and below the
    /// board's watchdog time.
    #[arg(long, default_value_t = 50)]
    controller_timeout_ms: u64,
    /// Real-time options of the forwarding loop, as rigd's (overrides timing.realtime):
    /// auto (SCHED_FIFO and mlockall where permitted), require or off.
    #[arg(long, value_name = "auto|require|off")]
    realtime: Option<String>,
    /// Print the counters as JSON on exit.
    #[arg(long)]
    json: bool,
    /// Log filter (tracing syntax).
    #[arg(long, default_value = "info")]
    log: String,
}

/// rig-daq's keys of the configuration file, with the command line's overrides.
fn load_config(cli: &Cli) -> Result<DaqConfig> {
    let mut cfg = config::load(cli.config.as_deref(), DaqConfig::from_toml)?;
    TimingOverrides {
        realtime: cli.realtime.as_deref(),
        ..Default::default()
    }
    .apply(&mut cfg.timing)?;
    Ok(cfg)
}

fn main_result(cli: Cli) -> Result<()> {
    let cfg = load_config(&cli)?;
    let format = cli
        .format
        .parse()
        .map_err(|_| anyhow::anyhow!("--format {:?}: use binary or ascii", cli.format))?;
    let opt = DaqOptions {
        rig: RigName::new(&cli.rig)?,
        port: cli.port.clone(),
        baud: cli.baud,
        format,
        checksum_required: cli.require_checksum,
        controller_timeout: std::time::Duration::from_millis(cli.controller_timeout_ms.max(1)),
    };
    let stop = Arc::new(AtomicBool::new(false));
    {
        let s = stop.clone();
        ctrlc::set_handler(move || s.store(true, Ordering::Relaxed))
            .context("cannot install the SIGINT/SIGTERM handler")?;
    }
    let summary = run(&opt, &cfg, &stop)?;
    if cli.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    }
    tracing::info!("rig-daq stopped");
    Ok(())
}

fn main() {
    let cli = Cli::parse();
    rig_runtime::log::init(&cli.log, "info");
    if let Err(e) = main_result(cli) {
        rig_runtime::say!("rig-daq: error: {e:#}");
        std::process::exit(2);
    }
}
