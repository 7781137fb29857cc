//! plant-sim: the simulated switchable-stiffness rig.
//!
//! `plant-sim sweep …` runs the model studies that reproduce the thesis's figures;
//! `plant-sim run …` is the simulator process that stands in for the DAQ board.

use plant_sim::{ipc, sim, sweep};

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand};
use rig_protocol::RigName;
use serde_json::json;

use plant_sim::scenario::{Fault, Scenario};

#[derive(Debug, Parser)]
#[command(
    name = "plant-sim",
    version,
    about = "The simulated switchable-stiffness rig: model studies and the simulator process",
    long_about = "The simulated switchable-stiffness shock-isolation rig of the thesis \
                  (Ledezma Ramirez, ISVR).\n\n\
                  `plant-sim sweep ...` prints the model studies as CSV (and draws them with \
                  --plot).\n`plant-sim run ...` publishes <rig>/accel and <rig>/truth over \
                  iceoryx2 and applies <rig>/coil commands, standing in for the DAQ board."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Model studies: CSV on stdout, header first (`--shard I/N`: one share of the grid).
    Sweep(sweep::SweepCmd),
    /// Join the CSVs of a sweep's shards (`plant-sim sweep … --shard I/N`, every I of one N)
    /// into the whole sweep's CSV, on stdout; refuses shards of different grids, missing,
    /// repeated or cut-short ones, by file name.
    Merge {
        /// The shards' CSV files, in any order.
        #[arg(required = true, value_name = "FILE")]
        files: Vec<PathBuf>,
    },
    /// Run the simulated rig as a sample source for rigd (or passive with --coil).
    Run(Box<RunArgs>),
    /// The thesis's experiments on the simulated rig, table by table.
    #[command(subcommand)]
    Study(StudyCmd),
}

#[derive(Debug, Subcommand)]
enum StudyCmd {
    /// Chapter 6: Tables 6.1 (absolute acceleration), 6.2 (displacements, τ/T = 0.44) and 6.3
    /// (total damping) row by row: the thesis's predicted and measured values, the ideal
    /// versed sine of chapter 3, and the thesis's shaker (0, 1, 2 kg added) under the lab's
    /// drive and a matched one, in closed loop with the real pipeline, the shock stage by
    /// threshold or by the circuit's two minima. CSV (every cell's source and window) on
    /// stdout. Columns: table,row_tau_hat,tau_hat,quantity,source,window,value
    #[command(name = "chapter-6")]
    Chapter6 {
        /// Also draw the base pulses (as figs 6.4-6.9): .png or .svg.
        #[arg(long, value_name = "FILE")]
        plot: Option<PathBuf>,
    },
}

#[derive(Debug, Args)]
struct RunArgs {
    /// Rig name: services are <rig>/accel, <rig>/coil, <rig>/truth, ...
    #[arg(long, default_value = "rig")]
    rig: String,
    /// Scenario file (TOML, the fields of the flags below); flags override it.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Rig preset of Table 5.1: nylon-12v, nylon-18v, titanium-12v, titanium-18v.
    #[arg(long)]
    preset: Option<String>,
    /// simple or compound (secondary mass Δm on Δk, clamped by inelastic impacts).
    #[arg(long)]
    model: Option<String>,
    /// Compound model: frequency ratio Ω = ω_s/ω_p (μ from 4.43).
    #[arg(long)]
    omega: Option<f64>,
    /// Override the preset's damping ratio (both coil states), e.g. 0.005 for the delay study.
    #[arg(long)]
    zeta: Option<f64>,
    /// versed-sine, half-sine, rectangular, impulse (a 1 ms tap on the mass that the mass
    /// accelerometer records; alias hammer; --tau sets the contact time), ideal-impulse (an
    /// initial velocity, eq. 2.7), decaying-sine, shaker (the thesis's shaker and its lab
    /// drive, 6.2.2: --added-mass-kg sets the duration), shaker-matched (the two-pulse drive
    /// matched to a shaker of half period τ), random
    /// (broadband 0-200 Hz for identification), sine (a dwell at --freq), sweep (logarithmic,
    /// --from to --to), csv:FILE, none. sine, sweep and random last from the onset to the
    /// end of the run.
    #[arg(long)]
    pulse: Option<String>,
    /// shaker: mass added to the shaker's table, kg (6.2.2: 1 kg gives a 30 ms pulse, 2 kg
    /// 35 ms; default 0, 25 ms).
    #[arg(long, value_name = "KG")]
    added_mass_kg: Option<f64>,
    /// shaker: lab (the thesis's WAV file: 5 ms pulses, the second 0.77 of the first at
    /// 0.025 s, whatever the load; default) or matched (spacing and ratio that cancel the
    /// loaded shaker's ringing, 6.1).
    #[arg(long, value_name = "lab|matched")]
    drive: Option<String>,
    /// shaker, lab drive: the second pulse this long after the first, s (default 0.025).
    #[arg(long, value_name = "SECONDS")]
    drive_spacing: Option<f64>,
    /// shaker, lab drive: the second pulse's amplitude over the first's (default 0.77).
    #[arg(long, value_name = "RATIO")]
    drive_ratio: Option<f64>,
    /// shaker: each drive pulse's length, s (default 0.005).
    #[arg(long, value_name = "SECONDS")]
    drive_width: Option<f64>,
    /// Pulse duration over the coils-on natural period, τ/T.
    #[arg(long, conflicts_with = "tau")]
    tau_hat: Option<f64>,
    /// Pulse duration τ, s.
    #[arg(long)]
    tau: Option<f64>,
    /// versed-sine: peak base displacement ξc (m, default 0.0005); impulse: velocity given to the mass
    /// (m/s, default 0.05); random: rms base acceleration (m/s², default 2); sine, sweep:
    /// base acceleration amplitude (m/s², default 0.6); csv: scale factor; others: peak base
    /// acceleration (m/s²).
    #[arg(long)]
    amplitude: Option<f64>,
    /// sine: the dwell's frequency, Hz.
    #[arg(long, value_name = "HZ")]
    freq: Option<f64>,
    /// sweep: the start frequency, Hz.
    #[arg(long, value_name = "HZ")]
    from: Option<f64>,
    /// sweep: the end frequency, Hz.
    #[arg(long, value_name = "HZ")]
    to: Option<f64>,
    /// sine, sweep: raised-cosine ramp at each end, s (default 0.3).
    #[arg(long, value_name = "SECONDS")]
    ramp: Option<f64>,
    /// Pulse onset, s (default 0.2: the controller sees the rig at rest first).
    #[arg(long)]
    onset: Option<f64>,
    /// Repeat the pulse every this many seconds from the onset on (0: once; versed-sine,
    /// impulse, ideal-impulse). The summary then gives each pulse's ζ_eq under "pulses".
    #[arg(long, value_name = "SECONDS")]
    repeat: Option<f64>,
    /// Length of the run, s (default 2).
    #[arg(long)]
    duration: Option<f64>,
    /// Sample rate, Hz (default 10000).
    #[arg(long)]
    rate: Option<f64>,
    /// Lock-step: wait for the command answering sample n before producing n+1.
    #[arg(long)]
    lockstep: bool,
    /// Real time: publish each sample up to this long after it is due, µs (uniform, seeded
    /// by --seed): a source whose own process wakes late (what the controller's
    /// anticipating wait must absorb).
    #[arg(long, value_name = "US", default_value_t = 0.0)]
    jitter_us: f64,
    /// Pace at this multiple of real time (e.g. 4 runs a 40 s scenario in 10 s wall time;
    /// the sample clock is unchanged). With --lockstep, any value other than 1 also paces
    /// the lock-step (deterministic, and slow enough to watch).
    #[arg(long, default_value_t = 1.0)]
    speed: f64,
    /// Run passive with the coils held on or off (no controller).
    #[arg(long, value_name = "on|off")]
    coil: Option<String>,
    /// Coil state before the first command: on (default) or off.
    #[arg(long, value_name = "on|off")]
    initial_coil: Option<String>,
    /// Coil model: rl (default: L = 2.55 mH, R = 18.82 Ω) or ideal.
    #[arg(long)]
    coil_model: Option<String>,
    /// Actuation delay between a command and the coil, s (transport + driver).
    #[arg(long)]
    delay: Option<f64>,
    /// Sensor noise, g rms (default 0.003); 0 for none.
    #[arg(long)]
    noise: Option<f64>,
    /// The accelerometers' measurement range, g (both channels): they clip there, flagged
    /// saturated, like real ones (default: the ADC's full scale, 10.1 g on the base, 10.7 g
    /// on the mass). Give rigd the same range in [calibration_base] / [calibration_mass]
    /// full_scale_g.
    #[arg(long, value_name = "G")]
    full_scale_g: Option<f64>,
    /// The base accelerometer's range alone, g (over --full-scale-g).
    #[arg(long, value_name = "G")]
    base_full_scale_g: Option<f64>,
    /// The mass accelerometer's range alone, g (over --full-scale-g).
    #[arg(long, value_name = "G")]
    mass_full_scale_g: Option<f64>,
    /// Offset at the mass channel's ADC input, V (the controller must remove it).
    #[arg(long)]
    mass_offset: Option<f64>,
    /// Seed of the sensor noise.
    #[arg(long)]
    seed: Option<u64>,
    /// Fault to inject, KIND[:CHANNEL]@T[+DURATION][*FACTOR], repeatable: drop, stall
    /// (wall-clock pause), crash (exit at T without a word), and the sensor faults, on the
    /// base or mass channel or (no channel) both: nan (mass only by default), saturate (the
    /// rail, flagged), freeze (holds its value, a tenth of the noise left), stuck (an exact
    /// constant), noise (the noise times FACTOR). E.g. freeze:mass@0.4+0.3,
    /// noise:base@0.5+1*8.
    #[arg(long = "fault", value_name = "KIND[:CH]@T[+DUR][*K]")]
    faults: Vec<Fault>,
    /// How to wait for commands in lock-step: event (default) or busy.
    #[arg(long, default_value = "event")]
    wait: String,
    /// Watchdog (real time): coils to the safe state when commands stop for this long, ms.
    #[arg(long, default_value_t = 100)]
    watchdog_ms: u64,
    /// The safe coil state of the watchdog: off (default, de-energised) or on.
    #[arg(long, default_value = "off")]
    safe_coil: String,
    /// Lock-step: after this long without the command for a sample, s, the coils go to the
    /// safe state and the rig runs on in real time; lock-step resumes when a controller
    /// answers again.
    #[arg(long, default_value_t = 5.0)]
    controller_timeout: f64,
    /// How long to wait for a controller to appear before starting, s.
    #[arg(long, default_value_t = 10.0)]
    connect_timeout: f64,
    /// Print a JSON summary on stdout when the run ends.
    #[arg(long)]
    json: bool,
    /// Act as the DAQ board on a pseudo-terminal instead of publishing over iceoryx2: the
    /// first line of stdout is the port's path (/dev/pts/N) for rig-daq --port.
    #[arg(long)]
    serial: bool,
    /// Serial wire format: binary (COBS + CRC-16, default) or ascii.
    #[arg(long, default_value = "binary")]
    serial_format: String,
    /// Keep this symlink pointing at the current port (it changes when the port reopens).
    #[arg(long, value_name = "PATH")]
    link: Option<PathBuf>,
    /// Serial fault: share of the bytes sent that get one bit flipped (e.g. 0.01).
    #[arg(long, default_value_t = 0.0)]
    serial_corrupt: f64,
    /// Serial fault: share of the frames not sent.
    #[arg(long, default_value_t = 0.0)]
    serial_drop: f64,
    /// Serial fault: the board sends nothing during T+D (simulation time), repeatable.
    #[arg(long, value_name = "T+D")]
    serial_stall: Vec<plant_sim::board::Window>,
    /// Serial fault: the port closes at T and reopens after D seconds, repeatable.
    #[arg(long, value_name = "T+D")]
    serial_reopen: Vec<plant_sim::board::Window>,
    /// Real time: SCHED_FIFO priority of the simulation loop (0: normal scheduling). With
    /// it, the loop sleeps on the command wake-up between samples instead of spinning, so
    /// the loop latency it measures is the controller's, not the simulator's scheduling.
    #[arg(long, default_value_t = 0, value_name = "0-99")]
    fifo_priority: i32,
    /// Lock the simulator's memory (mlockall).
    #[arg(long)]
    mlockall: bool,
    /// Pin the simulation loop to this CPU.
    #[arg(long, value_name = "CPU")]
    cpu: Option<usize>,
    /// Print the effective scenario as TOML and exit.
    #[arg(long)]
    print_scenario: bool,
}

fn on_off(name: &str, v: &str) -> Result<f64> {
    match v {
        "on" => Ok(1.0),
        "off" => Ok(0.0),
        _ => anyhow::bail!("{name} {v:?}: use on or off"),
    }
}

/// The scenario file (or the defaults) with the command line's overrides.
fn scenario(a: &RunArgs) -> Result<Scenario> {
    let mut sc = match &a.config {
        Some(p) => Scenario::from_file(p)?,
        None => Scenario::default(),
    };
    macro_rules! set {
        ($field:ident, $v:expr) => {
            if let Some(v) = $v {
                sc.$field = v;
            }
        };
    }
    set!(preset, a.preset.clone());
    set!(model, a.model.clone());
    set!(omega, a.omega);
    if a.zeta.is_some() {
        sc.zeta = a.zeta;
    }
    set!(pulse, a.pulse.clone());
    set!(added_mass_kg, a.added_mass_kg);
    set!(drive, a.drive.clone());
    if a.drive_spacing.is_some() {
        sc.drive_spacing_s = a.drive_spacing;
    }
    if a.drive_ratio.is_some() {
        sc.drive_ratio = a.drive_ratio;
    }
    if a.drive_width.is_some() {
        sc.drive_width_s = a.drive_width;
    }
    if a.tau.is_some() || a.tau_hat.is_some() {
        sc.tau_s = a.tau;
        sc.tau_hat = a.tau_hat;
    }
    if a.amplitude.is_some() {
        sc.amplitude = a.amplitude;
    }
    for (field, v) in [
        (&mut sc.freq_hz, a.freq),
        (&mut sc.from_hz, a.from),
        (&mut sc.to_hz, a.to),
    ] {
        if v.is_some() {
            *field = v;
        }
    }
    set!(ramp_s, a.ramp);
    set!(onset_s, a.onset);
    set!(repeat_s, a.repeat);
    set!(duration_s, a.duration);
    set!(rate_hz, a.rate);
    set!(initial_coil, a.initial_coil.clone());
    set!(coil_model, a.coil_model.clone());
    set!(actuation_delay_s, a.delay);
    set!(noise_g_rms, a.noise);
    for (field, v) in [
        (&mut sc.full_scale_g, a.full_scale_g),
        (&mut sc.base_full_scale_g, a.base_full_scale_g),
        (&mut sc.mass_full_scale_g, a.mass_full_scale_g),
    ] {
        if v.is_some() {
            *field = v;
        }
    }
    set!(mass_offset_v, a.mass_offset);
    set!(seed, a.seed);
    sc.faults.extend(a.faults.iter().copied());
    Ok(sc)
}

/// The simulation loop's real-time options (none asked: nothing applied, nothing said).
fn realtime(a: &RunArgs, wait: ipc::WaitMode) -> Result<rig_runtime::realtime::Report> {
    if !(0..=99).contains(&a.fifo_priority) {
        anyhow::bail!(
            "--fifo-priority {}: [0, 99] (0 = normal scheduling)",
            a.fifo_priority
        );
    }
    let rt_req = rig_runtime::realtime::Request {
        cpu: a.cpu,
        fifo_priority: a.fifo_priority,
        mlockall: a.mlockall,
        // Lock-step busy-polls in --wait busy; real time spins unless under SCHED_FIFO.
        spins: a.lockstep && wait == ipc::WaitMode::Busy,
        // The controller asks for it (timing.cpu_latency_us): the request is the whole
        // machine's, and the plant's options stay those it is given.
        cpu_latency_us: None,
    };
    Ok(if rt_req == rig_runtime::realtime::Request::default() {
        rig_runtime::realtime::Report::default()
    } else {
        let r = rig_runtime::realtime::apply(&rt_req);
        rig_runtime::say!("plant-sim: {}", r.one_line());
        r
    })
}

/// The simulated board's options (--serial).
fn board_options(
    a: &RunArgs,
    safe_level: f64,
    seed: u64,
) -> Result<plant_sim::board::BoardOptions> {
    let format: rig_protocol::wire::Format = a.serial_format.parse().map_err(|_| {
        anyhow::anyhow!("--serial-format {:?}: use binary or ascii", a.serial_format)
    })?;
    if !(0.0..=1.0).contains(&a.serial_corrupt) || !(0.0..=1.0).contains(&a.serial_drop) {
        anyhow::bail!("--serial-corrupt and --serial-drop are probabilities in [0, 1]");
    }
    Ok(plant_sim::board::BoardOptions {
        format,
        link: a.link.clone(),
        watchdog_ms: a.watchdog_ms.min(u16::MAX as u64) as u16,
        safe_level,
        corrupt: a.serial_corrupt,
        drop: a.serial_drop,
        stalls: a.serial_stall.clone(),
        reopens: a.serial_reopen.clone(),
        seed,
        speed: a.speed,
    })
}

fn run(a: RunArgs) -> Result<()> {
    let rig = RigName::new(&a.rig)?;
    let mut sc = scenario(&a)?;
    if a.print_scenario {
        print!("{}", toml::to_string(&sc)?);
        return Ok(());
    }
    let built = sc.build()?;
    let passive_level = a.coil.as_deref().map(|c| on_off("--coil", c)).transpose()?;
    if let Some(level) = passive_level {
        sc.initial_coil = if level > 0.5 { "on" } else { "off" }.into();
    }
    // plant-sim waits for commands, which come when the controller answers: there is no
    // period of theirs to anticipate.
    let wait = ipc::WaitMode::parse(&a.wait)
        .filter(|w| *w != ipc::WaitMode::Anticipate)
        .ok_or_else(|| anyhow::anyhow!("--wait {:?}: use event or busy", a.wait))?;
    let safe_level = on_off("--safe-coil", &a.safe_coil)?;
    let built = if passive_level.is_some() {
        sc.build()?
    } else {
        built
    };
    let mut core = sim::SimCore::new(
        &built,
        sc.rate_hz,
        sc.duration_s,
        sc.onset_s,
        sc.actuation_delay_s,
        &sc.faults,
        sc.seed,
    );
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        ctrlc::set_handler(move || stop.store(true, Ordering::Relaxed))
            .context("cannot install the SIGINT/SIGTERM handler")?;
    }
    if !(a.speed > 0.0 && a.speed <= 1000.0) {
        anyhow::bail!("--speed {}: must be in (0, 1000]", a.speed);
    }
    if !(0.0..=100_000.0).contains(&a.jitter_us) {
        anyhow::bail!("--jitter-us {}: must be in [0, 100000]", a.jitter_us);
    }
    let rt = realtime(&a, wait)?;
    let opts = ipc::IpcOptions {
        rig: rig.clone(),
        lockstep: a.lockstep,
        speed: a.speed,
        speed_paced_lockstep: a.lockstep && a.speed != 1.0,
        passive_level,
        wait,
        resend_after: Duration::from_millis(200),
        controller_timeout: Duration::from_secs_f64(a.controller_timeout.max(0.01)),
        watchdog: Duration::from_millis(a.watchdog_ms.max(1)),
        safe_level,
        connect_timeout: Duration::from_secs_f64(a.connect_timeout.max(0.0)),
        quiet: false,
        event_pacing: rt.flags & rig_runtime::realtime::flags::FIFO != 0,
        jitter: Duration::from_secs_f64(a.jitter_us * 1e-6),
        jitter_seed: sc.seed,
    };
    let started = std::time::Instant::now();
    let mut serial_summary = serde_json::Value::Null;
    if a.serial {
        let bopt = board_options(&a, safe_level, sc.seed)?;
        serial_summary = plant_sim::board::run(&mut core, &bopt, stop, sc.rate_hz)?;
    } else {
        ipc::run(&mut core, &opts, stop)?;
    }
    let wall = started.elapsed().as_secs_f64();
    let stats = core.plant().stats();
    let header = json!({
        "rig": rig.as_str(),
        "preset": built.preset.name(),
        "model": sc.model,
        "pulse": built.pulse_name,
        "sigma": built.rig.sigma(),
        "mode": if passive_level.is_some() { format!("passive-{}", sc.initial_coil) } else { "controlled".into() },
        "lockstep": a.lockstep,
        "rate_hz": sc.rate_hz,
        "duration_s": sc.duration_s,
        "actuation_delay_s": sc.actuation_delay_s,
        "wall_time_s": wall,
        "steps_per_second": core.produced() as f64 / wall.max(1e-9),
    });
    let mut summary = core
        .summary
        .finish_json(header, stats.switches, stats.impacts);
    if a.serial {
        summary["serial"] = serial_summary;
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        rig_runtime::say!(
            "plant-sim: {} samples in {:.2} s, {} commands, {} switches",
            core.produced(),
            wall,
            summary["commands_received"],
            stats.switches
        );
    }
    Ok(())
}

fn merge(files: &[PathBuf]) -> anyhow::Result<()> {
    use std::io::Write;
    let text = plant_sim::shard::merge(files)?;
    let mut out = std::io::stdout().lock();
    out.write_all(text.as_bytes())?;
    out.flush()?;
    Ok(())
}

fn study_chapter6(plot: Option<&std::path::Path>) -> Result<()> {
    let cells = plant_sim::chapter6::study()?;
    print!("{}", plant_sim::chapter6::csv(&cells));
    if let Some(p) = plot {
        plant_sim::chapter6::plot(p)?;
    }
    Ok(())
}

fn main() {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Sweep(s) => sweep::run(s),
        Command::Merge { files } => merge(&files),
        Command::Run(a) => run(*a),
        Command::Study(StudyCmd::Chapter6 { plot }) => study_chapter6(plot.as_deref()),
    };
    if let Err(e) = result {
        rig_runtime::say!("plant-sim: error: {e:#}");
        std::process::exit(2);
    }
}
