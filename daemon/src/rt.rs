//! The control thread: samples in, pipeline, commands and telemetry out.
//!
//! It owns its own iceoryx2 node and ports (they are not `Send`), and talks to the rest of
//! rigd only through bounded, lock-free queues: events and status snapshots out, operator
//! requests in. It never logs, never blocks on anything but the sample wake-up, and sends the
//! safe coil state on shutdown, on a sample timeout and when it panics (its [`Task::safe`],
//! which the lifecycle runs however the loop ends).

use std::convert::Infallible;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use crossbeam::channel::{Receiver, Sender};
use crossbeam::queue::ArrayQueue;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::ipc;
use rig_control::config::{Config, WaitMode};
use rig_control::decayfit::DecayFit;
use rig_control::identify::Feed;
use rig_control::publish::{self, StatusTiming};
use rig_control::snapshot::{self, Reason, Snapshot};
use rig_control::{Command, Operator, Outcome, Pipeline, PipelineState, Refusal, SampleIn};
use rig_protocol::service::ACCEL_BUFFER;
use rig_protocol::{
    AccelSample, CoilCommand, CommandReason, Event, RigName, RigStatus, Stage, Telemetry,
};
use rig_runtime::lifecycle::{
    Flow, OpenError, Task, exclusive_publisher, listener, node, notifier, publisher, subscriber,
};
use rig_runtime::{RigNode, mono_ns, realtime, wait};

use crate::state::{CoilStart, SlotPool};

/// A request from the control server, applied between two samples.
pub enum ToRt {
    Op {
        id: u64,
        op: Operator,
    },
    /// A new configuration and its `--print-config` text (the snapshots carry it).
    Config {
        id: u64,
        cfg: Box<Config>,
        toml: Arc<str>,
    },
    /// Take a snapshot now.
    Snapshot {
        id: u64,
    },
    /// Carry on from this snapshot (a replay's seed; the server checked its configuration
    /// and that no source runs); `reconfigure`: it was made with other run-time parameters.
    Seed {
        id: u64,
        snap: Box<Snapshot>,
        reconfigure: bool,
    },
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
        old_toml: Arc<str>,
        status: RigStatus,
    },
    /// A snapshot was taken (false: no slot was free) or a seed adopted (`Err`: why not);
    /// the seed comes back to be dropped off this thread.
    Snapshot {
        id: u64,
        taken: bool,
        status: RigStatus,
    },
    Seeded {
        id: u64,
        result: Result<(), &'static str>,
        returned: Box<Snapshot>,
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
    /// The samples of the residual decays to the identification thread, its fits back.
    pub ident_feed: Sender<Feed>,
    pub ident_fits: Receiver<Option<DecayFit>>,
    /// Snapshots out in preallocated slots ([`crate::state`]).
    pub slots: SlotPool,
}

/// Counters the control thread shares (read by the server for logs and the demo).
#[derive(Debug, Default)]
pub struct RtShared {
    /// Events the server's queue had no room for.
    pub events_dropped: std::sync::atomic::AtomicU64,
    /// Events the pipeline dropped because one sample raised more than it holds
    /// (`rig_control::outcome::MAX_EVENTS`).
    pub events_over_limit: std::sync::atomic::AtomicU64,
    pub safe_state_sent: AtomicBool,
    /// CLOCK_MONOTONIC of the control loop's last turn: the supervisor's view of a stall.
    pub heartbeat_mono_ns: std::sync::atomic::AtomicU64,
    /// Samples skipped because they were older than the sample timeout when received.
    pub stale_skipped: std::sync::atomic::AtomicU64,
    /// The stage (`rig_protocol::Stage` as u32) and the sample rate (f64 bits) of the last
    /// status, for the service manager's status line.
    pub stage: std::sync::atomic::AtomicU32,
    pub rate_hz_bits: std::sync::atomic::AtomicU64,
    /// Snapshots not taken because every slot was still with the state thread.
    pub snapshots_skipped: std::sync::atomic::AtomicU64,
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
    /// The end-to-end tests' faults (acted on only with the `test-hooks` feature).
    pub hooks: TestHooks,
    /// The configuration's `--print-config` text (carried by every snapshot).
    pub config_toml: Arc<str>,
    /// The snapshot a restarted rigd carries on from if its first sample continues the
    /// snapshot's source session, and how the coils' temperature starts.
    pub resume: Option<(Box<Snapshot>, bool)>,
    pub coils: CoilStart,
}

/// Faults the end-to-end tests inject into the control thread. rigd reads them from the
/// environment only when built with the `test-hooks` feature (the test package's build); the
/// rigd a user builds or installs has no such branch in its loop.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TestHooks {
    /// Panic while processing this sample (checks the panic path's safe state).
    pub panic_at_seq: Option<u64>,
    /// The control thread sleeps (sample seq, ms): a stuck thread.
    pub stall_at_seq: Option<(u64, u64)>,
    /// rigd kills itself with SIGKILL at this sample (a crash at an exact point of a run:
    /// no safe step, no last snapshot).
    pub kill_at_seq: Option<u64>,
}

impl TestHooks {
    /// `RIGD_TEST_PANIC_AT_SEQ=<seq>`, `RIGD_TEST_STALL_AT_SEQ=<seq>:<ms>` and
    /// `RIGD_TEST_KILL_AT_SEQ=<seq>`; none without the `test-hooks` feature.
    #[cfg(not(feature = "test-hooks"))]
    pub fn from_env() -> Self {
        Self::default()
    }

    /// `RIGD_TEST_PANIC_AT_SEQ=<seq>`, `RIGD_TEST_STALL_AT_SEQ=<seq>:<ms>` and
    /// `RIGD_TEST_KILL_AT_SEQ=<seq>`.
    #[cfg(feature = "test-hooks")]
    pub fn from_env() -> Self {
        let panic_at_seq = std::env::var("RIGD_TEST_PANIC_AT_SEQ")
            .ok()
            .and_then(|v| v.parse().ok());
        let stall_at_seq = std::env::var("RIGD_TEST_STALL_AT_SEQ").ok().and_then(|v| {
            let (seq, ms) = v.split_once(':')?;
            Some((seq.parse().ok()?, ms.parse().ok()?))
        });
        let kill_at_seq = std::env::var("RIGD_TEST_KILL_AT_SEQ")
            .ok()
            .and_then(|v| v.parse().ok());
        Self {
            panic_at_seq,
            stall_at_seq,
            kill_at_seq,
        }
    }

    /// Acts on sample `seq`, on the control thread.
    #[cfg(feature = "test-hooks")]
    fn at(&self, seq: u64) {
        if self.panic_at_seq == Some(seq) {
            panic!("test hook: panic injected at sample {seq}");
        }
        if let Some((at, ms)) = self.stall_at_seq
            && at == seq
        {
            std::thread::sleep(Duration::from_millis(ms));
        }
        if self.kill_at_seq == Some(seq) {
            // SAFETY: kill(2) on this process; nothing after it runs.
            unsafe {
                libc::kill(libc::getpid(), libc::SIGKILL);
            }
        }
    }
}

/// The control thread as a [`Task`]: its ports, the pipeline and the loop's bookkeeping.
/// Opened on the control thread itself (iceoryx2's ports are not `Send`).
pub struct RtTask {
    coil_pub: Publisher<ipc::Service, CoilCommand, ()>,
    coil_notifier: Notifier<ipc::Service>,
    accel_sub: Subscriber<ipc::Service, AccelSample, ()>,
    accel_listener: Listener<ipc::Service>,
    telemetry_pub: Publisher<ipc::Service, Telemetry, ()>,
    _node: RigNode,
    realtime: realtime::Report,
    /// How the loop waits for the next sample (`timing.wait`).
    waiter: wait::Waiter,
    opt: RtOptions,
    ch: RtChannels,
    shared: Arc<RtShared>,
    pipe: Pipeline,
    out: Outcome,
    stats: ComputeStats,
    started: Instant,
    /// Start of the current 1 s window of the rate and compute statistics.
    window: Instant,
    window_samples: u64,
    rate_hz: f64,
    last_status: Instant,
    last_sample: Instant,
    last_turn: Instant,
    timeout_ns: u64,
    /// A feed could not be queued: the identification must drop the decay under way.
    ident_abort: bool,
    /// The samples skipped as too old since the last one taken: first, last seq, count. The
    /// run is one event when it ends (a fresh sample, or a turn without samples).
    stale_run: Option<(u64, u64, u64)>,
    /// Sample time of the last snapshot and the stage it saw.
    last_snapshot_t_ns: Option<u64>,
    last_stage: Stage,
    /// The snapshot judged at the first sample, kept afterwards (never dropped on this thread).
    resume: Option<(Box<Snapshot>, bool)>,
    judged: Option<Box<Snapshot>>,
    /// Seeded and waiting for the first sample: the sample timeout does not run (there is no
    /// source yet, and a stop would not be in the recording the seed came from).
    awaiting_first_sample: bool,
}

/// Sample time between two periodic snapshots (10 Hz), ns.
const SNAPSHOT_PERIOD_NS: u64 = 100_000_000;

impl RtTask {
    /// Creates the control thread's ports and applies its real-time options.
    pub fn open(
        pipe: Pipeline,
        mut opt: RtOptions,
        ch: RtChannels,
        shared: Arc<RtShared>,
    ) -> Result<Self, OpenError> {
        let cfg = pipe.config();
        let node = node(&opt.rig, "rigd")?;
        // The coil service admits exactly one publisher: this is what refuses a second rigd.
        let coil_pub = exclusive_publisher::<CoilCommand>(&node, "rigd")?;
        let coil_notifier = notifier::<CoilCommand>(&node)?;
        let accel_sub = subscriber::<AccelSample>(&node, ACCEL_BUFFER, None)?;
        let accel_listener = listener::<AccelSample>(&node)?;
        let telemetry_pub = publisher::<Telemetry>(&node)?;
        // The anticipating wait polls at most half of every second: it needs no exemption
        // from SCHED_FIFO under RT throttling (`rig_runtime::wait::Waiter`).
        let realtime = rig_runtime::realtime::apply_timing(&cfg.timing, opt.wait == WaitMode::Busy)
            .map_err(|reason| OpenError::RealtimeRefused { reason })?;
        let now = Instant::now();
        let resume = opt.resume.take();
        let mut task = Self {
            coil_pub,
            coil_notifier,
            accel_sub,
            accel_listener,
            telemetry_pub,
            _node: node,
            realtime,
            waiter: wait::Waiter::new(opt.wait),
            timeout_ns: opt.sample_timeout.as_nanos() as u64,
            opt,
            ch,
            shared,
            pipe,
            out: Outcome::default(),
            stats: ComputeStats::new(),
            started: now,
            window: now,
            window_samples: 0,
            rate_hz: 0.0,
            // The first status goes out at once: rigctl status must never see an empty one.
            last_status: now - Duration::from_secs(1),
            last_sample: now,
            last_turn: now,
            ident_abort: false,
            stale_run: None,
            last_snapshot_t_ns: None,
            last_stage: Stage::Idle,
            resume,
            judged: None,
            awaiting_first_sample: false,
        };
        // The temperature at once (the status shows it before any sample); its event now,
        // or at the first sample when a snapshot may be carried on: its events then
        // continue the numbering of the rigd that wrote it.
        task.start_coils(task.resume.is_none());
        Ok(task)
    }

    /// The coils' temperature at start ([`crate::state::coil_start`]), with its event.
    fn start_coils(&mut self, event: bool) {
        let (p, out) = (&mut self.pipe, &mut self.out);
        match &self.opt.coils {
            CoilStart::Ambient => {}
            CoilStart::Carried {
                temperature_c: t,
                warned,
                gap_s,
            } => {
                p.set_coil_temperature(*t, *warned);
                if !event {
                    return;
                }
                p.state_event(
                    out,
                    *t,
                    format_args!(
                        "coils at {t:.1} °C from the snapshot of {gap_s:.1} s ago (the model \
                         since: driven 0.2 s, then safe)"
                    ),
                );
            }
            CoilStart::AssumedHot { why } => {
                let warn = p.config().coil.warn_temperature_c;
                p.set_coil_temperature(warn, true);
                if !event {
                    return;
                }
                p.state_event(
                    out,
                    warn,
                    format_args!(
                        "coils assumed at {warn:.1} °C (the warning) until the model cools \
                         them: {why}"
                    ),
                );
            }
        }
        self.push_events();
    }

    /// The first sample after start-up: the snapshot found at start is carried on when the
    /// sample continues its source session ([`snapshot::continues`]), with its event; its
    /// coils coast at the safe level over the gap the source's watchdog held.
    fn judge_resume(&mut self, s: &SampleIn) {
        let Some((snap, reconfigure)) = self.resume.take() else {
            return;
        };
        let h = &snap.header;
        match snapshot::continues(h, snap.state.period_s(), s) {
            Ok(()) => {
                self.restore(&snap.state, reconfigure);
                self.pipe.coast_coils_to(s.t_ns);
                let gap_s = (s.t_ns - h.last_t_ns) as f64 * 1e-9;
                self.pipe.state_event(
                    &mut self.out,
                    h.last_seq as f64,
                    format_args!(
                        "carried on from the snapshot at seq {} ({:.3} s before seq {}, stage \
                         {}): no re-zeroing",
                        h.last_seq, gap_s, s.seq, h.stage
                    ),
                );
            }
            Err(why) => {
                self.pipe.state_event(
                    &mut self.out,
                    h.last_seq as f64,
                    format_args!(
                        "snapshot at seq {} not carried on, a cold start: {why}",
                        h.last_seq
                    ),
                );
                self.push_events();
                self.start_coils(true);
            }
        }
        self.push_events();
        self.judged = Some(snap);
    }

    /// The pipeline carries on from `st`; the stage it is in is no stage change.
    fn restore(&mut self, st: &PipelineState, reconfigure: bool) {
        if reconfigure {
            self.pipe.restore_reconfigured(st);
        } else {
            self.pipe.restore(st);
        }
        self.last_stage = st.stage();
    }

    /// A snapshot into a free slot for the state thread (none free: skipped, counted).
    fn take_snapshot(&mut self, reason: Reason) -> bool {
        self.last_snapshot_t_ns = Some(self.pipe.status().last_t_ns);
        let Ok(mut slot) = self.ch.slots.free.try_recv() else {
            self.shared
                .snapshots_skipped
                .fetch_add(1, Ordering::Relaxed);
            return false;
        };
        self.pipe.save(&mut slot.state);
        slot.reason = reason;
        slot.config = Some(self.opt.config_toml.clone());
        // The pool holds no more slots than the queue: this never fails.
        let _ = self.ch.slots.full.try_send(slot);
        true
    }

    /// After a sample: the 10 Hz snapshot (sample time) and one at every stage change.
    fn schedule_snapshot(&mut self, t_ns: u64) {
        let stage = self.out.report.stage;
        if stage != self.last_stage {
            self.last_stage = stage;
            self.take_snapshot(Reason::Stage);
        } else if self
            .last_snapshot_t_ns
            .is_none_or(|l| t_ns < l || t_ns - l >= SNAPSHOT_PERIOD_NS)
        {
            self.take_snapshot(Reason::Periodic);
        }
    }

    fn full_status(&self) -> RigStatus {
        let timing = StatusTiming {
            uptime_s: self.started.elapsed().as_secs_f64(),
            sample_rate_hz: self.rate_hz,
            compute_p99_ns: self.stats.p99_ns,
            compute_max_ns: self.stats.max_ns,
            realtime: self.realtime.flags,
            // Wrapping, as the field says.
            wait_fallbacks: self.waiter.stats().fallbacks as u32,
        };
        publish::status(&self.pipe.status(), &timing)
    }

    fn send_cmd(&self, cmd: &Command) {
        let _ = self.coil_pub.send_copy(publish::command(cmd, mono_ns()));
        let _ = self.coil_notifier.notify();
    }

    fn push_events(&self) {
        for e in self.out.events() {
            if self
                .ch
                .events
                .try_send(publish::event(e, mono_ns()))
                .is_err()
            {
                self.shared.events_dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    /// Sends the safe command the pipeline just decided on, with its events.
    fn command_safe_state(&self) {
        self.send_cmd(&self.out.command);
        self.push_events();
        self.shared.safe_state_sent.store(true, Ordering::Relaxed);
    }

    /// A loop that stood still longer than the sample timeout (process stopped, thread
    /// starved) had its commands stop: the plant's watchdog made the coils safe meanwhile,
    /// and what waits in the queue is history. Safe state, fresh start.
    fn check_stall(&mut self) {
        let turn = Instant::now();
        let gap = turn - self.last_turn;
        self.last_turn = turn;
        self.shared
            .heartbeat_mono_ns
            .store(mono_ns(), Ordering::Relaxed);
        if gap > self.opt.sample_timeout
            && self
                .pipe
                .control_stalled(&mut self.out, gap.as_secs_f64() * 1e3)
        {
            self.command_safe_state();
        }
    }

    /// Operator requests, at a sample boundary.
    fn serve_requests(&mut self) {
        while let Ok(req) = self.ch.requests.try_recv() {
            let resp = self.apply(req);
            // The server waits for this answer; a full queue means it gave up already.
            let _ = self.ch.responses.try_send(resp);
        }
    }

    fn apply(&mut self, req: ToRt) -> FromRt {
        match req {
            ToRt::Op { id, op } => {
                let result = self.pipe.operator(op, &mut self.out);
                self.push_events();
                FromRt::Done {
                    id,
                    result,
                    status: self.full_status(),
                }
            }
            ToRt::Config { id, cfg, toml } => match self.pipe.apply_config(cfg, &mut self.out) {
                Ok(old) => {
                    self.push_events();
                    let old_toml = std::mem::replace(&mut self.opt.config_toml, toml);
                    FromRt::Applied {
                        id,
                        old,
                        old_toml,
                        status: self.full_status(),
                    }
                }
                Err((refusal, returned)) => FromRt::Refused {
                    id,
                    refusal,
                    returned,
                    status: self.full_status(),
                },
            },
            ToRt::Snapshot { id } => FromRt::Snapshot {
                id,
                taken: self.take_snapshot(Reason::Request),
                status: self.full_status(),
            },
            ToRt::Seed {
                id,
                snap,
                reconfigure,
            } => {
                let result = self.seed(&snap, reconfigure);
                FromRt::Seeded {
                    id,
                    result,
                    returned: snap,
                    status: self.full_status(),
                }
            }
        }
    }

    /// A replay's seed: carried on from, unless samples are arriving.
    fn seed(&mut self, snap: &Snapshot, reconfigure: bool) -> Result<(), &'static str> {
        if !self.pipe.is_stopped() && self.pipe.status().counters.samples > 0 {
            return Err("samples are arriving (a source is running)");
        }
        self.restore(&snap.state, reconfigure);
        // The seed replaces what the state directory offered for the first sample.
        if let Some((found, _)) = self.resume.take() {
            self.judged.get_or_insert(found);
        }
        let h = &snap.header;
        self.pipe.state_event(
            &mut self.out,
            h.last_seq as f64,
            format_args!(
                "seeded with the snapshot at seq {} ({:.3} s, stage {}) of rig {}",
                h.last_seq,
                h.last_t_ns as f64 * 1e-9,
                h.stage,
                h.rig
            ),
        );
        self.push_events();
        self.awaiting_first_sample = true;
        self.take_snapshot(Reason::Request);
        Ok(())
    }

    /// Takes every waiting sample through the pipeline; returns how many came.
    fn take_samples(&mut self) -> u32 {
        let mut got = 0u32;
        while let Ok(Some(sample)) = self.accel_sub.receive() {
            let recv = mono_ns();
            let s: AccelSample = *sample;
            drop(sample);
            self.waiter.arrived(s.seq, s.t_ns, s.publish_mono_ns, recv);
            got += 1;
            self.last_sample = Instant::now();
            self.on_sample(&s, recv);
        }
        got
    }

    /// One sample: pipeline, command out, telemetry and events.
    fn on_sample(&mut self, s: &AccelSample, recv: u64) {
        if s.publish_mono_ns != 0 && recv.saturating_sub(s.publish_mono_ns) > self.timeout_ns {
            // Too old to act on (its command would reach the coils a timeout late): the
            // pipeline is told of the run when it ends, and bridges the gap it leaves.
            self.shared.stale_skipped.fetch_add(1, Ordering::Relaxed);
            self.stale_run = Some(match self.stale_run {
                Some((first, _, n)) => (first, s.seq, n + 1),
                None => (s.seq, s.seq, 1),
            });
            return;
        }
        #[cfg(feature = "test-hooks")]
        self.opt.hooks.at(s.seq);
        let sample = SampleIn {
            seq: s.seq,
            t_ns: s.t_ns,
            base_accel_mps2: s.base_accel_mps2,
            mass_accel_mps2: s.mass_accel_mps2,
            flags: s.flags,
        };
        self.awaiting_first_sample = false;
        if self.resume.is_some() {
            self.judge_resume(&sample);
        }
        // After the judgment: the run's event is numbered as the events of the state
        // carried on (or of the cold start), not before it.
        self.end_stale_run();
        let t0 = Instant::now();
        self.pipe.process(&sample, &mut self.out);
        let compute = t0.elapsed().as_nanos() as u64;
        self.send_cmd(&self.out.command);
        if !self.out.duplicate {
            self.stats.add(compute);
            let age = recv.saturating_sub(s.publish_mono_ns);
            let _ =
                self.telemetry_pub
                    .send_copy(publish::telemetry(&self.out.report, compute, age));
            self.push_events();
            self.window_samples += 1;
            self.feed_identification();
            self.schedule_snapshot(s.t_ns);
        }
    }

    /// A run of skipped samples ended: its event (replays skip the same samples by it). Not
    /// while the snapshot found at start waits for its judgment at the first fresh sample.
    fn end_stale_run(&mut self) {
        if self.resume.is_some() {
            return;
        }
        if let Some((first, last, count)) = self.stale_run.take() {
            self.pipe.samples_skipped(first, last, count, &mut self.out);
            self.push_events();
        }
    }

    /// The sample's part of a residual decay to the identification thread (never waits).
    fn feed_identification(&mut self) {
        let f = self.out.ident;
        if f == Feed::None {
            return;
        }
        if self.ident_abort {
            self.ident_abort = self.ch.ident_feed.try_send(Feed::Abort).is_err();
        } else if self.ch.ident_feed.try_send(f).is_err() {
            self.ident_abort = true;
        }
    }

    /// The identification thread's fits, between samples.
    fn take_fits(&mut self) {
        while let Ok(fit) = self.ch.ident_fits.try_recv() {
            self.pipe.identified(fit.as_ref(), &mut self.out);
            self.push_events();
        }
    }

    /// No sample this turn: the sample timeout, then wait for the next one.
    fn idle(&mut self) {
        self.end_stale_run();
        if !self.awaiting_first_sample
            && self.last_sample.elapsed() > self.opt.sample_timeout
            && self.pipe.samples_stopped(&mut self.out)
        {
            self.command_safe_state();
        }
        // 1 ms turns keep the sample timeout and operator requests prompt; with the samples
        // stopped, 10 ms (the source's notification still wakes the thread at once): a rigd
        // whose source is gone idles at ~0.3 %.
        let turn = if self.pipe.is_stopped() { 10 } else { 1 };
        let sub = &self.accel_sub;
        // An error here (the port's connection broken) is no sample: the wait then sleeps
        // on the wake-up rather than spin.
        self.waiter.idle(
            &self.accel_listener,
            || sub.has_samples().unwrap_or(false),
            Duration::from_millis(turn),
        );
    }

    /// The pipeline's count of events dropped past its per-sample limit, for the server's
    /// warning (the 10 Hz snapshot, and once more in the safe step).
    fn share_events_dropped(&self) {
        self.shared
            .events_over_limit
            .store(self.pipe.events_dropped(), Ordering::Relaxed);
    }

    /// The 1 s statistics window and the 10 Hz status snapshot.
    fn bookkeeping(&mut self) {
        if self.window.elapsed() >= Duration::from_secs(1) {
            self.stats.roll();
            self.rate_hz = self.window_samples as f64 / self.window.elapsed().as_secs_f64();
            self.window_samples = 0;
            self.window = Instant::now();
        }
        if self.last_status.elapsed() >= Duration::from_millis(100) {
            self.last_status = Instant::now();
            self.share_events_dropped();
            let status = self.full_status();
            self.shared.stage.store(status.stage, Ordering::Relaxed);
            self.shared
                .rate_hz_bits
                .store(status.sample_rate_hz.to_bits(), Ordering::Relaxed);
            self.ch.status.force_push(status);
        }
    }
}

impl Task for RtTask {
    /// What the real-time setup granted (rigd logs it).
    type Ready = realtime::Report;
    type Error = Infallible;
    /// What the wait did over the thread's life (rigd's exit line).
    type Output = wait::WaitStats;

    fn ready(&self) -> realtime::Report {
        self.realtime.clone()
    }

    fn process(&mut self) -> Result<Flow, Infallible> {
        self.check_stall();
        self.serve_requests();
        self.take_fits();
        if self.take_samples() == 0 {
            self.idle();
        }
        self.bookkeeping();
        Ok(Flow::Continue)
    }

    /// Whatever ended the loop (stop request or panic), the coils go to the safe state.
    fn safe(mut self) -> wait::WaitStats {
        let cmd = self.pipe.safe_command(CommandReason::Shutdown);
        self.send_cmd(&cmd);
        self.shared.safe_state_sent.store(true, Ordering::Relaxed);
        // The last state for the next rigd (the coils' temperature above all).
        self.take_snapshot(Reason::Shutdown);
        self.share_events_dropped();
        // Give the subscribers a moment: a port dropped right after sending may lose the sample.
        std::thread::sleep(Duration::from_millis(20));
        self.ch.status.force_push(self.full_status());
        self.waiter.stats()
    }
}
