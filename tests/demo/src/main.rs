//! `cargo run --release -- demo`: rigd against an embedded simulated rig.
//!
//! Its own package so that the production `rigd` and `rig-daq` link neither the simulator
//! nor the terminal client: the demo is the one program that needs all three.

mod demo;

use clap::{Parser, Subcommand};

#[derive(Debug, Parser)]
#[command(
    name = "rig-demo",
    version,
    about = "rigd against an embedded simulated rig: a passive shock, then the combined \
        strategy, and a comparison. Ends by itself.",
    long_about = "Runs rigd's real control and server threads and plant-sim's simulator in \
        one process, talking over iceoryx2 shared memory exactly as separate processes do: \
        first the passive rig (coils held on), then the combined strategy (6.6), on the \
        thesis's shaker pulse. In a terminal the live monitor shows the runs (paced at real \
        time); otherwise they run in lock-step as fast as possible. `demo` as the first \
        word is accepted, so `cargo run --release -- demo` runs it from the workspace top."
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    args: demo::DemoArgs,
    /// Log filter (tracing syntax), e.g. warn, info, rig_daemon=debug.
    #[arg(long, default_value = "warn", global = true)]
    log: String,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// The demo (the default): the same options as without the word.
    Demo(demo::DemoArgs),
}

fn main() {
    let cli = Cli::parse();
    rig_runtime::log::init(&cli.log, "warn");
    let args = match &cli.command {
        Some(Command::Demo(a)) => a,
        None => &cli.args,
    };
    if let Err(e) = demo::run(args) {
        rig_runtime::say!("rig-demo: error: {e:#}");
        std::process::exit(2);
    }
}
