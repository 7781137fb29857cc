//! The control thread: samples in, pipeline, commands and telemetry out.
//!
//! It owns its own iceoryx2 node and ports (they are not `Send`), and talks to the rest of
//! rigd only through bounded, lock-free queues: events and status snapshots out, operator
//! requests in. It never logs, never blocks on anything but the sample wake-up, and sends the
//! safe coil state on shutdown, on a sample timeout and when it panics.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use crossbeam::channel::{Receiver, Sender};
use crossbeam::queue::ArrayQueue;
use rig_control::config::{Config, WaitMode};
use rig_control::publish::{self, StatusTiming};
use rig_control::{Command, Operator, Outcome, Pipeline, Refusal, SampleIn};
use rig_protocol::{
    AccelSample, CoilCommand, CommandReason, Event, NodeOptions, RigName, RigStatus, Telemetry,
    create_node, mono_ns, open_topic, open_wakeup,
};

/// A request from the control server, applied between two samples.
pub enum ToRt {
    Op { id: u64, op: Operator },
    Config { id: u64, cfg: Box<Config> },
}

/// The control thread's answer.
pub enum FromRt {
    Done {
        id: u64,
        result: Result<(), Refusal>,
        status: RigStatus,
    },
    /// A configuration was swapped in; the old one comes back to be dropped off this thread.
    Applied {
        id: u64,
        old: Box<Config>,
        status: RigStatus,
    },
    Refused {
        id: u64,
        refusal: Refusal,
        returned: Box<Config>,
        status: RigStatus,
    },
}

pub struct RtChannels {
    pub events: Sender<Event>,
    pub status: Arc<ArrayQueue<RigStatus>>,
    pub requests: Receiver<ToRt>,
    pub responses: Sender<FromRt>,
}

/// Counters the control thread shares (read by the server for logs and the demo).
#[derive(Debug, Default)]
pub struct RtShared {
    pub events_dropped: std::sync::atomic::AtomicU64,
    pub safe_state_sent: AtomicBool,
    /// CLOCK_MONOTONIC of the control loop's last turn: the supervisor's view of a stall.
    pub heartbeat_mono_ns: std::sync::atomic::AtomicU64,
    /// Samples skipped because they were older than the sample timeout when received.
    pub stale_skipped: std::sync::atomic::AtomicU64,
}

/// Compute-time statistics: a fixed histogram of 10 ns buckets up to 100 µs per window.
struct ComputeStats {
    buckets: Box<[u32; 10_000]>,
    over: u32,
    n: u32,
    max_ns: u64,
    p99_ns: u64,
}

impl ComputeStats {
    fn new() -> Self {
        Self {
            buckets: Box::new([0; 10_000]),
            over: 0,
            n: 0,
            max_ns: 0,
            p99_ns: 0,
        }
    }

    #[inline]
    fn add(&mut self, ns: u64) {
        let b = (ns / 10) as usize;
        if b < self.buckets.len() {
            self.buckets[b] += 1;
        } else {
            self.over += 1;
        }
        self.n += 1;
        self.max_ns = self.max_ns.max(ns);
    }

    /// Closes the window: computes its p99 and starts a new one.
    fn roll(&mut self) {
        if self.n == 0 {
            return;
        }
        let target = (self.n as f64 * 0.99).ceil() as u32;
        let mut acc = 0;
        self.p99_ns = 100_000;
        for (i, c) in self.buckets.iter().enumerate() {
            acc += c;
            if acc >= target {
                self.p99_ns = (i as u64 + 1) * 10;
                break;
            }
        }
        self.buckets.fill(0);
        self.over = 0;
        self.n = 0;
    }
}

pub struct RtOptions {
    pub rig: RigName,
    pub wait: WaitMode,
    pub sample_timeout: Duration,
    /// Test hook: panic while processing this sample (checks the panic path's safe state).
    pub panic_at_seq: Option<u64>,
    /// Test hook: the control thread sleeps (sample seq, ms) — a stuck thread.
    pub stall_at_seq: Option<(u64, u64)>,
}

/// How the control thread's start went.
pub enum Startup {
    /// Ports created; the real-time report line.
    Ready(String),
    Failed(String),
}

/// Creates the control thread's ports and runs the loop until `stop`. `ready` receives
/// `Ok` once the ports exist (or the reason they could not be created).
pub fn run(
    cfg: Config,
    opt: RtOptions,
    ch: RtChannels,
    shared: Arc<RtShared>,
    stop: Arc<AtomicBool>,
    ready: Sender<Startup>,
) {
    let setup = || -> Result<_, String> {
        let node = create_node(
            &opt.rig,
            &NodeOptions {
                node_name: "rigd".into(),
            },
        )
        .map_err(|e| e.to_string())?;
        let coil = open_topic::<CoilCommand>(&node).map_err(|e| e.to_string())?;
        // The coil service admits exactly one publisher: this is what refuses a second rigd.
        let coil_pub = coil.publisher_builder().create().map_err(|e| {
            format!(
                "cannot drive {r}/coil ({e:?}): another controller already publishes the coil \
                 commands of rig {r:?}; only one rigd may run per rig (stop it, or use another \
                 --rig)",
                r = opt.rig.as_str()
            )
        })?;
        let coil_notifier = open_wakeup::<CoilCommand>(&node)
            .map_err(|e| e.to_string())?
            .notifier_builder()
            .create()
            .map_err(|e| format!("coil wake-up notifier: {e:?}"))?;
        let accel = open_topic::<AccelSample>(&node).map_err(|e| e.to_string())?;
        let accel_sub = accel
            .subscriber_builder()
            .buffer_size(rig_protocol::service::ACCEL_BUFFER)
            .create()
            .map_err(|e| format!("cannot subscribe {}/accel: {e:?}", opt.rig))?;
        let accel_listener = open_wakeup::<AccelSample>(&node)
            .map_err(|e| e.to_string())?
            .listener_builder()
            .create()
            .map_err(|e| format!("accel wake-up listener: {e:?}"))?;
        let telemetry = open_topic::<Telemetry>(&node).map_err(|e| e.to_string())?;
        let telemetry_pub = telemetry
            .publisher_builder()
            .create()
            .map_err(|e| format!("cannot publish {}/telemetry: {e:?}", opt.rig))?;
        Ok((
            node,
            coil_pub,
            coil_notifier,
            accel_sub,
            accel_listener,
            telemetry_pub,
        ))
    };
    let (node, coil_pub, coil_notifier, accel_sub, accel_listener, telemetry_pub) = match setup() {
        Ok(p) => p,
        Err(e) => {
            let _ = ready.send(Startup::Failed(e));
            return;
        }
    };
    let rt = match cfg.timing.apply_realtime(cfg.timing.wait == WaitMode::Busy) {
        Ok(rt) => rt,
        Err(e) => {
            let _ = ready.send(Startup::Failed(e));
            return;
        }
    };
    let realtime_bits = rt.flags;
    let _ = ready.send(Startup::Ready(rt.one_line()));
    let _node = node;

    let mut pipe = Pipeline::new(cfg);
    let mut out = Outcome::default();
    let mut stats = ComputeStats::new();
    let started = Instant::now();
    let mut window = Instant::now();
    // The first status goes out at once: rigctl status must never see an empty one.
    let mut last_status = Instant::now() - Duration::from_secs(1);
    let mut last_sample = Instant::now();
    let mut window_samples = 0u64;
    let mut rate_hz = 0.0;
    let mut last_turn = Instant::now();
    let timeout_ns = opt.sample_timeout.as_nanos() as u64;

    let full_status = |pipe: &Pipeline, stats: &ComputeStats, rate_hz: f64| -> RigStatus {
        let timing = StatusTiming {
            uptime_s: started.elapsed().as_secs_f64(),
            sample_rate_hz: rate_hz,
            compute_p99_ns: stats.p99_ns,
            compute_max_ns: stats.max_ns,
            realtime: realtime_bits,
        };
        publish::status(&pipe.status(), &timing)
    };
    let send_cmd = |cmd: &Command| {
        let _ = coil_pub.send_copy(publish::command(cmd, mono_ns()));
        let _ = coil_notifier.notify();
    };
    let push_events = |out: &Outcome, shared: &RtShared| {
        for e in out.events() {
            if ch.events.try_send(publish::event(e, mono_ns())).is_err() {
                shared.events_dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    };

    let body = AssertUnwindSafe(|| {
        while !stop.load(Ordering::Relaxed) {
            // A loop that stood still longer than the sample timeout (process stopped,
            // thread starved) had its commands stop: the plant's watchdog made the coils safe
            // meanwhile, and what waits in the queue is history. Safe state, fresh start.
            let turn = Instant::now();
            let gap = turn - last_turn;
            last_turn = turn;
            shared.heartbeat_mono_ns.store(mono_ns(), Ordering::Relaxed);
            if gap > opt.sample_timeout && pipe.control_stalled(&mut out, gap.as_secs_f64() * 1e3) {
                send_cmd(&out.command);
                push_events(&out, &shared);
                shared.safe_state_sent.store(true, Ordering::Relaxed);
            }
            // Operator requests, at a sample boundary.
            while let Ok(req) = ch.requests.try_recv() {
                let resp = match req {
                    ToRt::Op { id, op } => {
                        let result = pipe.operator(op, &mut out);
                        push_events(&out, &shared);
                        FromRt::Done {
                            id,
                            result,
                            status: full_status(&pipe, &stats, rate_hz),
                        }
                    }
                    ToRt::Config { id, cfg } => match pipe.apply_config(cfg, &mut out) {
                        Ok(old) => {
                            push_events(&out, &shared);
                            FromRt::Applied {
                                id,
                                old,
                                status: full_status(&pipe, &stats, rate_hz),
                            }
                        }
                        Err((refusal, returned)) => FromRt::Refused {
                            id,
                            refusal,
                            returned,
                            status: full_status(&pipe, &stats, rate_hz),
                        },
                    },
                };
                // The server waits for this answer; a full queue means it gave up already.
                let _ = ch.responses.try_send(resp);
            }

            let mut got = 0u32;
            while let Ok(Some(sample)) = accel_sub.receive() {
                let recv = mono_ns();
                let s: AccelSample = *sample;
                drop(sample);
                got += 1;
                last_sample = Instant::now();
                if s.publish_mono_ns != 0 && recv.saturating_sub(s.publish_mono_ns) > timeout_ns {
                    // Too old to act on (its command would reach the coils a timeout late):
                    // the pipeline sees the gap and restarts its estimates.
                    shared.stale_skipped.fetch_add(1, Ordering::Relaxed);
                    continue;
                }
                if opt.panic_at_seq == Some(s.seq) {
                    panic!("test hook: panic injected at sample {}", s.seq);
                }
                if let Some((seq, ms)) = opt.stall_at_seq
                    && seq == s.seq
                {
                    std::thread::sleep(Duration::from_millis(ms));
                }
                let t0 = Instant::now();
                pipe.process(
                    &SampleIn {
                        seq: s.seq,
                        t_ns: s.t_ns,
                        base_accel_mps2: s.base_accel_mps2,
                        mass_accel_mps2: s.mass_accel_mps2,
                        flags: s.flags,
                    },
                    &mut out,
                );
                let compute = t0.elapsed().as_nanos() as u64;
                send_cmd(&out.command);
                if !out.duplicate {
                    stats.add(compute);
                    let age = recv.saturating_sub(s.publish_mono_ns);
                    let _ = telemetry_pub.send_copy(publish::telemetry(&out.report, compute, age));
                    push_events(&out, &shared);
                    window_samples += 1;
                }
            }

            if got == 0 {
                if last_sample.elapsed() > opt.sample_timeout && pipe.samples_stopped(&mut out) {
                    send_cmd(&out.command);
                    push_events(&out, &shared);
                    shared.safe_state_sent.store(true, Ordering::Relaxed);
                }
                match opt.wait {
                    WaitMode::Busy => std::hint::spin_loop(),
                    WaitMode::Event => {
                        // 1 ms turns keep the sample timeout and operator requests prompt; with
                        // the samples stopped, 10 ms (the source's notification still wakes
                        // the thread at once): a rigd whose source is gone idles at ~0.3 %.
                        let turn = if pipe.is_stopped() { 10 } else { 1 };
                        if accel_listener
                            .timed_wait(|_| {}, Duration::from_millis(turn))
                            .is_err()
                        {
                            // A wait that fails at once would make this SCHED_FIFO thread
                            // spin and starve its core: wait the turn out by sleeping.
                            std::thread::sleep(Duration::from_millis(turn));
                        }
                    }
                }
            }

            if window.elapsed() >= Duration::from_secs(1) {
                stats.roll();
                rate_hz = window_samples as f64 / window.elapsed().as_secs_f64();
                window_samples = 0;
                window = Instant::now();
            }
            if last_status.elapsed() >= Duration::from_millis(100) {
                last_status = Instant::now();
                ch.status.force_push(full_status(&pipe, &stats, rate_hz));
            }
        }
    });
    let result = catch_unwind(body);
    // Whatever ended the loop (stop request or panic), the coils go to the safe state.
    let cmd = pipe.safe_command(CommandReason::Shutdown);
    send_cmd(&cmd);
    shared.safe_state_sent.store(true, Ordering::Relaxed);
    // Give the subscribers a moment: a port dropped right after sending may lose the sample.
    std::thread::sleep(Duration::from_millis(20));
    ch.status.force_push(full_status(&pipe, &stats, rate_hz));
    if let Err(panic) = result {
        std::panic::resume_unwind(panic);
    }
}
