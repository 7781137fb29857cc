//! `rigctl doctor --qualify SECONDS`: a latency qualification of this PC, in the manner of
//! LinuxCNC's latency-test, judged against the configured rig.
//!
//! On a private rig (`qualify-<pid>`, removed afterwards) a pacer thread plays the DAQ
//! board: it publishes an [`AccelSample`] at the rig's sample rate in real time and measures
//! how late each of its wake-ups was and how long the [`CoilCommand`] answering the sample
//! took to come back. An echo thread plays rigd: the same ports (`rig_runtime::lifecycle`),
//! the same real-time options (`timing.*` of the configuration: SCHED_FIFO, mlockall, CPU)
//! and the same wait (`timing.wait`: event wake-up or busy polling) as rigd's control thread,
//! and answers every sample at once. What it measures is what the machine and the transport
//! add to rigd's loop, not rigd's computation (a few µs, `rigctl status` reports it).
//!
//! The verdict (see [`judge`]) asks two things of the round trip:
//! - the shock stage (3.3) switches on sample time: a command that is not back before the
//!   next sample is due acts one sample late. At most [`LATE_FRACTION`] of the commands may
//!   be late (the p99.9 round trip within one sample period);
//! - the residual law's stability limit with delay (App. D, fig. E2): the worst round trip
//!   plus the configured actuation delay must stay below [`DELAY_LIMIT_FRACTION`] of it.
//!
//! A freeze witness (`rig_runtime::freeze`) runs meanwhile: on a VM the host stops a vCPU
//! for ~100 ms at times, and every command in flight then comes back late. The verdict keeps
//! its rules (a rig on such a machine meets those pauses too) but says how many of the late
//! commands, and whether the worst round trip, were in flight during a freeze: those are the
//! machine's, not rigd's.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::ipc;
use rig_control::config::{Config, WaitMode};
use rig_protocol::service::ACCEL_BUFFER;
use rig_protocol::{AccelSample, CoilCommand, CoilState, CommandReason, PROTOCOL_VERSION, RigName};
use rig_runtime::freeze::{Summary, Witness, WitnessOptions};
use rig_runtime::lifecycle::{
    self, Flow, OpenError, Task, exclusive_publisher, listener, notifier, subscriber,
};
use rig_runtime::{RigNode, mono_ns, realtime, wait};
use serde_json::{Value, json};

/// Longest qualification accepted, s (an hour, LinuxCNC's advice for a latency test).
pub const MAX_SECONDS: f64 = 3600.0;
/// Fraction of the commands that may come back after the next sample was due. 0.1 %: the
/// p99.9 round trip within one period; one late command in a thousand delays one switch of
/// the shock schedule by one sample (100 µs at 10 kHz), far inside its timing tolerance.
pub const LATE_FRACTION: f64 = 0.001;
/// Share of the App. D delay limit the worst round trip plus the actuation delay may use.
/// The limit is where the on-off law stops removing energy (undamped, worst case); the
/// energy removed per switch falls continuously towards it, so a budget of half keeps most
/// of the damping and leaves the other half for the spread of the real actuation delay and
/// for an hour worse than the one qualified.
pub const DELAY_LIMIT_FRACTION: f64 = 0.5;
/// Not measured: connections, page faults and caches settle in the first samples.
const WARMUP_S: f64 = 0.25;
/// How long the pacer waits for the last answers after the last sample.
const GRACE: Duration = Duration::from_millis(200);
/// Send times kept for matching answers, samples (0.8 s at 10 kHz): an answer older than
/// that is counted as never answered.
const RING: usize = 8192;
/// SCHED_FIFO priority of the pacer: below the echo's (rigd's 50), as plant-sim runs below
/// rigd in the latency program.
const PACER_FIFO: i32 = 40;
/// Late answers whose span is kept to be set against the freezes (2 MB, allocated before the
/// run): a machine with more late ones fails by far anyway, and the first ones tell.
const LATE_KEPT: usize = 1 << 17;

/// Parses `--qualify SECONDS`: finite, > 0, at most [`MAX_SECONDS`].
pub fn parse_seconds(text: &str) -> Result<f64, String> {
    let v: f64 = text
        .trim()
        .parse()
        .map_err(|_| format!("{text:?} is not a number of seconds"))?;
    if v.is_finite() && v > 0.0 && v <= MAX_SECONDS {
        Ok(v)
    } else {
        Err(format!(
            "{text}: the qualification lasts more than 0 and at most {MAX_SECONDS} s"
        ))
    }
}

/// Times in 100 ns bins up to 50 ms, one overflow bin beyond; the maximum is kept exactly.
/// Bounded memory (2 MB) for any length of qualification.
#[derive(Debug, Clone)]
pub struct Histogram {
    bins: Vec<u32>,
    overflow: u64,
    count: u64,
    max_ns: u64,
}

impl Histogram {
    pub const BIN_NS: u64 = 100;
    pub const RANGE_NS: u64 = 50_000_000;

    pub fn new() -> Self {
        Self {
            bins: vec![0; (Self::RANGE_NS / Self::BIN_NS) as usize],
            overflow: 0,
            count: 0,
            max_ns: 0,
        }
    }

    pub fn add(&mut self, ns: u64) {
        match self.bins.get_mut((ns / Self::BIN_NS) as usize) {
            Some(b) => *b = b.saturating_add(1),
            None => self.overflow += 1,
        }
        self.count += 1;
        self.max_ns = self.max_ns.max(ns);
    }

    pub fn count(&self) -> u64 {
        self.count
    }

    pub fn max_ns(&self) -> u64 {
        self.max_ns
    }

    /// The `q` quantile, ns: the upper edge of the bin that holds it (at most one bin above
    /// the true value, never below), capped by the maximum; 0 when empty.
    pub fn quantile_ns(&self, q: f64) -> u64 {
        if self.count == 0 {
            return 0;
        }
        let rank = ((q.clamp(0.0, 1.0) * self.count as f64).ceil() as u64).max(1);
        let mut seen = 0;
        for (i, &n) in self.bins.iter().enumerate() {
            seen += u64::from(n);
            if seen >= rank {
                return ((i as u64 + 1) * Self::BIN_NS).min(self.max_ns);
            }
        }
        self.max_ns
    }
}

impl Default for Histogram {
    fn default() -> Self {
        Self::new()
    }
}

/// What the pacer measured over the qualified samples (the warm-up excluded).
#[derive(Debug, Clone, Default)]
pub struct Measured {
    /// Sample published → its command received, ns.
    pub round_trip: Histogram,
    /// How late the pacer woke for each sample's due time, ns.
    pub wake_up: Histogram,
    pub samples: u64,
    /// Commands back after the next sample was due (the unanswered ones not included).
    pub late_answers: u64,
    /// CLOCK_MONOTONIC of the first qualified sample's publication and of the end of the
    /// wait for the last answers.
    pub from_ns: u64,
    pub to_ns: u64,
    /// Publication → answer of the late answers, CLOCK_MONOTONIC (the first [`LATE_KEPT`];
    /// reserved before the run, never grown during it).
    pub late_spans: Vec<(u64, u64)>,
    /// The worst round trip's span, and the pacer's latest wake-up's (due → woke).
    pub worst_span: (u64, u64),
    pub wake_worst_span: (u64, u64),
}

impl Measured {
    /// Empty, with room for [`LATE_KEPT`] late answers.
    fn with_room() -> Self {
        Self {
            late_spans: Vec::with_capacity(LATE_KEPT),
            ..Self::default()
        }
    }

    fn unanswered(&self) -> u64 {
        self.samples.saturating_sub(self.round_trip.count())
    }

    /// Late commands, the never answered ones included.
    pub fn late(&self) -> u64 {
        self.late_answers + self.unanswered()
    }
}

/// What the configured rig needs.
#[derive(Debug, Clone, Copy)]
pub struct Needs {
    pub sample_rate_hz: f64,
    /// App. D stability limit of the actuation delay, s.
    pub delay_limit_s: f64,
    /// Configured command → stiffness delay, s.
    pub actuation_delay_s: f64,
}

impl Needs {
    pub fn of(cfg: &Config) -> Self {
        Self {
            sample_rate_hz: cfg.timing.rate_hz,
            delay_limit_s: rig_control::delay_limit_s(cfg),
            actuation_delay_s: cfg.delay.actuation_delay_s,
        }
    }

    fn period_ns(&self) -> u64 {
        (1e9 / self.sample_rate_hz).round() as u64
    }
}

/// Whether `span` overlaps one of `merged` (sorted, disjoint: [`Witness::merged`]).
fn in_a_freeze(span: (u64, u64), merged: &[(u64, u64)]) -> bool {
    // The first freeze that ends after the span starts is the only one that can overlap it.
    let i = merged.partition_point(|&(_, to)| to <= span.0);
    merged.get(i).is_some_and(|&(from, _)| from < span.1)
}

/// How much of the measured tail the machine's freezes account for.
#[derive(Debug, Clone, Default)]
pub struct Freezes {
    /// Freezes during the qualified samples, merged across CPUs.
    pub summary: Summary,
    /// Late answers in flight during a freeze, of the `late_checked` kept.
    pub late_in_freezes: u64,
    pub late_checked: u64,
    /// The worst late answer in flight during no freeze, ns.
    pub worst_outside_ns: Option<u64>,
    pub worst_in_freeze: bool,
    pub wake_worst_in_freeze: bool,
    /// How the witness ran ([`Witness::how`]).
    pub witness: String,
}

impl Freezes {
    /// `m`'s late answers and worst cases set against `merged` freezes.
    pub fn of(m: &Measured, merged: &[(u64, u64)]) -> Self {
        let (mut inside, mut worst_outside) = (0, None::<u64>);
        for &span in &m.late_spans {
            if in_a_freeze(span, merged) {
                inside += 1;
            } else {
                let rtt = span.1.saturating_sub(span.0);
                worst_outside = Some(worst_outside.map_or(rtt, |w| w.max(rtt)));
            }
        }
        Self {
            summary: rig_runtime::freeze::summarize(merged),
            late_in_freezes: inside,
            late_checked: m.late_spans.len() as u64,
            worst_outside_ns: worst_outside,
            worst_in_freeze: m.round_trip.count() > 0 && in_a_freeze(m.worst_span, merged),
            wake_worst_in_freeze: m.wake_up.count() > 0 && in_a_freeze(m.wake_worst_span, merged),
            witness: String::new(),
        }
    }

    /// What the verdict says of them: the machine's share of the late commands and of the
    /// worst round trip.
    fn verdict_text(&self, m: &Measured) -> String {
        let s = &self.summary;
        if s.count == 0 {
            return "the machine did not freeze meanwhile".into();
        }
        let mut t = format!(
            "the machine stood still {} time{} meanwhile (longest {:.0} ms, {:.0} ms in all)",
            s.count,
            if s.count == 1 { "" } else { "s" },
            s.max_ms,
            s.total_ms
        );
        let of = if self.late_checked < m.late_answers {
            format!("of the first {} late commands", self.late_checked)
        } else {
            format!("of the {} late commands", m.late_answers)
        };
        t += &match (self.late_in_freezes, self.worst_in_freeze) {
            (0, false) => {
                ": no late command nor the worst round trip was in flight during one".into()
            }
            (0, true) => {
                ": the worst round trip was in flight during one: it is the machine's, not rigd's"
                    .into()
            }
            (k, w) => format!(
                ": {k} {of}{} were in flight during one: these are the machine's, not rigd's",
                if w { " and the worst round trip" } else { "" }
            ),
        };
        if self.late_in_freezes > 0 || self.worst_in_freeze {
            let outside = self.late_checked - self.late_in_freezes;
            t += &match self.worst_outside_ns {
                Some(w) => format!(
                    "; outside them {outside} late, the worst {:.3} ms",
                    us(w) / 1e3
                ),
                None => "; outside them none late".into(),
            };
        }
        let unanswered = m.unanswered();
        if unanswered > 0 {
            t += &format!(" ({unanswered} unanswered, not set against the freezes)");
        }
        t
    }
}

/// The numbers and the verdict.
#[derive(Debug, Clone)]
pub struct Qualification {
    pub seconds: f64,
    pub samples: u64,
    pub answered: u64,
    pub late: u64,
    pub p50_us: f64,
    pub p99_us: f64,
    pub p999_us: f64,
    pub max_us: f64,
    pub wake_p99_us: f64,
    pub wake_max_us: f64,
    pub needs: Needs,
    /// How the echo and the pacer ran (their real-time reports).
    pub echo_rt: String,
    pub pacer_rt: String,
    pub wait: &'static str,
    /// The private rig it ran on (its resources are gone when [`run`] returns).
    pub rig: String,
    /// The machine's freezes during the qualified samples.
    pub freezes: Freezes,
    pub ok: bool,
    pub verdict: String,
}

fn us(ns: u64) -> f64 {
    ns as f64 / 1e3
}

/// Judges `m` against the rig's needs (the rules in the module's documentation); `merged`:
/// the freezes during it ([`Witness::merged`]), set beside the verdict, never in its rules.
pub fn judge(m: &Measured, needs: &Needs, seconds: f64, merged: &[(u64, u64)]) -> Qualification {
    let rt = &m.round_trip;
    let late = m.late();
    let late_ok = (late as f64) <= LATE_FRACTION * m.samples as f64 && m.samples > 0;
    let budget_s = DELAY_LIMIT_FRACTION * needs.delay_limit_s;
    let worst_s = rt.max_ns() as f64 * 1e-9 + needs.actuation_delay_s;
    let delay_ok = worst_s < budget_s;
    let period_us = us(needs.period_ns());
    let late_text = format!(
        "{late} of {} commands late ({:.3} %, at most {:.1} % allowed: one sample period \
         {period_us:.0} µs)",
        m.samples,
        100.0 * late as f64 / m.samples.max(1) as f64,
        100.0 * LATE_FRACTION
    );
    let delay_text = format!(
        "worst round trip {:.3} ms + actuation delay {:.3} ms = {:.0} % of the App. D delay \
         limit {:.3} ms (at most {:.0} % allowed)",
        us(rt.max_ns()) / 1e3,
        needs.actuation_delay_s * 1e3,
        100.0 * worst_s / needs.delay_limit_s,
        needs.delay_limit_s * 1e3,
        100.0 * DELAY_LIMIT_FRACTION
    );
    let ok = late_ok && delay_ok;
    let freezes = Freezes::of(m, merged);
    let machine = freezes.verdict_text(m);
    let verdict = match (late_ok, delay_ok) {
        (true, true) => format!("fit: {late_text}; {delay_text}; {machine}"),
        (false, true) => format!("too slow for the shock stage: {late_text}; {machine}"),
        (true, false) => format!("too slow for the residual law: {delay_text}; {machine}"),
        (false, false) => format!("too slow: {late_text}; {delay_text}; {machine}"),
    };
    Qualification {
        seconds,
        samples: m.samples,
        answered: rt.count(),
        late,
        p50_us: us(rt.quantile_ns(0.5)),
        p99_us: us(rt.quantile_ns(0.99)),
        p999_us: us(rt.quantile_ns(0.999)),
        max_us: us(rt.max_ns()),
        wake_p99_us: us(m.wake_up.quantile_ns(0.99)),
        wake_max_us: us(m.wake_up.max_ns()),
        needs: *needs,
        echo_rt: String::new(),
        pacer_rt: String::new(),
        wait: "",
        rig: String::new(),
        freezes,
        ok,
        verdict,
    }
}

impl Qualification {
    pub fn json(&self) -> Value {
        json!({
            "seconds": self.seconds,
            "samples": self.samples,
            "answered": self.answered,
            "late": self.late,
            "late_pct": 100.0 * self.late as f64 / self.samples.max(1) as f64,
            "p50_us": self.p50_us,
            "p99_us": self.p99_us,
            "p999_us": self.p999_us,
            "max_us": self.max_us,
            "wake_p99_us": self.wake_p99_us,
            "wake_max_us": self.wake_max_us,
            "sample_rate_hz": self.needs.sample_rate_hz,
            "period_us": 1e6 / self.needs.sample_rate_hz,
            "delay_limit_ms": self.needs.delay_limit_s * 1e3,
            "actuation_delay_ms": self.needs.actuation_delay_s * 1e3,
            "late_fraction_allowed": LATE_FRACTION,
            "delay_limit_fraction_allowed": DELAY_LIMIT_FRACTION,
            "wait": self.wait,
            "echo_realtime": self.echo_rt,
            "pacer_realtime": self.pacer_rt,
            "rig": self.rig,
            "freezes": {
                "count": self.freezes.summary.count,
                "max_ms": self.freezes.summary.max_ms,
                "total_ms": self.freezes.summary.total_ms,
                "late_in_freezes": self.freezes.late_in_freezes,
                "late_checked": self.freezes.late_checked,
                "worst_outside_us": self.freezes.worst_outside_ns.map(us),
                "worst_in_freeze": self.freezes.worst_in_freeze,
                "wake_worst_in_freeze": self.freezes.wake_worst_in_freeze,
                "witness": self.freezes.witness,
            },
            "ok": self.ok,
            "verdict": self.verdict,
        })
    }

    /// The human table.
    pub fn text(&self) -> String {
        let row = |name: &str, p50: f64, p99: f64, p999: f64, max: f64, late: &str| {
            format!("{name:<12} {p50:>9.1} {p99:>9.1} {p999:>9.1} {max:>10.1}  {late}\n")
        };
        let mut s = format!(
            "latency qualification: {} s at {:.0} Hz, echo with rigd's options ({} wake-up; {})\n",
            self.seconds, self.needs.sample_rate_hz, self.wait, self.echo_rt
        );
        s += &format!(
            "{:<12} {:>9} {:>9} {:>9} {:>10}  late\n",
            "", "p50 µs", "p99 µs", "p99.9 µs", "max µs"
        );
        s += &row(
            "round trip",
            self.p50_us,
            self.p99_us,
            self.p999_us,
            self.max_us,
            &format!(
                "{} of {} ({:.3} %), {} unanswered",
                self.late,
                self.samples,
                100.0 * self.late as f64 / self.samples.max(1) as f64,
                self.samples - self.answered
            ),
        );
        s += &format!(
            "{:<12} {:>9} {:>9.1} {:>9} {:>10.1}  (how late the pacer woke for each sample; {})\n",
            "wake-up", "", self.wake_p99_us, "", self.wake_max_us, self.pacer_rt
        );
        s += &format!(
            "limits: one sample period {:.0} µs; {:.0} % of the App. D delay limit {:.3} ms = \
             {:.3} ms for the worst round trip + actuation delay {:.3} ms\n",
            1e6 / self.needs.sample_rate_hz,
            100.0 * DELAY_LIMIT_FRACTION,
            self.needs.delay_limit_s * 1e3,
            DELAY_LIMIT_FRACTION * self.needs.delay_limit_s * 1e3,
            self.needs.actuation_delay_s * 1e3
        );
        let f = &self.freezes;
        let mut fell = Vec::new();
        if f.late_in_freezes > 0 {
            fell.push(format!("{} late commands", f.late_in_freezes));
        }
        if f.worst_in_freeze {
            fell.push("the worst round trip".into());
        }
        if f.wake_worst_in_freeze {
            fell.push("the latest wake-up".into());
        }
        s += &format!(
            "{:<12} {}{} (witness: {})\n",
            "freezes",
            f.summary.describe(),
            if fell.is_empty() {
                String::new()
            } else {
                format!(": in flight during them {}", fell.join(", "))
            },
            f.witness
        );
        s
    }

    /// The doctor's finding: what was measured.
    pub fn detail(&self) -> String {
        format!(
            "{} s at {:.0} Hz: round trip p99.9 {:.1} µs, max {:.1} µs: {}",
            self.seconds, self.needs.sample_rate_hz, self.p999_us, self.max_us, self.verdict
        )
    }

    /// The doctor's fix (empty when the machine qualified).
    pub fn fix(&self) -> String {
        if self.ok {
            String::new()
        } else if self.freezes.summary.count > 0 {
            "the machine itself froze: give the VM dedicated host CPUs or use bare metal; \
             then run the doctor's other fixes (SCHED_FIFO and mlockall permitted, no RT \
             throttling, an isolated CPU in timing.cpu, the performance governor, TSC), \
             prefer a PREEMPT_RT kernel, then qualify again"
                .into()
        } else {
            "run the doctor's other fixes first (SCHED_FIFO and mlockall permitted, no RT \
             throttling, an isolated CPU in timing.cpu, the performance governor, TSC), \
             prefer a PREEMPT_RT kernel and bare metal over a VM, then qualify again"
                .into()
        }
    }
}

/// rigd's place: every sample answered at once with a command, on rigd's ports, real-time
/// options and wait.
struct Echo {
    accel_sub: Subscriber<ipc::Service, AccelSample, ()>,
    accel_listener: Listener<ipc::Service>,
    coil_pub: Publisher<ipc::Service, CoilCommand, ()>,
    coil_notifier: Notifier<ipc::Service>,
    _node: RigNode,
    waiter: wait::Waiter,
    rt: realtime::Report,
    seq: u64,
}

impl Echo {
    fn open(rig: &RigName, cfg: &Config) -> Result<Self, OpenError> {
        let node = lifecycle::node(rig, "qualify-echo")?;
        let coil_pub = exclusive_publisher::<CoilCommand>(&node, "qualification echo")?;
        let coil_notifier = notifier::<CoilCommand>(&node)?;
        let accel_sub = subscriber::<AccelSample>(&node, ACCEL_BUFFER, None)?;
        let accel_listener = listener::<AccelSample>(&node)?;
        let wait = cfg.timing.wait;
        let rt = rig_runtime::realtime::apply_timing(&cfg.timing, wait == WaitMode::Busy)
            .map_err(|reason| OpenError::RealtimeRefused { reason })?;
        Ok(Self {
            accel_sub,
            accel_listener,
            coil_pub,
            coil_notifier,
            _node: node,
            waiter: wait::Waiter::new(wait),
            rt,
            seq: 0,
        })
    }
}

impl Task for Echo {
    type Ready = String;
    type Error = String;
    type Output = u64;

    fn ready(&self) -> String {
        self.rt.one_line()
    }

    fn process(&mut self) -> Result<Flow, String> {
        let mut got = false;
        while let Some(s) = self.accel_sub.receive().map_err(|e| format!("{e:?}"))? {
            got = true;
            self.waiter
                .arrived(s.seq, s.t_ns, s.publish_mono_ns, mono_ns());
            self.seq += 1;
            let _ = self.coil_pub.send_copy(CoilCommand {
                seq: self.seq,
                answers_seq: s.seq,
                sample_t_ns: s.t_ns,
                publish_mono_ns: mono_ns(),
                level: 1.0,
                version: PROTOCOL_VERSION,
                state: CoilState::On as u32,
                reason: CommandReason::Law as u32,
                stage: 0,
            });
            let _ = self.coil_notifier.notify();
        }
        if !got {
            // rigd's idle wait, at rigd's turn while samples come.
            let sub = &self.accel_sub;
            self.waiter.idle(
                &self.accel_listener,
                || sub.has_samples().unwrap_or(false),
                Duration::from_millis(1),
            );
        }
        Ok(Flow::Continue)
    }

    fn safe(self) -> u64 {
        self.seq
    }
}

/// The DAQ board's place: samples paced in real time, answers timed.
struct Pacer {
    accel_pub: Publisher<ipc::Service, AccelSample, ()>,
    accel_notifier: Notifier<ipc::Service>,
    coil_sub: Subscriber<ipc::Service, CoilCommand, ()>,
    coil_listener: Listener<ipc::Service>,
    _node: RigNode,
    period: Duration,
    warmup: u64,
    total: u64,
    /// Next sample to send.
    next: u64,
    start: Instant,
    /// Publish time of sample `seq` at `seq % RING`; 0 once answered.
    sent: Vec<u64>,
    m: Measured,
    rt: realtime::Report,
}

impl Pacer {
    fn open(rig: &RigName, needs: &Needs, seconds: f64) -> Result<Self, OpenError> {
        let node = lifecycle::node(rig, "qualify-pacer")?;
        let accel_pub = exclusive_publisher::<AccelSample>(&node, "qualification pacer")?;
        let accel_notifier = notifier::<AccelSample>(&node)?;
        let coil_sub = subscriber::<CoilCommand>(&node, ACCEL_BUFFER, None)?;
        let coil_listener = listener::<CoilCommand>(&node)?;
        let rt = realtime::apply(&realtime::Request {
            cpu: None,
            fifo_priority: PACER_FIFO,
            mlockall: true,
            spins: false,
            // The echo holds the configuration's (timing.cpu_latency_us) for the machine.
            cpu_latency_us: None,
        });
        let warmup = (WARMUP_S * needs.sample_rate_hz).round() as u64;
        Ok(Self {
            accel_pub,
            accel_notifier,
            coil_sub,
            coil_listener,
            _node: node,
            period: Duration::from_nanos(needs.period_ns()),
            warmup,
            total: warmup + (seconds * needs.sample_rate_hz).round() as u64,
            next: 0,
            start: Instant::now(),
            sent: vec![0; RING],
            m: Measured::with_room(),
            rt,
        })
    }

    fn due(&self, seq: u64) -> Instant {
        self.start + Duration::from_nanos(seq * self.period.as_nanos() as u64)
    }

    /// Takes the answers that arrived; true when `seq`'s is among them (or was before).
    fn collect(&mut self, seq: u64) -> Result<bool, String> {
        while let Some(c) = self.coil_sub.receive().map_err(|e| format!("{e:?}"))? {
            let now = mono_ns();
            let a = c.answers_seq;
            let slot = &mut self.sent[a as usize % RING];
            if a >= self.next || self.next - a > RING as u64 || *slot == 0 {
                continue;
            }
            let span = (*slot, now);
            let rtt = now.saturating_sub(*slot);
            *slot = 0;
            if a >= self.warmup {
                if rtt >= self.m.round_trip.max_ns() {
                    self.m.worst_span = span;
                }
                self.m.round_trip.add(rtt);
                if rtt > self.period.as_nanos() as u64 {
                    self.m.late_answers += 1;
                    // Within the capacity reserved: no allocation while measuring.
                    if self.m.late_spans.len() < LATE_KEPT {
                        self.m.late_spans.push(span);
                    }
                }
            }
        }
        Ok(self.sent[seq as usize % RING] == 0)
    }

    /// Sends sample `seq` at its due time.
    fn send(&mut self, seq: u64) {
        let due = self.due(seq);
        let now = Instant::now();
        if due > now {
            std::thread::sleep(due - now);
        }
        let late = Instant::now().saturating_duration_since(due).as_nanos() as u64;
        let t = mono_ns();
        let _ = self.accel_pub.send_copy(AccelSample {
            seq,
            t_ns: seq * self.period.as_nanos() as u64,
            publish_mono_ns: t,
            base_accel_mps2: 0.0,
            mass_accel_mps2: 0.0,
            version: PROTOCOL_VERSION,
            flags: 0,
        });
        let _ = self.accel_notifier.notify();
        self.sent[seq as usize % RING] = t.max(1);
        if seq >= self.warmup {
            if seq == self.warmup {
                self.m.from_ns = t;
            }
            if late >= self.m.wake_up.max_ns() {
                self.m.wake_worst_span = (t.saturating_sub(late), t);
            }
            self.m.samples += 1;
            self.m.wake_up.add(late);
        }
    }

    /// Waits for `seq`'s answer until `until` (sleeping on the command wake-up).
    fn await_answer(&mut self, seq: u64, until: Instant) -> Result<(), String> {
        while !self.collect(seq)? {
            let left = until.saturating_duration_since(Instant::now());
            if left.is_zero() {
                break;
            }
            rig_runtime::wait_wakeup(&self.coil_listener, left);
        }
        Ok(())
    }
}

impl Task for Pacer {
    type Ready = String;
    type Error = String;
    type Output = Measured;

    fn ready(&self) -> String {
        self.rt.one_line()
    }

    fn process(&mut self) -> Result<Flow, String> {
        if self.next == 0 {
            self.start = Instant::now();
        }
        let seq = self.next;
        self.send(seq);
        self.next += 1;
        if self.next < self.total {
            self.await_answer(seq, self.due(self.next))?;
            return Ok(Flow::Continue);
        }
        // The last sample: the late answers still count (as late).
        let end = Instant::now() + GRACE;
        for s in self.next.saturating_sub(RING as u64)..self.next {
            self.await_answer(s, end)?;
        }
        self.m.to_ns = mono_ns();
        Ok(Flow::Done)
    }

    fn safe(self) -> Measured {
        self.m
    }
}

/// Removes the private rig's resources when dropped (also on an error or Ctrl-C), unless
/// [`rig_protocol::service::PREFIX_ENV`] makes every rig share one prefix: then only iceoryx2's own
/// clean-up of the dropped ports runs.
struct PrivateRig {
    rig: RigName,
}

impl Drop for PrivateRig {
    fn drop(&mut self) {
        if std::env::var_os(rig_protocol::service::PREFIX_ENV).is_none() {
            let _ = rig_runtime::remove_prefix_resources(&self.rig.iceoryx2_prefix());
        }
    }
}

/// Runs the qualification for `seconds` against `cfg`'s needs; Ctrl-C ends it early (an
/// error, after the clean-up).
pub fn run(seconds: f64, cfg: &Config) -> Result<Qualification> {
    let needs = Needs::of(cfg);
    if !(needs.sample_rate_hz.is_finite() && needs.sample_rate_hz > 0.0) {
        return Err(anyhow!(
            "timing.rate_hz {} is not a rate",
            needs.sample_rate_hz
        ));
    }
    let private = PrivateRig {
        rig: RigName::new(&format!("qualify-{}", std::process::id()))?,
    };
    // Before the pacer and the echo: it watches from before their first sample.
    let witness = Witness::start(WitnessOptions::default())
        .context("cannot start the qualification's freeze witness")?;
    let stop = Arc::new(AtomicBool::new(false));
    let interrupted = Arc::new(AtomicBool::new(false));
    {
        let (s, i) = (stop.clone(), interrupted.clone());
        // Refused only when a handler exists already; then Ctrl-C ends the process as before.
        let _ = ctrlc::set_handler(move || {
            i.store(true, Ordering::Relaxed);
            s.store(true, Ordering::Relaxed);
        });
    }
    let (rig, c) = (private.rig.clone(), cfg.clone());
    let (echo, echo_rt) =
        lifecycle::spawn("qualify-echo", stop.clone(), move || Echo::open(&rig, &c))
            .context("cannot start the qualification's echo")?;
    let rig = private.rig.clone();
    let pacer = lifecycle::spawn("qualify-pacer", stop.clone(), move || {
        Pacer::open(&rig, &needs, seconds)
    });
    let mut pacer_rt = String::new();
    let measured = pacer.map_err(anyhow::Error::from).and_then(|(p, rt)| {
        pacer_rt = rt;
        p.join()
            .map_err(|_| anyhow!("the qualification's pacer panicked"))?
            .map_err(|e| anyhow!("the qualification's pacer failed: {e}"))
    });
    stop.store(true, Ordering::Relaxed);
    let echoed = echo.join();
    let measured = measured?;
    echoed
        .map_err(|_| anyhow!("the qualification's echo panicked"))?
        .map_err(|e| anyhow!("the qualification's echo failed: {e}"))?;
    if interrupted.load(Ordering::Relaxed) {
        return Err(anyhow!(
            "qualification interrupted after {} samples",
            measured.samples
        ));
    }
    // A witness whose CPU is frozen past the end has still recorded every freeze that ended
    // before what it saw; the one under way is then missing, and its `how` says so.
    let caught_up = witness.catch_up(measured.to_ns, Duration::from_secs(1));
    let merged = witness.merged(measured.from_ns, measured.to_ns);
    let mut q = judge(&measured, &needs, seconds, &merged);
    q.freezes.witness = if caught_up {
        witness.how().to_string()
    } else {
        format!(
            "{}; it had not looked past the end after 1 s",
            witness.how()
        )
    };
    q.echo_rt = echo_rt;
    q.pacer_rt = pacer_rt;
    q.wait = cfg.timing.wait.as_str();
    q.rig = private.rig.to_string();
    drop(private);
    Ok(q)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seconds_are_validated() {
        assert_eq!(parse_seconds("10"), Ok(10.0));
        assert_eq!(parse_seconds("0.5"), Ok(0.5));
        assert_eq!(parse_seconds("3600"), Ok(3600.0));
        for bad in ["0", "-1", "3601", "inf", "NaN", "ten", ""] {
            let e = parse_seconds(bad).unwrap_err();
            assert!(
                e.contains("seconds") || e.contains("at most 3600"),
                "{bad}: {e}"
            );
        }
    }

    #[test]
    fn quantiles_are_never_below_the_truth_and_at_most_a_bin_above() {
        let mut h = Histogram::new();
        assert_eq!(h.quantile_ns(0.5), 0);
        // 1..=1000 µs, one each.
        for i in 1..=1000u64 {
            h.add(i * 1000);
        }
        for (q, truth) in [(0.5, 500_000), (0.99, 990_000), (0.999, 999_000)] {
            let v = h.quantile_ns(q);
            assert!(
                v >= truth && v <= truth + Histogram::BIN_NS,
                "q {q}: {v} vs {truth}"
            );
        }
        assert_eq!(h.quantile_ns(1.0), 1_000_000);
        // Beyond the range: counted, the maximum exact, the top quantile the maximum.
        h.add(2 * Histogram::RANGE_NS);
        assert_eq!(h.count(), 1001);
        assert_eq!(h.max_ns(), 2 * Histogram::RANGE_NS);
        assert_eq!(h.quantile_ns(1.0), 2 * Histogram::RANGE_NS);
        assert!(h.quantile_ns(0.5) <= h.quantile_ns(0.99));
    }

    fn measured(rtts_us: &[u64], samples: u64, period_us: u64) -> Measured {
        let mut m = Measured {
            samples,
            ..Measured::default()
        };
        for &r in rtts_us {
            m.round_trip.add(r * 1000);
            if r > period_us {
                m.late_answers += 1;
            }
        }
        m
    }

    const NEEDS: Needs = Needs {
        sample_rate_hz: 10_000.0,
        delay_limit_s: 0.010,
        actuation_delay_s: 0.001,
    };

    #[test]
    fn the_verdict_applies_both_rules() {
        // 10 000 answers of 50 µs, 5 of 150 µs (late, 0.05 %), a worst of 3 ms: 3 + 1 ms is
        // 40 % of the 10 ms limit: fit.
        let mut r = vec![50; 10_000];
        r.extend([150; 5]);
        r.push(3000);
        let n = r.len() as u64;
        let q = judge(&measured(&r, n, 100), &NEEDS, 1.0, &[]);
        assert!(q.ok, "{}", q.verdict);
        assert_eq!(q.late, 6);
        assert!(q.p50_us <= q.p99_us && q.p99_us <= q.p999_us && q.p999_us <= q.max_us);
        assert_eq!(q.max_us, 3000.0);
        // The same with a worst of 4.5 ms: 55 % of the limit.
        *r.last_mut().unwrap() = 4500;
        let q = judge(&measured(&r, n, 100), &NEEDS, 1.0, &[]);
        assert!(!q.ok);
        assert!(
            q.verdict.starts_with("too slow for the residual law"),
            "{}",
            q.verdict
        );
        // 20 unanswered of 10 000: 0.2 % late, the shock stage's rule fails.
        let q = judge(&measured(&[50; 9_980], 10_000, 100), &NEEDS, 1.0, &[]);
        assert_eq!(q.late, 20);
        assert!(
            q.verdict.starts_with("too slow for the shock stage"),
            "{}",
            q.verdict
        );
        assert!(!q.fix().is_empty());
        // Nothing measured is no qualification.
        assert!(!judge(&Measured::default(), &NEEDS, 1.0, &[]).ok);
    }

    #[test]
    fn a_span_is_in_a_freeze_when_it_overlaps_one() {
        let merged = [(100, 200), (400, 500)];
        for (span, inside) in [
            ((50, 100), false),
            ((50, 101), true),
            ((150, 160), true),
            ((199, 300), true),
            ((200, 400), false),
            ((300, 1000), true),
            ((500, 600), false),
        ] {
            assert_eq!(in_a_freeze(span, &merged), inside, "{span:?}");
        }
        assert!(!in_a_freeze((0, 10), &[]));
    }

    /// 10 000 answers, 30 late: 25 of them in flight during a 100 ms freeze, among them the
    /// worst; the verdict still fails on them all and says which are the machine's.
    #[test]
    fn the_verdict_tells_the_late_commands_in_a_freeze_and_keeps_its_rules() {
        let ms = 1_000_000;
        let mut m = measured(&[50; 9_970], 10_000, 100);
        m.from_ns = 0;
        m.to_ns = 2_000 * ms;
        for k in 0..25 {
            let sent = 1_000 * ms + k * 4 * ms;
            let rtt = if k == 0 { 100 * ms } else { 2 * ms };
            m.round_trip.add(rtt);
            m.late_answers += 1;
            m.late_spans.push((sent, sent + rtt));
            if k == 0 {
                m.worst_span = (sent, sent + rtt);
            }
        }
        for k in 0..5 {
            let sent = 1_500 * ms + k * ms;
            m.round_trip.add(300_000);
            m.late_answers += 1;
            m.late_spans.push((sent, sent + 300_000));
        }
        let merged = [(1_000 * ms, 1_100 * ms)];
        let q = judge(&m, &NEEDS, 1.0, &merged);
        assert_eq!(q.late, 30);
        assert!(!q.ok, "{}", q.verdict);
        assert_eq!(q.freezes.late_in_freezes, 25);
        assert_eq!(q.freezes.late_checked, 30);
        assert!(q.freezes.worst_in_freeze);
        assert_eq!(q.freezes.worst_outside_ns, Some(300_000));
        assert_eq!(q.freezes.summary.count, 1);
        assert!(
            q.verdict.contains("the machine stood still 1 time")
                && q.verdict
                    .contains("25 of the 30 late commands and the worst round trip")
                && q.verdict.contains("the machine's, not rigd's")
                && q.verdict
                    .contains("outside them 5 late, the worst 0.300 ms"),
            "{}",
            q.verdict
        );
        let j = q.json();
        assert_eq!(j["freezes"]["count"], 1);
        assert_eq!(j["freezes"]["max_ms"], 100.0);
        assert_eq!(j["freezes"]["late_in_freezes"], 25);
        assert!(
            q.text().contains("1 freeze, longest 100 ms"),
            "{}",
            q.text()
        );
        assert!(q.fix().starts_with("the machine itself froze"));
        // The same without a freeze: the same verdict's rules, nothing attributed.
        let q = judge(&m, &NEEDS, 1.0, &[]);
        assert!(!q.ok);
        assert_eq!(q.freezes.late_in_freezes, 0);
        assert!(
            q.verdict.ends_with("the machine did not freeze meanwhile"),
            "{}",
            q.verdict
        );
        assert_eq!(q.json()["freezes"]["total_ms"].to_string(), "0.0");
    }
}
