//! rigd as a library: the control thread, the control server, real-time setup, and the
//! function that wires them together (used by the `rigd` binary and by the demo, `tests/demo`).

pub mod daq;
pub mod rt;
pub mod server;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use crossbeam::channel::bounded;
use crossbeam::queue::ArrayQueue;
use rig_control::config::Config;
use rig_protocol::RigName;

/// Options of one daemon instance.
pub struct DaemonOptions {
    pub rig: RigName,
    pub panic_at_seq: Option<u64>,
    /// Test hook: the control thread sleeps (sample seq, ms).
    pub stall_at_seq: Option<(u64, u64)>,
}

/// A running rigd: its threads and its stop flag.
pub struct Daemon {
    pub stop: Arc<AtomicBool>,
    pub shared: Arc<rt::RtShared>,
    pub rt_report: String,
    rt: Option<JoinHandle<()>>,
    server: Option<JoinHandle<()>>,
    rt_done: Arc<AtomicBool>,
}

/// Starts the control thread and the server; returns once both have created their ports,
/// or the reason they could not (a second rigd on the rig, bad rig name...).
pub fn start(cfg: Config, opt: DaemonOptions, stop: Arc<AtomicBool>) -> Result<Daemon> {
    let (ev_tx, ev_rx) = bounded(8192);
    let status = Arc::new(ArrayQueue::new(1));
    let (req_tx, req_rx) = bounded(16);
    let (resp_tx, resp_rx) = bounded(16);
    let shared = Arc::new(rt::RtShared::default());
    let rt_done = Arc::new(AtomicBool::new(false));

    let (ready_tx, ready_rx) = bounded(2);
    let rt_opts = rt::RtOptions {
        rig: opt.rig.clone(),
        wait: cfg.timing.wait,
        sample_timeout: Duration::from_millis(cfg.safety.sample_timeout_ms),
        panic_at_seq: opt.panic_at_seq,
        stall_at_seq: opt.stall_at_seq,
    };
    let rt_channels = rt::RtChannels {
        events: ev_tx,
        status: status.clone(),
        requests: req_rx,
        responses: resp_tx,
    };
    let rt_cfg = cfg.clone();
    let rt_shared = shared.clone();
    let rt_stop = stop.clone();
    let rt_done2 = rt_done.clone();
    let rt = std::thread::Builder::new()
        .name("rigd-control".into())
        .spawn(move || {
            // Marks the end even if the loop panics, so the server can finish.
            struct Done(Arc<AtomicBool>);
            impl Drop for Done {
                fn drop(&mut self) {
                    self.0.store(true, Ordering::Relaxed);
                }
            }
            let _done = Done(rt_done2);
            rt::run(rt_cfg, rt_opts, rt_channels, rt_shared, rt_stop, ready_tx)
        })
        .context("cannot start the control thread")?;
    let rt_report = match ready_rx.recv_timeout(Duration::from_secs(10)) {
        Ok(rt::Startup::Ready(report)) => report,
        Ok(rt::Startup::Failed(e)) => {
            let _ = rt.join();
            bail!("{e}");
        }
        Err(_) => bail!("the control thread did not start within 10 s"),
    };

    let (sready_tx, sready_rx) = bounded(1);
    let srv_channels = server::ServerChannels {
        events: ev_rx,
        status,
        requests: req_tx,
        responses: resp_rx,
    };
    let srv_shared = shared.clone();
    let srv_stop = stop.clone();
    let srv_done = rt_done.clone();
    let rig = opt.rig.clone();
    let server = std::thread::Builder::new()
        .name("rigd-server".into())
        .spawn(move || {
            server::run(
                rig,
                cfg,
                srv_channels,
                srv_shared,
                srv_stop,
                srv_done,
                sready_tx,
            )
        })
        .context("cannot start the server thread")?;
    match sready_rx.recv_timeout(Duration::from_secs(10)) {
        Ok(Ok(())) => {}
        Ok(Err(e)) => {
            stop.store(true, Ordering::Relaxed);
            let _ = rt.join();
            let _ = server.join();
            bail!("{e}");
        }
        Err(_) => bail!("the server thread did not start within 10 s"),
    }
    Ok(Daemon {
        stop,
        shared,
        rt_report,
        rt: Some(rt),
        server: Some(server),
        rt_done,
    })
}

impl Daemon {
    /// Waits for both threads. Returns an error if the control thread panicked (after it
    /// commanded the safe state).
    pub fn join(mut self) -> Result<()> {
        let rt = self.rt.take().expect("joined once").join();
        self.stop.store(true, Ordering::Relaxed);
        let _ = self.server.take().expect("joined once").join();
        match rt {
            Ok(()) => Ok(()),
            Err(_) => bail!("the control thread panicked; the safe coil state was commanded"),
        }
    }

    pub fn is_finished(&self) -> bool {
        self.rt_done.load(Ordering::Relaxed)
    }

    /// How long ago the control loop last turned (zero before its first turn).
    pub fn control_silence(&self) -> Duration {
        let hb = self.shared.heartbeat_mono_ns.load(Ordering::Relaxed);
        if hb == 0 {
            return Duration::ZERO;
        }
        Duration::from_nanos(rig_protocol::mono_ns().saturating_sub(hb))
    }
}
