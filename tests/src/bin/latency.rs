//! End-to-end loop latency of rigd against the bare transports, in one run on one machine:
//! sample published by plant-sim (real time, 10 kHz) → the command answering it received
//! by plant-sim, with rigd in the loop (event wake-up, busy polling), with a trivial echo
//! over the same iceoryx2 services in rigd's place (the bare transport, same two modes),
//! and a UDP loopback echo paced the same way.
//!
//! `cargo run --release -p rig-tests --bin latency -- [--seconds S] [--runs LIST] [--json]`

use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use rig_tests::Rig;
use serde_json::{Value, json};

/// The default runs; `lockstep-event` and `lockstep-busy` (throughput in steps/s, the
/// plant waiting for every command) are asked for by name.
const DEFAULT_RUNS: [&str; 5] = [
    "rigd-event",
    "rigd-busy",
    "echo-event",
    "echo-busy",
    "udp-echo",
];
const ALL_RUNS: [&str; 7] = [
    "rigd-event",
    "rigd-busy",
    "echo-event",
    "echo-busy",
    "udp-echo",
    "lockstep-event",
    "lockstep-busy",
];
const RATE_HZ: f64 = 10_000.0;

const HELP: &str =
    "latency: loop latency of rigd and of the bare transports, same run, same machine

  --seconds S   length of each run (default 10)
  --runs LIST   comma-separated, from rigd-event, rigd-busy, echo-event, echo-busy, udp-echo
                (the default), lockstep-event, lockstep-busy (rigd and plant-sim in lock-step:
                throughput)
  --json        one JSON object: {\"runs\": [{\"name\", \"p50_us\", \"p99_us\", \"p999_us\",
                \"max_us\", \"late\", \"samples\"}], \"machine\": {...}}

Each run paces samples at 10 kHz in real time; a command (or datagram) that comes back after
the next sample was due is late. The text output gives rigd's ratio to the echo of the same
wake-up mode: the overhead rigd adds over iceoryx2 itself.";

#[derive(Debug, Clone)]
struct RunResult {
    name: String,
    p50_us: f64,
    p99_us: f64,
    p999_us: f64,
    max_us: f64,
    late: u64,
    samples: u64,
    steps_per_s: f64,
}

impl RunResult {
    fn json(&self) -> Value {
        json!({"name": self.name, "p50_us": self.p50_us, "p99_us": self.p99_us,
               "p999_us": self.p999_us, "max_us": self.max_us, "late": self.late,
               "samples": self.samples, "steps_per_s": self.steps_per_s})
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
fn echo_iox(rig: &str, busy: bool) {
    use rig_protocol::{
        AccelSample, CoilCommand, CoilState, CommandReason, NodeOptions, PROTOCOL_VERSION, RigName,
        create_node, open_topic, open_wakeup,
    };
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
    let mut seq = 0;
    while !stop.load(Ordering::Relaxed) {
        let mut got = false;
        while let Ok(Some(s)) = accel_sub.receive() {
            got = true;
            seq += 1;
            let _ = coil_pub.send_copy(CoilCommand {
                seq,
                answers_seq: s.seq,
                sample_t_ns: s.t_ns,
                publish_mono_ns: rig_protocol::mono_ns(),
                level: 1.0,
                version: PROTOCOL_VERSION,
                state: CoilState::On as u32,
                reason: CommandReason::Law as u32,
                stage: 0,
            });
            let _ = coil_notifier.notify();
        }
        if !got {
            if busy {
                std::hint::spin_loop();
            } else {
                let _ = listener.timed_wait(|_| {}, Duration::from_millis(1));
            }
        }
    }
}

/// The UDP echo: every datagram back to its sender.
fn echo_udp(port: u16) {
    let sock = std::net::UdpSocket::bind(("127.0.0.1", port)).expect("bind the UDP echo");
    sock.set_read_timeout(Some(Duration::from_millis(100)))
        .expect("timeout");
    let mut buf = [0u8; 64];
    loop {
        if let Ok((n, from)) = sock.recv_from(&mut buf) {
            let _ = sock.send_to(&buf[..n], from);
        }
    }
}

fn percentiles(name: &str, mut v: Vec<u64>, late: u64) -> RunResult {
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
        max_us: v.last().map_or(0.0, |x| *x as f64 / 1e3),
        late,
        samples: v.len() as u64,
        steps_per_s: 0.0,
    }
}

/// plant-sim against rigd or the echo: its own latency figures.
fn plant_run(name: &str, seconds: f64) -> RunResult {
    let mut rig = Rig::new("latency");
    let rig_name = rig.name.clone();
    let _echo;
    match name {
        "rigd-event" => {
            rig.rigd(&["--arm", "--wait", "event"]);
        }
        "rigd-busy" | "lockstep-busy" => {
            rig.rigd(&["--arm", "--wait", "busy"]);
        }
        "lockstep-event" => {
            rig.rigd(&["--arm", "--wait", "event"]);
        }
        _ => {
            let mode = if name == "echo-busy" { "busy" } else { "event" };
            let exe = std::env::current_exe().expect("own path");
            _echo = Guard(
                Command::new(exe)
                    .args(["--echo-iox", &rig_name, mode])
                    .stdin(Stdio::null())
                    .spawn()
                    .expect("start the echo"),
            );
        }
    }
    let dur = seconds.to_string();
    let mut p = vec![
        "--pulse",
        "shaker",
        "--tau",
        "0.025",
        "--duration",
        &dur,
        "--json",
    ];
    match name {
        "lockstep-event" => p.push("--lockstep"),
        "lockstep-busy" => p.extend_from_slice(&["--lockstep", "--wait", "busy"]),
        _ => {}
    }
    let i = rig.plant(&p);
    rig.wait(i, Duration::from_secs_f64(seconds * 3.0 + 30.0));
    let j = rig.proc(i).json();
    let l = &j["latency_us"];
    let f = |k: &str| l[k].as_f64().unwrap_or(0.0);
    RunResult {
        name: name.into(),
        p50_us: f("p50"),
        p99_us: f("p99"),
        p999_us: f("p99_9"),
        max_us: f("max"),
        late: j["late_commands"].as_u64().unwrap_or(0),
        samples: l["count"].as_u64().unwrap_or(0),
        steps_per_s: j["steps_per_second"].as_f64().unwrap_or(0.0),
    }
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
    let n = (seconds * RATE_HZ) as u64;
    let period = Duration::from_secs_f64(1.0 / RATE_HZ);
    let sent_at: Arc<Vec<std::sync::atomic::AtomicU64>> = Arc::new(
        (0..n)
            .map(|_| std::sync::atomic::AtomicU64::new(0))
            .collect(),
    );
    let s2 = sent_at.clone();
    let receiver = std::thread::spawn(move || {
        let mut rtts = Vec::with_capacity(n as usize);
        let mut late = 0;
        let mut buf = [0u8; 16];
        while let Ok(k) = rx.recv(&mut buf) {
            if k < 8 {
                continue;
            }
            let now = rig_protocol::mono_ns();
            let seq = u64::from_le_bytes(buf[..8].try_into().unwrap());
            let t = s2[seq as usize].load(Ordering::Relaxed);
            let rtt = now.saturating_sub(t);
            if rtt > period.as_nanos() as u64 {
                late += 1;
            }
            rtts.push(rtt);
            if seq + 1 == n {
                break;
            }
        }
        (rtts, late)
    });
    let start = Instant::now();
    for seq in 0..n {
        let due = start + period.mul_f64(seq as f64);
        loop {
            let now = Instant::now();
            if now >= due {
                break;
            }
            if due - now > Duration::from_micros(200) {
                std::thread::sleep(Duration::from_micros(100));
            } else {
                std::hint::spin_loop();
            }
        }
        sent_at[seq as usize].store(rig_protocol::mono_ns(), Ordering::Relaxed);
        let _ = sock.send(&seq.to_le_bytes());
    }
    let (rtts, late) = receiver.join().expect("receiver");
    percentiles("udp-echo", rtts, late)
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
    if let Some(i) = a.iter().position(|x| x == "--echo-iox") {
        let rig = a
            .get(i + 1)
            .cloned()
            .unwrap_or_else(|| fail("--echo-iox RIG MODE"));
        let busy = a.get(i + 2).is_some_and(|m| m == "busy");
        echo_iox(&rig, busy);
        return;
    }
    if let Some(p) = value_of("--echo-udp") {
        echo_udp(p.parse().unwrap_or_else(|_| fail("--echo-udp PORT")));
        return;
    }
    for x in &a {
        if x.starts_with("--") && !matches!(x.as_str(), "--seconds" | "--runs" | "--json") {
            fail(&format!("unknown option {x}"));
        }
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
        if !ALL_RUNS.contains(&r.as_str()) {
            fail(&format!("--runs: unknown run {r:?}"));
        }
    }
    let as_json = a.iter().any(|x| x == "--json");
    if !as_json {
        println!(
            "loop latency at {RATE_HZ:.0} Hz, {seconds} s per run (nylon 12 V, combined strategy)"
        );
        println!(
            "{:<15} {:>9} {:>9} {:>10} {:>9} {:>8} {:>9} {:>10}",
            "run", "p50 µs", "p99 µs", "p99.9 µs", "max µs", "late", "samples", "steps/s"
        );
    }
    let mut results: Vec<RunResult> = Vec::new();
    for r in &runs {
        let res = if r == "udp-echo" {
            udp_run(seconds)
        } else {
            plant_run(r, seconds)
        };
        if !as_json {
            println!(
                "{:<15} {:>9.1} {:>9.1} {:>10.1} {:>9.1} {:>8} {:>9} {:>10.0}",
                res.name,
                res.p50_us,
                res.p99_us,
                res.p999_us,
                res.max_us,
                res.late,
                res.samples,
                res.steps_per_s
            );
        }
        results.push(res);
    }
    if as_json {
        let out = json!({
            "rate_hz": RATE_HZ,
            "seconds": seconds,
            "runs": results.iter().map(RunResult::json).collect::<Vec<_>>(),
            "machine": machine(),
        });
        println!("{}", serde_json::to_string_pretty(&out).expect("JSON"));
        return;
    }
    for mode in ["event", "busy"] {
        let find = |n: String| results.iter().find(|r| r.name == n);
        if let (Some(d), Some(e)) = (find(format!("rigd-{mode}")), find(format!("echo-{mode}"))) {
            println!(
                "rigd / echo, {mode}: p50 {:.2}×, p99 {:.2}×, late {} vs {}",
                d.p50_us / e.p50_us.max(1e-9),
                d.p99_us / e.p99_us.max(1e-9),
                d.late,
                e.late
            );
        }
    }
    println!("machine: {}", machine());
}
