//! The lab's data plane on Zenoh, measured on this machine (loopback, through a router):
//!
//! 1. **One real rig** (plant-sim at 10 kHz in real time, rigd, rig-bridge, a router of
//!    `rig-bridge --router`) into `rigctl record --zenoh`, at each decimation asked for:
//!    delivery latency (bridge in → recorder out), messages lost against the bridge's
//!    numbers, the CPU of the bridge, the router and the recorder, and the loopback traffic
//!    (both hops, bridge → router → recorder); then the same rig watched by
//!    `rigctl monitor --zenoh` alone (what a desk takes), for its traffic.
//! 2. **Synthetic full-rate rigs** (this process publishes, per rig, what a bridge of a 10 kHz
//!    rig publishes: samples, coil commands, telemetry and simulator truth at 10 kHz each with
//!    the bridge's header, the status at 10 Hz, a liveliness token) through one router into
//!    one archive (`rigctl record --zenoh --rigs`), for each count of rigs asked for, until
//!    the archive loses a message or the publishers cannot keep the rate.
//!
//! `cargo run --release -p rig-tests --bin lab -- [--seconds S] [--decimate LIST]
//! [--rigs LIST] [--json]`. Every process shares the machine's two cores with the others:
//! on a lab's network, each bridge has its rig's PC to itself (docs/measurements.md).

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use rig_client::lab::{self, Header};
use rig_protocol::{AccelSample, CoilCommand, RigStatus, SimTruth, Telemetry};
use rig_runtime::mono_ns;
use rig_tests::Rig;
use serde_json::{Value, json};
use zenoh::Wait;

/// CPU time (user + system) of process `pid`, ns, from `/proc/PID/stat` (10 ms ticks: over
/// a run of seconds, well under a percent).
fn cpu_ns(pid: i32) -> u64 {
    let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
        return 0;
    };
    let after = stat.rsplit_once(") ").map_or("", |(_, r)| r);
    let f: Vec<u64> = after
        .split_whitespace()
        .map(|x| x.parse().unwrap_or(0))
        .collect();
    // Fields 14 and 15 of stat(5), counted from `state` (field 3) here.
    let ticks = f.get(11).copied().unwrap_or(0) + f.get(12).copied().unwrap_or(0);
    // SAFETY: sysconf has no preconditions.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) }.max(1) as u64;
    ticks * 1_000_000_000 / hz
}

/// Bytes received on the loopback interface so far (`/proc/net/dev`).
fn loopback_bytes() -> u64 {
    let dev = std::fs::read_to_string("/proc/net/dev").unwrap_or_default();
    dev.lines()
        .find_map(|l| l.trim_start().strip_prefix("lo:"))
        .and_then(|r| r.split_whitespace().next()?.parse().ok())
        .unwrap_or(0)
}

/// How long a process may take to say it has started.
const START: Duration = Duration::from_secs(30);

/// CPU of a process over a window: the share of one core.
struct Cpu {
    pid: i32,
    from: u64,
}

impl Cpu {
    fn start(pid: i32) -> Self {
        Self {
            pid,
            from: cpu_ns(pid),
        }
    }

    fn share(&self, seconds: f64) -> f64 {
        cpu_ns(self.pid).saturating_sub(self.from) as f64 / 1e9 / seconds
    }
}

/// One real rig through the router into the recorder, with `--decimate d`.
fn real_rig(seconds: f64, d: u32) -> Value {
    let endpoint = format!("tcp/127.0.0.1:{}", rig_tests::free_port());
    let mut lab = Rig::new("labbench");
    let r = lab.zenoh_router(&endpoint, None);
    let mut rig = Rig::new("labrig");
    let name = rig.name.clone();
    rig.rigd(&[]);
    let total = format!("{}", seconds * 2.0 + 20.0);
    rig.plant(&["--pulse", "impulse", "--repeat", "1", "--duration", &total]);
    let dec = d.to_string();
    let b = rig.spawn(
        "bridge",
        "rig-bridge",
        &["--rig", &name, "--zenoh", &endpoint, "--decimate", &dec],
        &[],
    );
    rig.wait_for_log(b, "rigd found", START);
    std::thread::sleep(Duration::from_secs(2));

    // The archive: everything.
    let secs = seconds.to_string();
    let out = lab.path("rec.mcap");
    let rec = lab.spawn(
        "record",
        "rigctl",
        &[
            "--zenoh",
            &endpoint,
            "record",
            "--rig",
            &name,
            "--out",
            out.to_str().unwrap(),
            "--duration",
            &secs,
            "--json",
        ],
        &[],
    );
    lab.wait_for_log(rec, "recording rig", START);
    let (bridge_pid, router_pid, rec_pid) =
        (rig.proc(b).pid(), lab.proc(r).pid(), lab.proc(rec).pid());
    let cpus = [bridge_pid, router_pid, rec_pid].map(Cpu::start);
    let lo = loopback_bytes();
    let t = Instant::now();
    // Read while the recorder still runs (a process's CPU is gone with it).
    std::thread::sleep(Duration::from_secs_f64(seconds - 0.5));
    let el = t.elapsed().as_secs_f64();
    let lo_rate = (loopback_bytes() - lo) as f64 / el;
    let shares = cpus.map(|c| c.share(el));
    assert!(
        lab.wait(rec, Duration::from_secs_f64(seconds + 60.0))
            .success(),
        "recording: {}",
        lab.logs()
    );
    let summary = lab.proc(rec).json();

    // A desk: the monitor alone, decimated or not as the bridge is.
    let lo = loopback_bytes();
    let desk_cpu_from = cpu_ns(bridge_pid);
    let t = Instant::now();
    let mut cmd = std::process::Command::new(rig_tests::bin("rigctl"));
    cmd.args([
        "--zenoh",
        &endpoint,
        "monitor",
        "--rig",
        &name,
        "--plain",
        "--duration",
        &secs,
    ]);
    let m = rig_tests::run_with_timeout(cmd, Duration::from_secs_f64(seconds + 30.0));
    assert!(m.status.success(), "monitor: {}", rig_tests::text(&m).1);
    let el_desk = t.elapsed().as_secs_f64();
    let desk_rate = (loopback_bytes() - lo) as f64 / el_desk;
    let bridge_desk = (cpu_ns(bridge_pid) - desk_cpu_from) as f64 / 1e9 / el_desk;

    let net = &summary["network"];
    let messages = summary["messages_written"].as_f64().unwrap_or(0.0);
    json!({
        "decimate": d,
        "seconds": el,
        "messages_per_s": messages / el,
        "latency_us": net["latency_us"],
        "network_lost": net["lost"],
        "recorder_gaps": summary["recorder_gaps"],
        "cpu_share": {"bridge": shares[0], "router": shares[1], "recorder": shares[2]},
        "loopback_mbit_s": lo_rate * 8.0 / 1e6,
        "desk_monitor": {"loopback_mbit_s": desk_rate * 8.0 / 1e6, "bridge_cpu_share": bridge_desk},
    })
}

/// What one synthetic rig published.
#[derive(Default)]
struct Published {
    messages: AtomicU64,
}

/// Publishes as a 10 kHz rig's bridge does, on its own Zenoh session, until `stop`.
fn synthetic_rig(endpoint: &str, name: &str, stop: &AtomicBool, out: &Published) {
    let session = lab::open(endpoint, None, lab::Role::Client).expect("a synthetic rig's session");
    let _token = session
        .liveliness()
        .declare_token(lab::alive_key(name))
        .wait()
        .expect("token");
    let pubs: Vec<_> = [0usize, 1, 2, 4, 5]
        .iter()
        .map(|&i| {
            let p = session
                .declare_publisher(lab::key(name, lab::suffix(i)))
                .encoding(lab::encoding(i))
                .congestion_control(zenoh::qos::CongestionControl::Block)
                .wait()
                .expect("publisher");
            (i, p)
        })
        .collect();
    let session_id = mono_ns();
    let mut seq = [0u64; lab::STREAM_COUNT];
    let mut buf = [0u8; 1024];
    let started = Instant::now();
    let mut n: u64 = 0;
    while !stop.load(Ordering::Relaxed) {
        // Samples due by now at 10 kHz, in the bursts a 1 ms tick gives.
        let due = (started.elapsed().as_secs_f64() * 10_000.0) as u64;
        if n >= due {
            std::thread::sleep(Duration::from_micros(500));
            continue;
        }
        for (i, p) in &pubs {
            if *i == 4 && !n.is_multiple_of(1000) {
                continue;
            }
            let t_ns = n * 100_000;
            let len = match i {
                0 => rig_client::mcapfmt::encode_into(
                    &AccelSample {
                        seq: n,
                        t_ns,
                        ..Default::default()
                    },
                    &mut buf,
                ),
                1 => rig_client::mcapfmt::encode_into(
                    &CoilCommand {
                        seq: n,
                        ..Default::default()
                    },
                    &mut buf,
                ),
                2 => rig_client::mcapfmt::encode_into(
                    &Telemetry {
                        seq: n,
                        t_ns,
                        ..Default::default()
                    },
                    &mut buf,
                ),
                4 => rig_client::mcapfmt::encode_into(
                    &RigStatus {
                        uptime_s: n as f64 * 1e-4,
                        ..Default::default()
                    },
                    &mut buf,
                ),
                _ => rig_client::mcapfmt::encode_into(
                    &SimTruth {
                        seq: n,
                        t_ns,
                        ..Default::default()
                    },
                    &mut buf,
                ),
            }
            .expect("fits");
            let h = Header {
                session: session_id,
                seq: seq[*i],
                log_time: t_ns,
                bridge_in_ns: mono_ns(),
                age_ns: 0,
            };
            seq[*i] += 1;
            let _ = p
                .put(buf[..len].to_vec())
                .attachment(h.encode().to_vec())
                .wait();
            out.messages.fetch_add(1, Ordering::Relaxed);
        }
        n += 1;
    }
    let _ = session.close().wait();
}

/// `count` synthetic rigs through one router into one archive for `seconds`.
fn synthetic(seconds: f64, count: usize) -> Value {
    let endpoint = format!("tcp/127.0.0.1:{}", rig_tests::free_port());
    let mut lab = Rig::new("labsyn");
    let r = lab.zenoh_router(&endpoint, None);
    let prefix = format!("s{}x{count}", std::process::id());
    let names: Vec<String> = (0..count).map(|k| format!("{prefix}_{k}")).collect();
    let stop = AtomicBool::new(false);
    let published: Vec<Published> = (0..count).map(|_| Published::default()).collect();
    let result = std::thread::scope(|s| {
        for (name, out) in names.iter().zip(&published) {
            let (endpoint, stop) = (&endpoint, &stop);
            s.spawn(move || synthetic_rig(endpoint, name, stop, out));
        }
        std::thread::sleep(Duration::from_secs(2));
        let dir = lab.path("archive");
        let secs = seconds.to_string();
        let pattern = format!("{prefix}_*");
        let rec = lab.spawn(
            "archive",
            "rigctl",
            &[
                "--zenoh",
                &endpoint,
                "record",
                "--rigs",
                &pattern,
                "--out",
                dir.to_str().unwrap(),
                "--duration",
                &secs,
                "--json",
            ],
            &[],
        );
        let t = Instant::now();
        while lab.proc(rec).stderr_text().matches("recording rig").count() < count {
            assert!(
                t.elapsed() < Duration::from_secs(30) && lab.proc(rec).is_running(),
                "archive: {}",
                lab.logs()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
        let cpus = [
            Cpu::start(lab.proc(r).pid()),
            Cpu::start(lab.proc(rec).pid()),
            Cpu::start(std::process::id() as i32),
        ];
        let from: Vec<u64> = published
            .iter()
            .map(|p| p.messages.load(Ordering::Relaxed))
            .collect();
        let t = Instant::now();
        std::thread::sleep(Duration::from_secs_f64(seconds - 0.5));
        let el = t.elapsed().as_secs_f64();
        let rate: f64 = published
            .iter()
            .zip(&from)
            .map(|(p, f)| (p.messages.load(Ordering::Relaxed) - f) as f64)
            .sum::<f64>()
            / el
            / count as f64;
        let shares = cpus.map(|c| c.share(el));
        let ok = lab
            .wait(rec, Duration::from_secs_f64(seconds * 4.0 + 60.0))
            .success();
        stop.store(true, Ordering::Relaxed);
        assert!(ok, "archive failed: {}", lab.logs());
        let summaries = lab.proc(rec).json();
        let rigs = summaries.as_array().cloned().unwrap_or_default();
        let lost: u64 = rigs
            .iter()
            .map(|r| r["network"]["lost"].as_u64().unwrap_or(0))
            .sum();
        let gaps: u64 = rigs
            .iter()
            .map(|r| r["recorder_gaps"].as_u64().unwrap_or(0))
            .sum();
        let p = |q: &str| {
            rigs.iter()
                .filter_map(|r| r["network"]["latency_us"][q].as_f64())
                .fold(0.0f64, f64::max)
        };
        json!({
            "rigs": count,
            "recorded": rigs.len(),
            "seconds": el,
            "published_per_rig_per_s": rate,
            "full_rate_per_rig_per_s": 40_010.0,
            "network_lost": lost,
            "recorder_gaps": gaps,
            "latency_us_worst_rig": {"p50": p("p50"), "p99": p("p99"), "max": p("max")},
            "cpu_share": {"router": shares[0], "archive": shares[1], "publishers": shares[2]},
        })
    });
    lab.proc(r).signal(libc::SIGINT);
    result
}

fn main() {
    let mut seconds = 15.0;
    let mut decimations = vec![1u32, 10, 100];
    let mut counts = vec![1usize, 2, 4, 8, 16];
    let mut as_json = false;
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut it = args.iter();
    while let Some(a) = it.next() {
        let mut list = || -> Vec<String> {
            it.next()
                .map(|v| v.split(',').map(str::to_owned).collect())
                .unwrap_or_default()
        };
        match a.as_str() {
            "--seconds" => seconds = list()[0].parse().expect("--seconds S"),
            "--decimate" => decimations = list().iter().filter_map(|v| v.parse().ok()).collect(),
            "--rigs" => counts = list().iter().filter_map(|v| v.parse().ok()).collect(),
            "--json" => as_json = true,
            "-h" | "--help" => {
                println!(
                    "lab [--seconds S] [--decimate LIST] [--rigs LIST] [--json]: the lab's \
                     Zenoh data plane measured (see the doc comment of tests/src/bin/lab.rs)"
                );
                return;
            }
            other => panic!("unknown argument {other} (--help)"),
        }
    }
    let mut real = Vec::new();
    for d in &decimations {
        let v = real_rig(seconds, *d);
        eprintln!("one rig, --decimate {d}: {v}");
        real.push(v);
    }
    let mut syn = Vec::new();
    for n in &counts {
        let v = synthetic(seconds, *n);
        eprintln!("{n} synthetic rigs: {v}");
        let full = v["published_per_rig_per_s"].as_f64().unwrap_or(0.0) / 40_010.0;
        let lost = v["network_lost"].as_u64().unwrap_or(1) > 0;
        // Keeping up: the archive's delivery stays within 100 ms (beyond, its backlog grows
        // for as long as the rigs publish, whatever the buffers hold).
        let behind = v["latency_us_worst_rig"]["p50"]
            .as_f64()
            .unwrap_or(f64::MAX)
            > 100_000.0;
        syn.push(v);
        if lost || full < 0.9 || behind {
            eprintln!(
                "the limit: {n} rigs (lost messages, the publishers below 90 % of the rate, or \
                 the archive 100 ms behind)"
            );
            break;
        }
    }
    let all = json!({"one_rig": real, "synthetic": syn});
    if as_json {
        println!("{}", serde_json::to_string_pretty(&all).unwrap());
    } else {
        for v in &real {
            println!(
                "one rig, decimate {:>3}: latency p50 {:>8.0} µs p99 {:>8.0} µs, lost {}, \
                 {:.0} msg/s; CPU bridge {:.0} %, router {:.0} %, recorder {:.0} %; loopback \
                 {:.1} Mbit/s; a monitor desk alone {:.1} Mbit/s",
                v["decimate"],
                v["latency_us"]["p50"].as_f64().unwrap_or(f64::NAN),
                v["latency_us"]["p99"].as_f64().unwrap_or(f64::NAN),
                v["network_lost"],
                v["messages_per_s"].as_f64().unwrap_or(0.0),
                v["cpu_share"]["bridge"].as_f64().unwrap_or(0.0) * 100.0,
                v["cpu_share"]["router"].as_f64().unwrap_or(0.0) * 100.0,
                v["cpu_share"]["recorder"].as_f64().unwrap_or(0.0) * 100.0,
                v["loopback_mbit_s"].as_f64().unwrap_or(0.0),
                v["desk_monitor"]["loopback_mbit_s"].as_f64().unwrap_or(0.0),
            );
        }
        for v in &syn {
            println!(
                "{:>2} synthetic rigs: {:.0} % of the full rate published, lost {}, recorder \
                 gaps {}, worst rig's latency p50 {:.0} µs p99 {:.0} µs; CPU router {:.0} %, \
                 archive {:.0} %, publishers {:.0} %",
                v["rigs"],
                v["published_per_rig_per_s"].as_f64().unwrap_or(0.0) / 400.1,
                v["network_lost"],
                v["recorder_gaps"],
                v["latency_us_worst_rig"]["p50"].as_f64().unwrap_or(0.0),
                v["latency_us_worst_rig"]["p99"].as_f64().unwrap_or(0.0),
                v["cpu_share"]["router"].as_f64().unwrap_or(0.0) * 100.0,
                v["cpu_share"]["archive"].as_f64().unwrap_or(0.0) * 100.0,
                v["cpu_share"]["publishers"].as_f64().unwrap_or(0.0) * 100.0,
            );
        }
    }
}
