//! rigctl: the terminal client of the switchable-stiffness rig.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use iceoryx2::prelude::PortFactory;
use rig_client::ctl::{Ctl, Operator};
use rig_client::{
    analyze, doctor, export, lab, monitor, plot, record, replay, serve, status_json, status_text,
};
use rig_protocol::{ControlOp, Event, EventKind, RigName, Stage, read_text};
use rig_runtime::{NodeOptions, create_node, open_topic};

#[derive(Debug, Parser)]
#[command(
    name = "rigctl",
    version,
    about = "Terminal client of the switchable-stiffness rig: monitor, operate, record, plot, analyse",
    long_about = "rigctl talks to rigd over iceoryx2 (<rig>/control, /telemetry, /events, ...).\n\
        Operator commands answer within a second and say clearly when rigd is not running or \
        refuses (and why). Recordings are ROS 2 MCAP (ros2msg schemas, CDR messages)."
)]
struct Cli {
    /// Rig name (the services are <rig>/...); before or after the subcommand, or from the
    /// RIG environment variable.
    #[arg(long, global = true, env = "RIG", default_value = "rig")]
    rig: String,
    /// The lab's Zenoh instead of this PC's iceoryx2: monitor, record, status and the
    /// operator commands then reach the rig through its rig-bridge.
    #[command(flatten)]
    zenoh: lab::ZenohArgs,
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Live dashboard of one rig with its last shock beside it (--plain: one line per interval
    /// and one per shock, for scripts).
    Monitor {
        #[command(flatten)]
        opts: monitor::MonitorArgs,
    },
    /// rigd's state: stage, mode, coils, counters, damping, delay margin, timing.
    Status {
        #[arg(long)]
        json: bool,
    },
    /// Arm the controller: the next shock is handled.
    Arm {},
    /// Disarm: coils to the idle state, shocks are not handled.
    Disarm {},
    /// Clear a latched fault (coils stay in the safe state until then).
    Reset {},
    /// Operating mode: combined, shock, residual, passive-on, passive-off.
    Mode { mode: String },
    /// Change a parameter at run time: KEY=VALUE (refused while a shock is handled).
    Set {
        /// e.g. residual.hysteresis=0.03, residual.law=accel-vel, delay.compensation=predictive
        assignment: String,
    },
    /// Read a run-time parameter.
    Get { key: String },
    /// Stage changes, switches, alarms and faults, with the recent history.
    Events {
        /// Keep printing new events until Ctrl-C.
        #[arg(long)]
        follow: bool,
        /// Only faults and alarms.
        #[arg(long)]
        alarms: bool,
    },
    /// Remove the rig's stale shared memory and iceoryx2 files (what crashed processes and
    /// manual runs leave in /dev/shm and /tmp/iceoryx2). Refuses while any process of the
    /// rig is alive.
    Clean {},
    /// Record samples, telemetry, coil commands, events, status (and simulator truth) to
    /// MCAP, with rigd's snapshots and, in the file's metadata, rigd's effective
    /// configuration (`rigctl export --config` writes it back out).
    Record {
        #[command(flatten)]
        opts: record::RecordArgs,
    },
    /// Serve the rig live to Foxglove (WebSocket): samples, coil commands, telemetry, events,
    /// status, simulator truth and board status, with the recordings' ROS 2 schemas.
    /// Read-only unless --allow-control. Open it in Foxglove: Open connection → Foxglove
    /// WebSocket → ws://HOST:PORT.
    Serve(serve::ServeArgs),
    /// Replay a recording's samples through a running rigd in lock-step (rigctl is the
    /// source) and compare its commands with the recorded ones (--check: exit 1 on any
    /// mismatch). A fresh rigd with the same configuration gives the same commands, bit for
    /// bit; one with another configuration shows what it would have done on this data.
    Replay(replay::ReplayArgs),
    /// Export an MCAP recording: CSV files (one per stream) with --csv, rigd's recorded
    /// configuration (a TOML file for `rigd --config`) with --config.
    Export(export::ExportArgs),
    /// Plot a recording: time history with the coil state shaded, phase plane, energy.
    Plot {
        file: PathBuf,
        /// Output image (.png or .svg).
        #[arg(short, long, value_name = "FILE")]
        out: PathBuf,
    },
    /// Is this PC fit for a rig? Real-time permissions, memory locking, RT throttling,
    /// isolated CPUs, frequency governor, clock source, stale resources of the rig, the
    /// board's serial port (--port), and rigd; with --qualify, a latency qualification of
    /// the machine. Exit 0 when every check passes, 1 otherwise.
    Doctor {
        /// The board's serial port to check access to, e.g. /dev/ttyACM0.
        #[arg(long)]
        port: Option<String>,
        /// {"checks": [{"name", "ok", "detail", "fix"}], "verdict"}, and with --qualify
        /// "qualification": {p50_us, p99_us, p999_us, max_us, late, samples, ...}.
        #[arg(long)]
        json: bool,
        /// Qualify this machine's latency for SECONDS (0 < SECONDS ≤ 3600), like LinuxCNC's
        /// latency-test: samples paced at the rig's rate to an echo with rigd's real-time
        /// options, on a private rig removed afterwards. Passes when at most 0.1 % of the
        /// commands come back after the next sample was due (the shock stage) and the worst
        /// round trip plus the actuation delay stays under 50 % of the App. D delay limit
        /// (the residual law).
        #[arg(long, value_name = "SECONDS", value_parser = rig_client::qualify::parse_seconds)]
        qualify: Option<f64>,
        /// rigd's configuration (TOML) whose rate, delay limit and real-time options the
        /// qualification uses; rigd's defaults without it.
        #[arg(long, value_name = "FILE", requires = "qualify")]
        config: Option<PathBuf>,
    },
    /// The lab's rigs on Zenoh (needs --zenoh): every rig whose rig-bridge is alive, with its
    /// stage, armed, fault, sample rate, ζ live, coil temperature and last event, live in the
    /// terminal; --json prints one snapshot.
    Fleet(lab::fleet::FleetArgs),
    /// Analyse recordings: maximax, residual ζ_eq, SRS of the base pulse; with --on/--off
    /// broadband recordings, transmissibility, natural frequencies, damping and σ (5.1).
    Analyze(analyze::AnalyzeArgs),
}

fn rig_name(r: &str) -> Result<RigName> {
    Ok(RigName::new(r)?)
}

/// An operator command: parsed first (a typing error is not rigd's), then sent, to rigd on
/// this PC or through the lab's Zenoh as the user of --zenoh-config.
fn operator(
    cli: &Cli,
    session: Option<&zenoh::Session>,
    command: &str,
    arg: Option<&str>,
) -> Result<()> {
    let op = Operator::parse(command, arg)?;
    let rig = rig_name(&cli.rig)?;
    let answer = match session {
        Some(session) => {
            let user = lab::user_of(cli.zenoh.zenoh_config.as_deref())?;
            lab::command::send(session, rig.as_str(), user.as_deref(), &op)?
        }
        None => op.send(&mut Ctl::connect(&rig)?)?,
    };
    println!("{answer}");
    Ok(())
}

/// The operator command of a subcommand (its name and argument), if it is one.
fn operator_of(cmd: &Cmd) -> Option<(&'static str, Option<&str>)> {
    Some(match cmd {
        Cmd::Arm {} => ("arm", None),
        Cmd::Disarm {} => ("disarm", None),
        Cmd::Reset {} => ("reset", None),
        Cmd::Mode { mode } => ("mode", Some(mode.as_str())),
        Cmd::Set { assignment } => ("set", Some(assignment.as_str())),
        Cmd::Get { key } => ("get", Some(key.as_str())),
        _ => return None,
    })
}

/// Why a subcommand refuses --zenoh.
const OVER_ZENOH: &str = "--zenoh works with fleet, monitor, record, status, arm, disarm, \
                          reset, mode, set and get; the others run on the rig's PC (without \
                          --zenoh)";

/// The lab's Zenoh session, if --zenoh was given (and the subcommand works over Zenoh: the
/// others are refused before any connection is tried).
fn zenoh_session(cli: &Cli) -> Result<Option<zenoh::Session>> {
    let Some(endpoint) = cli.zenoh.zenoh.as_deref() else {
        return Ok(None);
    };
    let over_zenoh = operator_of(&cli.command).is_some()
        || matches!(
            cli.command,
            Cmd::Fleet(_) | Cmd::Monitor { .. } | Cmd::Record { .. } | Cmd::Status { .. }
        );
    if !over_zenoh {
        bail!("{OVER_ZENOH}");
    }
    lab::open(
        endpoint,
        cli.zenoh.zenoh_config.as_deref(),
        lab::Role::Client,
    )
    .map(Some)
}

fn events(rig: &RigName, follow: bool, alarms: bool) -> Result<()> {
    let node = create_node(
        rig,
        &NodeOptions {
            node_name: "rigctl-events".into(),
        },
    )?;
    let svc = open_topic::<Event>(&node)?;
    let sub = svc
        .subscriber_builder()
        .history_request(<Event as rig_protocol::Topic>::SETTINGS.history_size)
        .buffer_size(1024)
        .create()
        .map_err(|e| anyhow::anyhow!("cannot subscribe {rig}/events: {e:?}"))?;
    if svc.dynamic_config().number_of_publishers() == 0 {
        bail!(
            "rigd is not running on rig {:?} (nobody publishes {rig}/events)",
            rig.as_str()
        );
    }
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    if follow {
        let s = stop.clone();
        ctrlc::set_handler(move || s.store(true, std::sync::atomic::Ordering::Relaxed))?;
    }
    let start = Instant::now();
    let mut seen = 0;
    loop {
        while let Some(e) = sub.receive().map_err(|e| anyhow::anyhow!("{e:?}"))? {
            let e: Event = *e;
            let kind = EventKind::from_u32(e.kind);
            if alarms
                && !matches!(
                    kind,
                    Some(
                        EventKind::Fault
                            | EventKind::Alarm
                            | EventKind::SamplesStopped
                            | EventKind::SamplesSkipped
                            | EventKind::ModelMismatch
                    )
                )
            {
                continue;
            }
            seen += 1;
            let stage = Stage::from_u32(e.stage_to).map_or("?", |s| s.as_str());
            println!(
                "{:>10.4} s  #{:<6} seq {:<9} {:<16} {:<9} {}",
                e.t_ns as f64 * 1e-9,
                e.seq,
                e.sample_seq,
                kind.map_or("?", |k| k.as_str()),
                stage,
                read_text(&e.text)
            );
        }
        if stop.load(std::sync::atomic::Ordering::Relaxed) {
            break;
        }
        if !follow && start.elapsed() > Duration::from_millis(300) {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    if !follow && seen == 0 {
        rig_runtime::say!("no events in the recent history of rig {rig}");
    }
    Ok(())
}

fn run(cli: Cli) -> Result<()> {
    let session = zenoh_session(&cli)?;
    if let Some((command, arg)) = operator_of(&cli.command) {
        return operator(&cli, session.as_ref(), command, arg);
    }
    if let Some(session) = session {
        return run_zenoh(&cli, &session);
    }
    match &cli.command {
        Cmd::Monitor { opts } => monitor::run(&rig_name(&cli.rig)?, opts),
        Cmd::Status { json } => {
            let r = Ctl::connect(&rig_name(&cli.rig)?)?.op(ControlOp::GetStatus)?;
            print_status(&cli.rig, &r.status, *json)
        }
        Cmd::Arm {}
        | Cmd::Disarm {}
        | Cmd::Reset {}
        | Cmd::Mode { .. }
        | Cmd::Set { .. }
        | Cmd::Get { .. } => unreachable!("operator commands are sent before this match"),
        Cmd::Fleet(_) => bail!(
            "fleet lists the lab's rigs on Zenoh: give --zenoh ENDPOINT (the lab's router, e.g. \
             tcp/192.168.1.10:7447)"
        ),
        Cmd::Events { follow, alarms } => events(&rig_name(&cli.rig)?, *follow, *alarms),
        Cmd::Clean {} => clean(&rig_name(&cli.rig)?),
        Cmd::Record { opts } if opts.rigs.is_some() => bail!(
            "--rigs records the lab's rigs on Zenoh: give --zenoh ENDPOINT as well (one PC's \
             recorder takes --rig)"
        ),
        Cmd::Record { opts } => record::run(&rig_name(&cli.rig)?, opts),
        Cmd::Serve(a) => serve::run(&rig_name(&cli.rig)?, a),
        Cmd::Replay(a) => {
            if !replay::run(&rig_name(&cli.rig)?, a)? {
                std::process::exit(1);
            }
            Ok(())
        }
        Cmd::Export(a) => export::run(a),
        Cmd::Plot { file, out } => plot::run(file, out),
        Cmd::Analyze(a) => analyze::run(a),
        Cmd::Doctor {
            port,
            json,
            qualify,
            config,
        } => {
            let rig = rig_name(&cli.rig)?;
            if !doctor::run(&rig, port.as_deref(), *json, *qualify, config.as_deref())? {
                std::process::exit(1);
            }
            Ok(())
        }
    }
}

fn print_status(rig: &str, s: &rig_protocol::RigStatus, json: bool) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string_pretty(&status_json(rig, s))?);
    } else {
        print!("{}", status_text(rig, s));
    }
    Ok(())
}

/// The subcommands that reach a rig through the lab's Zenoh (--zenoh).
fn run_zenoh(cli: &Cli, session: &zenoh::Session) -> Result<()> {
    match &cli.command {
        Cmd::Fleet(a) => lab::fleet::run(session, a),
        Cmd::Monitor { opts } => monitor::run_zenoh(session, &rig_name(&cli.rig)?, opts),
        Cmd::Record { opts } => {
            let rigs = lab::remote::rigs_to_record(session, Some(&cli.rig), opts.rigs.as_deref())?;
            lab::remote::record(session, &rigs, opts, opts.rigs.is_some()).map(drop)
        }
        Cmd::Status { json } => {
            let s = lab::fleet::latest_status(session, &cli.rig)?;
            print_status(&cli.rig, &s, *json)
        }
        _ => bail!("{OVER_ZENOH}"),
    }
}

fn clean(rig: &RigName) -> Result<()> {
    let nodes = rig_runtime::rig_nodes(rig, true)?;
    let alive: Vec<String> = nodes
        .iter()
        .filter(|n| n.alive)
        .map(|n| match n.pid {
            Some(p) => format!("{} (pid {p})", n.name),
            None => n.name.clone(),
        })
        .collect();
    if !alive.is_empty() {
        bail!(
            "rig {rig} has live processes: {}; stop them first (their resources are in use)",
            alive.join(", ")
        );
    }
    let dead = nodes.len();
    let prefix = rig.iceoryx2_prefix();
    let removed = rig_runtime::remove_prefix_resources(&prefix)
        .with_context(|| format!("cannot remove the resources of prefix {prefix}"))?;
    println!(
        "rig {rig}: {dead} dead node(s) cleaned up, {removed} file(s) of prefix {prefix} removed"
    );
    Ok(())
}

fn main() {
    let cli = Cli::parse();
    if let Err(e) = run(cli) {
        // Not eprintln!: stderr may be a terminal that has gone away.
        rig_runtime::say!("rigctl: {e:#}");
        std::process::exit(1);
    }
}
