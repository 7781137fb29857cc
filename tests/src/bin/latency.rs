//! End-to-end loop latency of rigd against the bare transports, in one run on one machine:
//! sample published by plant-sim (real time, 10 kHz by default) → the command answering it
//! received by plant-sim, with rigd in the loop (event wake-up, anticipating wait, busy
//! polling), with a trivial echo over the same iceoryx2 services in rigd's place (the bare
//! transport, same three modes), and a UDP loopback echo paced the same way; with the CPU
//! time each controller's loop thread used.
//!
//! `cargo run --release -p rig-tests --bin latency -- [--seconds S] [--rate HZ] [--runs LIST] [--json]`

use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use rig_runtime::freeze::{Summary, Witness};
use rig_runtime::{WaitMode, mono_ns, wait};
use rig_tests::Rig;
use serde_json::{Value, json};

/// The default runs; `lockstep-event` and `lockstep-busy` (throughput in steps/s, the
/// plant waiting for every command) are asked for by name.
const DEFAULT_RUNS: [&str; 8] = [
    "timer",
    "rigd-event",
    "rigd-anticipate",
    "rigd-busy",
    "echo-event",
    "echo-anticipate",
    "echo-busy",
    "udp-echo",
];
/// Runs asked for by name only.
const OTHER_RUNS: [&str; 4] = [
    "rigd-event-normal",
    "echo-event-normal",
    "lockstep-event",
    "lockstep-busy",
];
/// The sample rate of every run (`--rate`), Hz.
static RATE: std::sync::OnceLock<f64> = std::sync::OnceLock::new();

fn rate_hz() -> f64 {
    *RATE.get().unwrap_or(&10_000.0)
}
/// The CPU wake-up latency every run's loop asks for (`--cpu-latency-us`; rigd's
/// `timing.cpu_latency_us`), µs; None: not asked.
static CPU_LATENCY: std::sync::OnceLock<Option<u32>> = std::sync::OnceLock::new();

fn cpu_latency_us() -> Option<u32> {
    *CPU_LATENCY.get().unwrap_or(&Some(0))
}

/// `--cpu-latency-us`'s spelling: µs, or `off`.
fn parse_cpu_latency(s: &str) -> Option<Option<u32>> {
    if s == "off" {
        Some(None)
    } else {
        s.parse().ok().filter(|v| *v <= 100_000).map(Some)
    }
}
/// The controller's loop thread (rigd or an echo) and plant-sim on CPUs of their own, so that
/// neither's scheduling lands in the other's figures (with two CPUs: one each).
const CONTROLLER_CPU: &str = "1";
const PLANT_CPU: &str = "0";
/// The warm-up before every slice's measured samples, s (plant-sim's and ours alike).
const WARM_UP_S: f64 = 1.0;

const HELP: &str =
    "latency: loop latency of rigd and of the bare transports, same run, same machine

  --seconds S   measured length of each run, over all its rounds (default 10)
  --rate HZ     sample rate of every run, in [1000, 100000] (default 10000)
  --cpu-latency-us N|off
                the CPU wake-up latency every loop holds while it runs, µs (rigd's
                timing.cpu_latency_us; default 0, as rigd's); off: idle CPUs may halt
  --runs LIST   comma-separated, from timer (how late a SCHED_FIFO sleep wakes: the
                machine's floor), rigd-event, rigd-anticipate, rigd-busy, echo-event,
                echo-anticipate, echo-busy, udp-echo (the default), rigd-event-normal,
                echo-event-normal (real-time options off:
                normal scheduling, memory not locked), lockstep-event, lockstep-busy (rigd and
                plant-sim in lock-step: throughput)
  --rounds R    split each run into R slices run round-robin with the others (default 5):
                every run sees the same periods of host noise; the percentiles reported are
                the rounds' medians, max and late cover all rounds
  --json        one JSON object: {\"runs\": [{\"name\", \"p50_us\", \"p99_us\", \"p999_us\",
                \"max_us\", \"max_at_s\", \"max_start_us\", \"late\", \"late_pct\",
                \"samples\", \"steps_per_s\", \"cpu_pct\", \"freezes\": {\"count\",
                \"max_ms\", \"total_ms\"}}], \"rigd_over_echo\": {...},
                \"anticipate\": {...}, \"machine\": {...}, \"freeze_witness\"}

Each run paces samples at the rate in real time; a command (or datagram) that comes back after
the next sample was due is late. cpu is the share of one core the controller's loop thread
(rigd's rigd-control, the echo's only thread) used over the measured samples: busy-poll is
a whole core, the event wake-up and the anticipating wait what their sleeps leave. rigd runs with its default configuration (timing.realtime
auto: SCHED_FIFO 50 and mlockall where permitted; busy-poll takes SCHED_FIFO only without RT
throttling), the echoes with the same options, plant-sim with SCHED_FIFO 40 and mlockall,
polling for the answer for half a period, then sleeping on the command wake-up; the
controller on CPU 1, plant-sim on CPU 0. A second of warm-up precedes every slice (its
maximum is reported apart: max_start_us). The text output gives rigd's ratio to the
echo of the same wake-up mode: the overhead rigd adds over iceoryx2 itself.

A freeze witness (one SCHED_FIFO 98 sleeper per CPU) runs throughout: `freezes` is how many
times a CPU stood still (the host preempted it) during each run's measured samples, the
longest and the total: a tail that falls in them is the machine's, not the loop's.";

#[derive(Debug, Clone)]
struct RunResult {
    name: String,
    p50_us: f64,
    p99_us: f64,
    p999_us: f64,
    max_us: f64,
    /// Sample time of the maximum, s (after the warm-up second).
    max_at_s: f64,
    /// Largest latency in the first (warm-up) second.
    max_start_us: f64,
    late: u64,
    samples: u64,
    steps_per_s: f64,
    /// Share of one core the controller's loop thread used, %, over the measured samples
    /// (0: no controller thread, or not measured).
    cpu_pct: f64,
    /// CLOCK_MONOTONIC span of the measured samples (one round's; a combined run keeps the
    /// worst round's).
    span_ns: (u64, u64),
    /// The witness's freezes in the measured span (a combined run: summed over its rounds).
    freezes: Summary,
}

impl RunResult {
    fn json(&self) -> Value {
        json!({"name": self.name, "p50_us": self.p50_us, "p99_us": self.p99_us,
               "p999_us": self.p999_us, "max_us": self.max_us, "max_at_s": self.max_at_s,
               "max_start_us": self.max_start_us, "late": self.late,
               "late_pct": 100.0 * self.late as f64 / (self.samples.max(1) as f64),
               "samples": self.samples, "steps_per_s": self.steps_per_s,
               "cpu_pct": self.cpu_pct,
               "freezes": {"count": self.freezes.count, "max_ms": self.freezes.max_ms,
                           "total_ms": self.freezes.total_ms}})
    }

    /// The witness's freezes in its span, once the witness has looked past its end.
    fn with_freezes(mut self, w: &Witness) -> Self {
        let (a, b) = self.span_ns;
        // A witness that has not looked past the end within a second (its CPU frozen that
        // long) has still recorded every freeze that ended before what it saw.
        let _ = w.catch_up(b, Duration::from_secs(1));
        self.freezes = w.summary(a, b);
        self
    }
}

/// The freezes of a run's rounds as one: counts and totals add up (the rounds' spans do not
/// overlap), the longest is the longest of any round.
fn sum_freezes(rounds: &[Summary]) -> Summary {
    Summary {
        count: rounds.iter().map(|s| s.count).sum(),
        max_ms: rounds.iter().map(|s| s.max_ms).fold(0.0, f64::max),
        // From +0.0: an empty sum of f64 is -0.0, which the JSON would print.
        total_ms: rounds.iter().map(|s| s.total_ms).fold(0.0, |a, b| a + b),
    }
}

/// "0", "1, max 101 ms", "3, max 101 ms".
fn freezes_cell(s: &Summary) -> String {
    match s.count {
        0 => "0".into(),
        n => format!("{n}, max {:.0} ms", s.max_ms),
    }
}

/// A child process killed when dropped.
struct Guard(Child);
impl Drop for Guard {
    fn drop(&mut self) {
        // SAFETY: a signal to our own child.
        unsafe { libc::kill(self.0.id() as i32, libc::SIGTERM) };
        let t = Instant::now();
        while t.elapsed() < Duration::from_secs(2) {
            if let Ok(Some(_)) = self.0.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn args() -> Vec<String> {
    std::env::args().skip(1).collect()
}

fn value_of(name: &str) -> Option<String> {
    let a = args();
    a.iter().position(|x| x == name).map(|i| {
        a.get(i + 1)
            .cloned()
            .unwrap_or_else(|| fail(&format!("{name} needs a value")))
    })
}

fn fail(msg: &str) -> ! {
    eprintln!("latency: {msg}\n\n{HELP}");
    std::process::exit(2);
}

/// The iceoryx2 echo in rigd's place: every sample answered at once with a command.
fn echo_iox(rig: &str, mode: WaitMode, realtime: bool) {
    use rig_protocol::{
        AccelSample, CoilCommand, CoilState, CommandReason, PROTOCOL_VERSION, RigName,
    };
    use rig_runtime::{NodeOptions, create_node, open_topic, open_wakeup};
    let rig = RigName::new(rig).unwrap_or_else(|e| fail(&e.to_string()));
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    ctrlc::set_handler(move || s.store(true, Ordering::Relaxed)).expect("signal handler");
    let node = create_node(
        &rig,
        &NodeOptions {
            node_name: "echo".into(),
        },
    )
    .expect("node");
    let coil_pub = open_topic::<CoilCommand>(&node)
        .expect("coil")
        .publisher_builder()
        .create()
        .expect("coil publisher");
    let coil_notifier = open_wakeup::<CoilCommand>(&node)
        .expect("coil wake-up")
        .notifier_builder()
        .create()
        .expect("notifier");
    let accel_sub = open_topic::<AccelSample>(&node)
        .expect("accel")
        .subscriber_builder()
        .buffer_size(rig_protocol::service::ACCEL_BUFFER)
        .create()
        .expect("accel subscriber");
    let listener = open_wakeup::<AccelSample>(&node)
        .expect("accel wake-up")
        .listener_builder()
        .create()
        .expect("listener");
    if realtime {
        // rigd's defaults, so that the comparison is of the loops and not of their scheduling.
        let r = realtime_thread(CONTROLLER_CPU, mode == WaitMode::Busy);
        eprintln!("echo: {}", r.one_line());
    }
    let mut seq = 0;
    let mut waiter = wait::Waiter::new(mode);
    while !stop.load(Ordering::Relaxed) {
        let mut got = false;
        while let Ok(Some(s)) = accel_sub.receive() {
            waiter.arrived(s.seq, s.t_ns, s.publish_mono_ns, rig_runtime::mono_ns());
            got = true;
            seq += 1;
            let _ = coil_pub.send_copy(CoilCommand {
                seq,
                answers_seq: s.seq,
                sample_t_ns: s.t_ns,
                publish_mono_ns: rig_runtime::mono_ns(),
                level: 1.0,
                version: PROTOCOL_VERSION,
                state: CoilState::On as u32,
                reason: CommandReason::Law as u32,
                stage: 0,
            });
            let _ = coil_notifier.notify();
        }
        if !got {
            // rigd's idle wait, at rigd's turn while samples come.
            waiter.idle(
                &listener,
                || accel_sub.has_samples().unwrap_or(false),
                Duration::from_millis(1),
            );
        }
    }
}

/// The UDP echo: every datagram back to its sender.
fn echo_udp(port: u16) {
    let sock = std::net::UdpSocket::bind(("127.0.0.1", port)).expect("bind the UDP echo");
    let _ = realtime_thread(CONTROLLER_CPU, false);
    sock.set_read_timeout(Some(Duration::from_millis(100)))
        .expect("timeout");
    let mut buf = [0u8; 64];
    loop {
        if let Ok((n, from)) = sock.recv_from(&mut buf) {
            let _ = sock.send_to(&buf[..n], from);
        }
    }
}

/// Statistics of round trips in send order, the first second (warm-up) apart.
fn percentiles(name: &str, rtts: &[u64], period_ns: u64, span_ns: (u64, u64)) -> RunResult {
    let warm = ((WARM_UP_S * rate_hz()) as usize).min(rtts.len());
    let max_start_us = rtts[..warm].iter().max().map_or(0.0, |x| *x as f64 / 1e3);
    let steady = &rtts[warm..];
    let (mut max_i, mut max_v) = (0, 0);
    for (i, &v) in steady.iter().enumerate() {
        if v >= max_v {
            (max_i, max_v) = (i, v);
        }
    }
    let late = steady.iter().filter(|&&v| v > period_ns).count() as u64;
    let mut v = steady.to_vec();
    v.sort_unstable();
    let p = |q: f64| {
        if v.is_empty() {
            0.0
        } else {
            v[(((v.len() - 1) as f64) * q).round() as usize] as f64 / 1e3
        }
    };
    RunResult {
        name: name.into(),
        p50_us: p(0.5),
        p99_us: p(0.99),
        p999_us: p(0.999),
        max_us: max_v as f64 / 1e3,
        max_at_s: (warm + max_i) as f64 / rate_hz(),
        max_start_us,
        late,
        samples: v.len() as u64,
        steps_per_s: 0.0,
        cpu_pct: 0.0,
        span_ns,
        freezes: Summary::default(),
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    if v.is_empty() { 0.0 } else { v[v.len() / 2] }
}

/// A run's rounds as one: percentiles are the rounds' medians (a burst of host noise in one
/// round moves them little), max and late cover every round.
fn combine(rounds: &[RunResult]) -> RunResult {
    let med = |f: fn(&RunResult) -> f64| median(rounds.iter().map(f).collect());
    let worst = rounds
        .iter()
        .max_by(|a, b| a.max_us.total_cmp(&b.max_us))
        .expect("at least one round");
    RunResult {
        name: worst.name.clone(),
        p50_us: med(|r| r.p50_us),
        p99_us: med(|r| r.p99_us),
        p999_us: med(|r| r.p999_us),
        max_us: worst.max_us,
        max_at_s: worst.max_at_s,
        max_start_us: rounds.iter().map(|r| r.max_start_us).fold(0.0, f64::max),
        late: rounds.iter().map(|r| r.late).sum(),
        samples: rounds.iter().map(|r| r.samples).sum(),
        steps_per_s: med(|r| r.steps_per_s),
        cpu_pct: med(|r| r.cpu_pct),
        span_ns: worst.span_ns,
        freezes: sum_freezes(&rounds.iter().map(|r| r.freezes).collect::<Vec<_>>()),
    }
}

fn print_row(label: &str, res: &RunResult) {
    println!(
        "{:<20} {:>8.1} {:>8.1} {:>9.1} {:>9.1} {:>6.2}s {:>7.2}% {:>7} {:>8.0}µs {:>9.0} {:>5.1}%  {}",
        label,
        res.p50_us,
        res.p99_us,
        res.p999_us,
        res.max_us,
        res.max_at_s,
        100.0 * res.late as f64 / res.samples.max(1) as f64,
        res.samples,
        res.max_start_us,
        res.steps_per_s,
        res.cpu_pct,
        freezes_cell(&res.freezes)
    );
}

/// The machine's floor: how late a SCHED_FIFO thread wakes from a sleep to each 10 kHz due
/// time (no IPC at all). On a VM whose vCPU halts when idle this dominates everything else.
fn timer_run(seconds: f64) -> RunResult {
    std::thread::spawn(move || {
        let _ = realtime_thread(CONTROLLER_CPU, false);
        let period = Duration::from_secs_f64(1.0 / rate_hz());
        let n = ((seconds + WARM_UP_S) * rate_hz()) as usize;
        let mut late_ns = vec![0u64; n];
        let (start, start_ns) = (Instant::now(), mono_ns());
        for (i, l) in late_ns.iter_mut().enumerate() {
            let due = start + period.mul_f64((i + 1) as f64);
            let now = Instant::now();
            if due > now {
                std::thread::sleep(due - now);
            }
            *l = Instant::now().saturating_duration_since(due).as_nanos() as u64;
        }
        let span = (start_ns + (WARM_UP_S * 1e9) as u64, mono_ns());
        percentiles("timer", &late_ns, period.as_nanos() as u64, span)
    })
    .join()
    .expect("timer thread")
}

/// rigd's default real-time options, SCHED_FIFO 50 and mlockall, for the calling thread
/// (the echoes, the UDP run's threads, the timer), pinned to `cpu`; `spins`: it busy-polls.
fn realtime_thread(cpu: &str, spins: bool) -> rig_runtime::realtime::Report {
    rig_runtime::realtime::apply(&rig_runtime::realtime::Request {
        cpu: cpu.parse().ok(),
        fifo_priority: 50,
        mlockall: true,
        spins,
        cpu_latency_us: cpu_latency_us(),
    })
}

fn cpu_latency_word() -> String {
    cpu_latency_us().map_or("off".into(), |us| us.to_string())
}

/// plant-sim against rigd or the echo: its own latency figures.
fn plant_run(name: &str, seconds: f64) -> RunResult {
    let mut rig = Rig::new("latency");
    let rig_name = rig.name.clone();
    let _echo;
    // The controller's loop thread: (process, thread name; None: the main thread).
    let controller: (i32, Option<&str>) = match name {
        // The default configuration but the wait (the harness would switch real time off
        // otherwise); `-normal`: real time off.
        n if n.starts_with("rigd-") || n.starts_with("lockstep-") => {
            let mode = n.split('-').nth(1).unwrap_or("event");
            let rt = if n.ends_with("-normal") {
                "off"
            } else {
                "auto"
            };
            let lat = cpu_latency_us().map_or(-1, i64::from);
            let cfg = rig.write("rigd.toml", &format!("[timing]\ncpu_latency_us = {lat}\n"));
            let i = rig.rigd(&[
                "--arm",
                "--wait",
                mode,
                "--realtime",
                rt,
                "--cpu",
                CONTROLLER_CPU,
                "--config",
                cfg.to_str().expect("UTF-8 scratch path"),
            ]);
            (rig.proc(i).pid(), Some("rigd-control"))
        }
        _ => {
            let mode = name
                .strip_prefix("echo-")
                .and_then(|m| m.split('-').next())
                .unwrap_or("event");
            let rt = if name.ends_with("-normal") {
                "normal"
            } else {
                "rt"
            };
            let exe = std::env::current_exe().expect("own path");
            _echo = Guard(
                Command::new(exe)
                    .args(["--echo-iox", &rig_name, mode, rt])
                    .args(["--cpu-latency-us", &cpu_latency_word()])
                    .stdin(Stdio::null())
                    .spawn()
                    .expect("start the echo"),
            );
            (_echo.0.id() as i32, None)
        }
    };
    // One second of warm-up before the measured ones.
    let dur = (seconds + WARM_UP_S).to_string();
    let mut p = vec![
        "--pulse",
        "shaker-matched",
        "--tau",
        "0.025",
        "--duration",
        &dur,
        "--json",
    ];
    // The same simulator in every run: SCHED_FIFO below the controller (which preempts it
    // where they share a CPU), memory locked, polling for the answer for half a period and
    // sleeping on the command wake-up for the rest.
    if !name.starts_with("lockstep") {
        p.extend_from_slice(&["--fifo-priority", "40", "--mlockall", "--cpu", PLANT_CPU]);
    }
    match name {
        "lockstep-event" => p.push("--lockstep"),
        "lockstep-busy" => p.extend_from_slice(&["--lockstep", "--wait", "busy"]),
        _ => {}
    }
    let rate = rate_hz().to_string();
    p.extend_from_slice(&["--rate", &rate]);
    let spawned_ns = mono_ns();
    let i = rig.plant(&p);
    let cpu = cpu_sampler(controller, seconds);
    rig.wait(i, Duration::from_secs_f64(seconds * 3.0 + 30.0));
    let ended_ns = mono_ns();
    let j = rig.proc(i).json();
    // plant-sim's steady figures are of the samples after its warm-up second of sample time,
    // which starts with its first sample: the first command came back just after it.
    let first_ns = j["first_command_mono_ns"].as_u64().unwrap_or(spawned_ns);
    let span_ns = (first_ns + (WARM_UP_S * 1e9) as u64, ended_ns);
    let l = &j["latency_steady_us"];
    let f = |k: &str| l[k].as_f64().unwrap_or(0.0);
    RunResult {
        name: name.into(),
        p50_us: f("p50"),
        p99_us: f("p99"),
        p999_us: f("p99_9"),
        max_us: f("max"),
        max_at_s: f("max_at_s"),
        max_start_us: j["latency_start_us"]["max"].as_f64().unwrap_or(0.0),
        late: l["late"].as_u64().unwrap_or(0),
        samples: l["count"].as_u64().unwrap_or(0),
        steps_per_s: j["steps_per_second"].as_f64().unwrap_or(0.0),
        cpu_pct: cpu.join().unwrap_or(0.0),
        span_ns,
        freezes: Summary::default(),
    }
}

/// CPU time of a thread of process `pid` so far, ns (`comm`: the thread's name; None: the
/// main thread).
fn thread_cpu_ns(pid: i32, comm: Option<&str>) -> Option<u64> {
    rig_tests::thread_cpu(pid)
        .into_iter()
        .find(|t| comm.map_or(t.tid == pid, |c| t.comm == c))
        .map(|t| t.ns)
}

/// The share of one core the controller thread uses over a run's measured samples, %: read
/// once the plant's warm-up second (and its start, 0.3 s) is over and again 0.1 s before its
/// last sample.
fn cpu_sampler(
    (pid, comm): (i32, Option<&'static str>),
    seconds: f64,
) -> std::thread::JoinHandle<f64> {
    std::thread::spawn(move || {
        let t0 = Instant::now();
        let from = Duration::from_secs_f64(WARM_UP_S + 0.3);
        let to = Duration::from_secs_f64(WARM_UP_S + (seconds - 0.1).max(0.4));
        std::thread::sleep(from);
        let (Some(c0), a) = (thread_cpu_ns(pid, comm), Instant::now()) else {
            return 0.0;
        };
        std::thread::sleep(to.saturating_sub(t0.elapsed()));
        let (Some(c1), b) = (thread_cpu_ns(pid, comm), Instant::now()) else {
            return 0.0;
        };
        100.0 * c1.saturating_sub(c0) as f64 / (b - a).as_nanos().max(1) as f64
    })
}

/// A UDP echo process, datagrams paced like the samples; round trip per datagram.
fn udp_run(seconds: f64) -> RunResult {
    let port = 20000 + (std::process::id() % 20000) as u16;
    let exe = std::env::current_exe().expect("own path");
    let _echo = Guard(
        Command::new(exe)
            .args(["--echo-udp", &port.to_string()])
            .stdin(Stdio::null())
            .spawn()
            .expect("start the UDP echo"),
    );
    std::thread::sleep(Duration::from_millis(200));
    let sock = std::net::UdpSocket::bind("127.0.0.1:0").expect("bind");
    sock.connect(("127.0.0.1", port)).expect("connect");
    let rx = sock.try_clone().expect("clone");
    rx.set_read_timeout(Some(Duration::from_millis(200)))
        .expect("timeout");
    let n = ((seconds + WARM_UP_S) * rate_hz()) as u64;
    let period = Duration::from_secs_f64(1.0 / rate_hz());
    let sent_at: Arc<Vec<std::sync::atomic::AtomicU64>> = Arc::new(
        (0..n)
            .map(|_| std::sync::atomic::AtomicU64::new(0))
            .collect(),
    );
    let s2 = sent_at.clone();
    let receiver = std::thread::spawn(move || {
        let _ = realtime_thread(PLANT_CPU, false);
        let mut rtts = vec![0; n as usize];
        let mut buf = [0u8; 16];
        while let Ok(k) = rx.recv(&mut buf) {
            if k < 8 {
                continue;
            }
            let now = rig_runtime::mono_ns();
            let seq = u64::from_le_bytes(buf[..8].try_into().unwrap());
            let t = s2[seq as usize].load(Ordering::Relaxed);
            rtts[seq as usize] = now.saturating_sub(t);
            if seq + 1 == n {
                break;
            }
        }
        rtts
    });
    // Paced as plant-sim paces under SCHED_FIFO: sleeping to each due time. In a thread of
    // its own: what it is given (FIFO, one CPU) would pass on to the processes started later.
    let sender = std::thread::spawn(move || {
        let _ = realtime_thread(PLANT_CPU, false);
        let (start, start_ns) = (Instant::now(), mono_ns());
        for seq in 0..n {
            let due = start + period.mul_f64(seq as f64);
            let now = Instant::now();
            if due > now {
                std::thread::sleep(due - now);
            }
            sent_at[seq as usize].store(rig_runtime::mono_ns(), Ordering::Relaxed);
            let _ = sock.send(&seq.to_le_bytes());
        }
        start_ns
    });
    let start_ns = sender.join().expect("sender");
    let rtts = receiver.join().expect("receiver");
    let span = (start_ns + (WARM_UP_S * 1e9) as u64, mono_ns());
    percentiles("udp-echo", &rtts, period.as_nanos() as u64, span)
}

fn machine() -> Value {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|c| {
            c.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|s| s.trim().to_string())
        })
        .unwrap_or_default();
    let kernel = std::fs::read_to_string("/proc/sys/kernel/osrelease")
        .unwrap_or_default()
        .trim()
        .to_string();
    let rt_runtime = std::fs::read_to_string("/proc/sys/kernel/sched_rt_runtime_us")
        .unwrap_or_default()
        .trim()
        .to_string();
    json!({
        "cpus": std::thread::available_parallelism().map_or(0, |n| n.get()),
        "cpu": cpu,
        "kernel": kernel,
        "sched_rt_runtime_us": rt_runtime,
    })
}

fn main() {
    let a = args();
    if a.iter().any(|x| x == "--help" || x == "-h") {
        println!("{HELP}");
        return;
    }
    if let Some(l) = value_of("--cpu-latency-us") {
        let v = parse_cpu_latency(&l).unwrap_or_else(|| {
            fail(&format!(
                "--cpu-latency-us {l:?}: µs in [0, 100000], or off"
            ))
        });
        let _ = CPU_LATENCY.set(v);
    }
    if let Some(i) = a.iter().position(|x| x == "--echo-iox") {
        let rig = a
            .get(i + 1)
            .cloned()
            .unwrap_or_else(|| fail("--echo-iox RIG MODE"));
        let mode = a
            .get(i + 2)
            .and_then(|m| WaitMode::parse(m))
            .unwrap_or_else(|| fail("--echo-iox RIG MODE: busy, event or anticipate"));
        let realtime = a.get(i + 3).is_none_or(|m| m != "normal");
        echo_iox(&rig, mode, realtime);
        return;
    }
    if let Some(p) = value_of("--echo-udp") {
        echo_udp(p.parse().unwrap_or_else(|_| fail("--echo-udp PORT")));
        return;
    }
    for x in &a {
        if x.starts_with("--")
            && !matches!(
                x.as_str(),
                "--seconds" | "--runs" | "--json" | "--rounds" | "--rate" | "--cpu-latency-us"
            )
        {
            fail(&format!("unknown option {x}"));
        }
    }
    if let Some(r) = value_of("--rate") {
        let hz = r
            .parse()
            .ok()
            .filter(|v: &f64| (1_000.0..=100_000.0).contains(v))
            .unwrap_or_else(|| fail(&format!("--rate {r:?}: a rate in [1000, 100000] Hz")));
        let _ = RATE.set(hz);
    }
    let seconds: f64 = value_of("--seconds")
        .map(|s| {
            s.parse()
                .ok()
                .filter(|v: &f64| *v > 0.0 && *v <= 3600.0)
                .unwrap_or_else(|| fail(&format!("--seconds {s:?}: a time in (0, 3600]")))
        })
        .unwrap_or(10.0);
    let runs: Vec<String> = value_of("--runs")
        .map(|l| l.split(',').map(|s| s.trim().to_string()).collect())
        .unwrap_or_else(|| DEFAULT_RUNS.iter().map(|s| s.to_string()).collect());
    for r in &runs {
        if !DEFAULT_RUNS.contains(&r.as_str()) && !OTHER_RUNS.contains(&r.as_str()) {
            fail(&format!("--runs: unknown run {r:?}"));
        }
    }
    let as_json = a.iter().any(|x| x == "--json");
    let rounds: usize = value_of("--rounds")
        .map(|s| {
            s.parse()
                .ok()
                .filter(|v: &usize| (1..=100).contains(v))
                .unwrap_or_else(|| fail(&format!("--rounds {s:?}: a count in [1, 100]")))
        })
        .unwrap_or(5);
    // The harness's (every Rig starts it): one witness for the program, not one more.
    // Started before any run: its threads' start-up lands in no measured span, and every
    // span is watched from its first instant.
    let witness = rig_tests::witness();
    if !as_json {
        println!(
            "loop latency at {:.0} Hz, {seconds} s per run in {rounds} interleaved rounds \
             (nylon 12 V, combined strategy)",
            rate_hz()
        );
        println!("freeze witness: {}", witness.how());
        println!(
            "CPU wake-up latency held by every loop: {}",
            cpu_latency_us().map_or("none (idle CPUs may halt)".into(), |us| format!(
                "≤ {us} µs"
            ))
        );
        println!(
            "{:<20} {:>8} {:>8} {:>9} {:>9} {:>7} {:>8} {:>7} {:>10} {:>9} {:>6}  freezes",
            "run",
            "p50 µs",
            "p99 µs",
            "p99.9 µs",
            "max µs",
            "max at",
            "late",
            "samples",
            "start max",
            "steps/s",
            "cpu"
        );
    }
    // Interleaved rounds: the host's noise changes from minute to minute (a VM's vCPU wakes
    // from halt in µs or in ms), so every run gets a slice of every period, and rigd is
    // compared with the echo round by round.
    let slice = seconds / rounds as f64;
    let mut by_round: Vec<Vec<RunResult>> = Vec::new();
    for round in 0..rounds {
        let mut this = Vec::new();
        for r in &runs {
            let res = match r.as_str() {
                "udp-echo" => udp_run(slice),
                "timer" => timer_run(slice),
                _ => plant_run(r, slice),
            }
            .with_freezes(witness);
            // The timer's and the UDP run's threads held it in this process: the next run
            // asks for its own.
            rig_runtime::realtime::release_cpu_latency();
            if !as_json && rounds > 1 {
                print_row(&format!("{} #{}", res.name, round + 1), &res);
            }
            this.push(res);
        }
        by_round.push(this);
    }
    let results: Vec<RunResult> = (0..runs.len())
        .map(|i| combine(&by_round.iter().map(|r| r[i].clone()).collect::<Vec<_>>()))
        .collect();
    let ratios = |mode: &str| -> Option<(f64, f64)> {
        let (d, e) = (
            runs.iter().position(|r| r == &format!("rigd-{mode}"))?,
            runs.iter().position(|r| r == &format!("echo-{mode}"))?,
        );
        let p50: Vec<f64> = by_round
            .iter()
            .map(|r| r[d].p50_us / r[e].p50_us.max(1e-9))
            .collect();
        let p99: Vec<f64> = by_round
            .iter()
            .map(|r| r[d].p99_us / r[e].p99_us.max(1e-9))
            .collect();
        Some((median(p50), median(p99)))
    };
    // The anticipating rigd against busy-poll and the bare event wake-up, round by round.
    let per_round = |a: &str, b: &str| -> Option<f64> {
        let (i, j) = (
            runs.iter().position(|r| r == a)?,
            runs.iter().position(|r| r == b)?,
        );
        Some(median(
            by_round
                .iter()
                .map(|r| r[i].p99_us / r[j].p99_us.max(1e-9))
                .collect(),
        ))
    };
    let anticipate = json!({
        "p99_over_rigd_busy": per_round("rigd-anticipate", "rigd-busy"),
        "p99_over_echo_event": per_round("rigd-anticipate", "echo-event"),
        "late_pct_in_quiet_rounds": quiet_late_pct(&runs, &by_round),
    });
    if as_json {
        let mut ratio = serde_json::Map::new();
        for mode in ["event", "busy"] {
            if let Some((a, b)) = ratios(mode) {
                ratio.insert(mode.into(), json!({"p50": a, "p99": b}));
            }
        }
        let out = json!({
            "rate_hz": rate_hz(),
            "cpu_latency_us": cpu_latency_us(),
            "seconds": seconds,
            "rounds": rounds,
            "runs": results.iter().map(RunResult::json).collect::<Vec<_>>(),
            "rigd_over_echo": ratio,
            "anticipate": anticipate,
            "machine": machine(),
            "freeze_witness": witness.how(),
        });
        println!("{}", serde_json::to_string_pretty(&out).expect("JSON"));
        return;
    }
    if rounds > 1 {
        println!("over the {rounds} rounds (percentiles: median of the rounds; max, late: all):");
    }
    for r in &results {
        print_row(&r.name, r);
    }
    for mode in ["event", "busy"] {
        if let Some((a, b)) = ratios(mode) {
            println!(
                "rigd / echo, {mode} (median of the rounds' ratios): p50 {a:.2}×, p99 {b:.2}×"
            );
        }
    }
    if let Some(b) = anticipate["p99_over_rigd_busy"].as_f64() {
        println!("rigd-anticipate / rigd-busy p99 (median of the rounds' ratios): {b:.2}×");
    }
    if let Some(e) = anticipate["p99_over_echo_event"].as_f64() {
        println!("rigd-anticipate / echo-event p99 (median of the rounds' ratios): {e:.2}×");
    }
    if let Some(l) = anticipate["late_pct_in_quiet_rounds"].as_f64() {
        println!("rigd-anticipate late in the rounds whose timer p99 is under 20 µs: {l:.3} %");
    }
    println!("machine: {}", machine());
}

/// rigd-anticipate's late share, %, over the rounds in which the machine's timer floor
/// (the `timer` run of the same round) had a p99 under 20 µs; None without such a round.
fn quiet_late_pct(runs: &[String], by_round: &[Vec<RunResult>]) -> Option<f64> {
    let t = runs.iter().position(|r| r == "timer")?;
    let a = runs.iter().position(|r| r == "rigd-anticipate")?;
    let quiet: Vec<&RunResult> = by_round
        .iter()
        .filter(|r| r[t].p99_us < 20.0)
        .map(|r| &r[a])
        .collect();
    let samples: u64 = quiet.iter().map(|r| r.samples).sum();
    (samples > 0).then(|| 100.0 * quiet.iter().map(|r| r.late).sum::<u64>() as f64 / samples as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_rounds_freezes_add_up_and_the_longest_is_kept() {
        let s = |count, max_ms, total_ms| Summary {
            count,
            max_ms,
            total_ms,
        };
        let all = sum_freezes(&[s(2, 101.0, 180.0), s(0, 0.0, 0.0), s(1, 40.0, 40.0)]);
        assert_eq!(all, s(3, 101.0, 220.0));
        assert_eq!(sum_freezes(&[]), Summary::default());
        assert!(sum_freezes(&[]).total_ms.is_sign_positive());
        assert_eq!(freezes_cell(&all), "3, max 101 ms");
        assert_eq!(freezes_cell(&Summary::default()), "0");
    }

    #[test]
    fn a_combined_run_carries_its_rounds_freezes() {
        let round = |max_us, freezes| RunResult {
            name: "timer".into(),
            p50_us: 10.0,
            p99_us: 20.0,
            p999_us: 30.0,
            max_us,
            max_at_s: 1.5,
            max_start_us: 0.0,
            late: 1,
            samples: 100,
            steps_per_s: 0.0,
            cpu_pct: 20.0,
            span_ns: (0, 1),
            freezes,
        };
        let one = Summary {
            count: 1,
            max_ms: 100.0,
            total_ms: 100.0,
        };
        let c = combine(&[round(5.0, one), round(100_000.0, one)]);
        assert_eq!(c.freezes.count, 2);
        assert_eq!(c.freezes.total_ms, 200.0);
        assert_eq!(c.freezes.max_ms, 100.0);
        let j = c.json();
        assert_eq!(j["freezes"]["count"], 2);
        assert_eq!(j["freezes"]["total_ms"], 200.0);
    }
}
