//! End-to-end loop latency of rigd with plant-sim, the figures of the README: sample
//! published by the source → its coil command received by the source, in real time at
//! 10 kHz (event wake-up and busy polling), and lock-step throughput.
//!
//! `cargo run --release -p rig-tests --bin latency -- [SECONDS]`

use std::time::Duration;

use rig_tests::Rig;

fn main() {
    let seconds: f64 = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(10.0);
    let dur = seconds.to_string();
    println!("rigd ↔ plant-sim, nylon 12 V, combined strategy, {seconds} s per run");
    println!(
        "{:<34} {:>9} {:>9} {:>9} {:>9} {:>7} {:>12}",
        "mode", "p50 µs", "p99 µs", "p99.9 µs", "max µs", "late", "steps/s"
    );
    let cases: [(&str, &[&str], &[&str]); 4] = [
        ("real time, rigd event wake-up", &["--wait", "event"], &[]),
        ("real time, rigd busy-poll", &["--wait", "busy"], &[]),
        (
            "lock-step, both event wake-up",
            &["--wait", "event"],
            &["--lockstep"],
        ),
        (
            "lock-step, both busy-poll",
            &["--wait", "busy"],
            &["--lockstep", "--wait", "busy"],
        ),
    ];
    for (label, rigd_args, plant_args) in cases {
        let mut rig = Rig::new("latency");
        let mut a = vec!["--arm"];
        a.extend_from_slice(rigd_args);
        rig.rigd(&a);
        let mut p = vec![
            "--pulse",
            "shaker",
            "--tau",
            "0.025",
            "--duration",
            dur.as_str(),
            "--json",
        ];
        p.extend_from_slice(plant_args);
        let i = rig.plant(&p);
        rig.wait(i, Duration::from_secs_f64(seconds * 3.0 + 30.0));
        let j = rig.proc(i).json();
        let l = &j["latency_us"];
        let f = |v: &serde_json::Value| v.as_f64().map_or("-".into(), |x| format!("{x:.1}"));
        println!(
            "{label:<34} {:>9} {:>9} {:>9} {:>9} {:>7} {:>12.0}",
            f(&l["p50"]),
            f(&l["p99"]),
            f(&l["p99_9"]),
            f(&l["max"]),
            j["late_commands"],
            j["steps_per_second"].as_f64().unwrap_or(0.0)
        );
    }
}
