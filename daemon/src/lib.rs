//! rigd as a library: the control thread, the control server, real-time setup, and the
//! function that wires them together (used by the `rigd` binary and by the demo, `tests/demo`).

pub mod daq;
pub mod ident;
pub mod notify;
pub mod rt;
pub mod server;
pub mod state;

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{Result, bail};
use crossbeam::channel::bounded;
use crossbeam::queue::ArrayQueue;
use rig_control::config::Config;
use rig_protocol::RigName;
use rig_runtime::freeze::{Witness, WitnessOptions};
use rig_runtime::lifecycle::{self, Running};

/// rigd's freeze witness: it only has to tell stalls of the sample timeout's size (≥ 20 ms)
/// from the machine's, so it looks every 2 ms (0.6 % of a core per CPU on this project's VM,
/// where the rest of an idle rigd takes ~1 %) and counts wakes over 5 ms late; SCHED_FIFO
/// above the control thread whatever `timing.realtime` says (a sleeper, it takes nothing
/// from the loop).
const WITNESS: WitnessOptions = WitnessOptions {
    period: Duration::from_millis(2),
    min_gap: Duration::from_millis(5),
    priority: 98,
    capacity: 4096,
};

/// Options of one daemon instance.
pub struct DaemonOptions {
    pub rig: RigName,
    /// The end-to-end tests' faults ([`rt::TestHooks`]; default: none).
    pub hooks: rt::TestHooks,
    /// Where the state file is kept ([`state`]); `None`: nowhere (nothing carried over to
    /// the next rigd, and nothing found from the last).
    pub state_dir: Option<PathBuf>,
    /// The coils are known to be at the ambient temperature (the rig stood unpowered for
    /// several thermal time constants): otherwise, with no snapshot to trust, rigd assumes
    /// them at the warning temperature.
    pub coils_at_ambient: bool,
}

/// A running rigd: its threads and its stop flag.
pub struct Daemon {
    pub stop: Arc<AtomicBool>,
    pub shared: Arc<rt::RtShared>,
    pub rt_report: String,
    /// The freeze witness (`None` if its threads could not start), and how it runs.
    pub witness: Option<Arc<Witness>>,
    rt: Running<rt::RtTask>,
    server: Running<server::ServerTask>,
    ident: Running<ident::IdentTask>,
    state: Running<state::StateTask>,
}

/// Starts the control thread and the server; returns once both have created their ports,
/// or the reason they could not (a second rigd on the rig, bad rig name...).
pub fn start(cfg: Config, opt: DaemonOptions, stop: Arc<AtomicBool>) -> Result<Daemon> {
    let (ev_tx, ev_rx) = bounded(8192);
    let status = Arc::new(ArrayQueue::new(1));
    let (req_tx, req_rx) = bounded(16);
    let (resp_tx, resp_rx) = bounded(16);
    let (feed_tx, feed_rx) = bounded(ident::FEED_QUEUE);
    let (fits_tx, fits_rx) = bounded(8);
    let shared = Arc::new(rt::RtShared::default());
    let model = rig_control::identify::model_of(&cfg.rig.params());
    let (ident, ()) = lifecycle::spawn("rigd-identify", stop.clone(), move || {
        Ok(ident::IdentTask::new(feed_rx, fits_tx, model))
    })?;

    // What the last rigd left: judged here, the state carried on at the first sample.
    let config_toml: Arc<str> = cfg.to_toml().into();
    let pipe = rig_control::Pipeline::new(cfg.clone());
    let found = state::find(opt.state_dir.as_deref(), &opt.rig, &config_toml);
    let file = opt
        .state_dir
        .as_deref()
        .map_or("no state directory".into(), |d| {
            state::state_file(d, &opt.rig).display().to_string()
        });
    let coils = state::coil_start(&found, &pipe, state::unix_ns(), opt.coils_at_ambient);
    let resume = match found {
        state::Found::Full { snap, differs } => {
            tracing::info!(
                "{file}: snapshot at seq {} of rig {}, stage {}; carried on if the first \
                 sample continues its source session{}",
                snap.header.last_seq,
                snap.header.rig,
                snap.header.stage,
                if differs.is_empty() {
                    String::new()
                } else {
                    format!(
                        ", under this configuration (it was made with other {})",
                        differs.join(", ")
                    )
                }
            );
            Some((snap, !differs.is_empty()))
        }
        state::Found::HeaderOnly { why, .. } => {
            tracing::warn!("{file}: its state not carried on: {why}");
            None
        }
        state::Found::Refused(why) => {
            tracing::warn!("{file}: {why}");
            None
        }
        state::Found::Nothing(why) => {
            tracing::info!("{file}: {why}, a cold start");
            None
        }
    };
    let (slots, slot_return) = state::slot_pool(&pipe);
    let rt_opts = rt::RtOptions {
        rig: opt.rig.clone(),
        wait: cfg.timing.wait,
        sample_timeout: Duration::from_millis(cfg.safety.sample_timeout_ms),
        hooks: opt.hooks,
        config_toml,
        resume,
        coils,
    };
    let rt_channels = rt::RtChannels {
        events: ev_tx,
        status: status.clone(),
        requests: req_rx,
        responses: resp_tx,
        ident_feed: feed_tx,
        ident_fits: fits_rx,
        slots,
    };
    let rt_shared = shared.clone();
    let (rt, report) = lifecycle::spawn("rigd-control", stop.clone(), move || {
        rt::RtTask::open(pipe, rt_opts, rt_channels, rt_shared)
    })?;
    let (state_rig, state_dir, state_rt_done) =
        (opt.rig.clone(), opt.state_dir.clone(), rt.finished());
    let started = lifecycle::spawn("rigd-state", stop.clone(), move || {
        state::StateTask::open(state_rig, slot_return, state_dir, state_rt_done)
    });
    let state = match started {
        Ok((state, ())) => state,
        Err(e) => {
            stop.store(true, Ordering::Relaxed);
            let _ = rt.join();
            return Err(e.into());
        }
    };

    let witness = Witness::start(WITNESS).ok().map(Arc::new);
    let srv_channels = server::ServerChannels {
        events: ev_rx,
        status,
        requests: req_tx,
        responses: resp_rx,
        witness: witness.clone(),
    };
    let (rig, srv_shared, rt_done) = (opt.rig.clone(), shared.clone(), rt.finished());
    let started = lifecycle::spawn("rigd-server", stop.clone(), move || {
        server::ServerTask::open(rig, cfg, srv_channels, srv_shared, rt_done)
    });
    let server = match started {
        Ok((server, ())) => server,
        Err(e) => {
            stop.store(true, Ordering::Relaxed);
            let _ = rt.join();
            let _ = state.join();
            return Err(e.into());
        }
    };
    Ok(Daemon {
        stop,
        shared,
        rt_report: report.one_line(),
        witness,
        rt,
        server,
        ident,
        state,
    })
}

impl Daemon {
    /// Waits for both threads; returns what the control thread's wait did. An error if the
    /// control thread panicked (after it commanded the safe state).
    pub fn join(self) -> Result<rig_runtime::wait::WaitStats> {
        let rt = self.rt.join();
        self.stop.store(true, Ordering::Relaxed);
        let _ = self.server.join();
        let _ = self.ident.join();
        let _ = self.state.join();
        match rt {
            Ok(Ok(stats)) => Ok(stats),
            Ok(Err(never)) => match never {},
            Err(_) => bail!("the control thread panicked; the safe coil state was commanded"),
        }
    }

    pub fn is_finished(&self) -> bool {
        self.rt.is_finished()
    }

    /// How long ago the control loop last turned (zero before its first turn).
    pub fn control_silence(&self) -> Duration {
        let hb = self.shared.heartbeat_mono_ns.load(Ordering::Relaxed);
        if hb == 0 {
            return Duration::ZERO;
        }
        Duration::from_nanos(rig_runtime::mono_ns().saturating_sub(hb))
    }
}
