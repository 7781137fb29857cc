//! Soak of the serial closed loop (not a test): plant-sim as the board at 10 kHz with 0.1 %
//! of its bytes corrupted, rig-daq, and rigd restarted every minute (SIGKILL and SIGTERM in
//! turn), a tap every 2 s. Prints lost samples, lost commands, resident memory at the start
//! and the end, every time to the safe state, and the damping of the taps; and the freezes
//! of the machine (a vCPU the host stood still) that a freeze witness saw meanwhile, over the
//! whole soak and per rigd run, so that a slow safe state or an undamped tap can be told
//! from the machine's pause.
//!
//! `cargo run --release -p rig-tests --bin soak -- [--minutes 10] [--every 60] [--json]`

use std::time::{Duration, Instant};

use rig_runtime::freeze::Summary;
use rig_tests::{Rig, json_after_ports};
use serde_json::{Value, json};

fn arg(name: &str, default: f64) -> f64 {
    let a: Vec<String> = std::env::args().collect();
    a.iter()
        .position(|x| x == name)
        .and_then(|i| a.get(i + 1))
        .map(|v| {
            v.parse()
                .unwrap_or_else(|_| panic!("{name} {v:?}: not a number"))
        })
        .unwrap_or(default)
}

/// Resident memory of a process, KiB.
fn rss_kib(pid: i32) -> u64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))?
                .split_whitespace()
                .nth(1)?
                .parse()
                .ok()
        })
        .unwrap_or(0)
}

fn freezes_json(s: &Summary) -> Value {
    json!({"count": s.count, "max_ms": s.max_ms, "total_ms": s.total_ms})
}

/// The periods between rigd's restarts: from the start to the first kill, kill to kill, the
/// last kill to the end.
fn periods(start_ns: u64, kills_ns: &[u64], end_ns: u64) -> Vec<(u64, u64)> {
    let mut edges = vec![start_ns];
    edges.extend(
        kills_ns
            .iter()
            .copied()
            .filter(|&k| k > start_ns && k < end_ns),
    );
    edges.push(end_ns);
    edges.windows(2).map(|w| (w[0], w[1])).collect()
}

fn main() {
    if std::env::args().any(|a| a == "--help" || a == "-h") {
        println!(
            "soak: the serial closed loop at 10 kHz for --minutes (10), rigd restarted every \
             --every seconds (60; SIGKILL and SIGTERM in turn), 0.1 % of the board's bytes \
             corrupted (--corrupt 0.001); --json prints the figures as JSON"
        );
        return;
    }
    let minutes = arg("--minutes", 10.0);
    let every = arg("--every", 60.0);
    let corrupt = arg("--corrupt", 0.001);
    let as_json = std::env::args().any(|a| a == "--json");
    let total_s = minutes * 60.0;
    // The harness's (every Rig starts it, and says how it runs): one witness, not one more.
    let witness = rig_tests::witness();

    let mut rig = Rig::new("soak");
    let start_ns = rig_runtime::mono_ns();
    let name = rig.name.clone();
    let link = rig.path("board.tty");
    let dur = format!("{}", total_s + 3.0);
    let corrupt_s = corrupt.to_string();
    let rigd_args = ["--arm", "--mode", "residual"];
    let mut rigd = rig.rigd(&rigd_args);
    let board = rig.plant(&[
        "--serial",
        "--link",
        link.to_str().unwrap(),
        "--rate",
        "10000",
        "--pulse",
        "impulse",
        "--onset",
        "0.5",
        "--repeat",
        "2.0",
        "--duration",
        &dur,
        "--serial-corrupt",
        &corrupt_s,
        "--json",
    ]);
    rig.wait_for_link(&link);
    let daq = rig.spawn(
        "rig-daq",
        "rig-daq",
        &["--rig", &name, "--port", link.to_str().unwrap(), "--json"],
        &[],
    );
    let t0 = Instant::now();
    std::thread::sleep(Duration::from_secs(2));
    let (board_pid, daq_pid) = (rig.proc(board).pid(), rig.proc(daq).pid());
    let rss_start = json!({
        "board_kib": rss_kib(board_pid),
        "rig_daq_kib": rss_kib(daq_pid),
        "rigd_kib": rss_kib(rig.proc(rigd).pid()),
    });
    eprintln!(
        "soak: {minutes} min at 10 kHz, rigd restarted every {every} s; start RSS {rss_start}"
    );

    let mut kills = Vec::new();
    let mut rigd_rss = Vec::new();
    let mut rigd_lost = 0u64;
    let mut n = 1;
    while t0.elapsed().as_secs_f64() + every < total_s {
        let due = Duration::from_secs_f64(every * n as f64);
        if let Some(d) = due.checked_sub(t0.elapsed()) {
            std::thread::sleep(d);
        }
        let status = rig.rigctl(&["status", "--json"]);
        if let Ok(v) = serde_json::from_slice::<Value>(&status.stdout) {
            rigd_lost += v["lost_samples"].as_u64().unwrap_or(0);
        }
        rigd_rss.push(rss_kib(rig.proc(rigd).pid()));
        let sig = if n % 2 == 1 {
            libc::SIGKILL
        } else {
            libc::SIGTERM
        };
        let at = rig_runtime::mono_ns();
        rig.proc(rigd).signal(sig);
        rig.wait(rigd, Duration::from_secs(10));
        kills.push((
            at,
            if sig == libc::SIGKILL {
                "SIGKILL"
            } else {
                "SIGTERM"
            },
        ));
        rigd = rig.rigd(&rigd_args);
        eprintln!(
            "soak: {:.0} s: rigd restarted after {}",
            t0.elapsed().as_secs_f64(),
            kills.last().unwrap().1
        );
        n += 1;
    }
    let rss_end = json!({
        "board_kib": rss_kib(board_pid),
        "rig_daq_kib": rss_kib(daq_pid),
        "rigd_kib_before_each_restart": rigd_rss,
    });
    let st = rig.wait(board, Duration::from_secs_f64(total_s + 60.0));
    let end_ns = rig_runtime::mono_ns();
    assert!(st.success(), "the board failed: {}", rig.logs());
    let b = json_after_ports(&rig.proc(board).stdout_text());
    rig.proc(daq).signal(libc::SIGINT);
    rig.wait(daq, Duration::from_secs(10));
    let d: Value = serde_json::from_str(&rig.proc(daq).stdout_text()).unwrap_or(Value::Null);

    let _ = witness.catch_up(end_ns, Duration::from_secs(1));
    let frozen_ms = |a: u64, b: u64| rig_tests::Pause::between(a, b).frozen_ms;
    let freezes = witness.summary(start_ns, end_ns);
    let kills_ns: Vec<u64> = kills.iter().map(|k| k.0).collect();
    let per_rigd: Vec<Value> = periods(start_ns, &kills_ns, end_ns)
        .iter()
        .map(|&(a, b)| {
            json!({"from_s": (a - start_ns) as f64 * 1e-9, "to_s": (b - start_ns) as f64 * 1e-9,
                   "freezes": freezes_json(&witness.summary(a, b))})
        })
        .collect();
    // Every time to the safe state: from each rigd kill to the coils off at the board, and
    // how much of it the machine stood still.
    let safe: Vec<Value> = kills
        .iter()
        .map(|&(at, how)| {
            let after = rig_tests::time_to_safe_ms(&b, at);
            let frozen = after.map(|ms| frozen_ms(at, at + (ms * 1e6) as u64));
            json!({"signal": how, "coils_were_on": rig_tests::coil_on_at(&b, at),
                   "safe_after_ms": after, "frozen_ms": frozen})
        })
        .collect();
    // The taps that were not damped, with the time from the nearest rigd kill before them.
    let weak: Vec<Value> = b["pulses"]
        .as_array()
        .map(|a| {
            a.iter()
                .filter(|p| p["zeta_eq"].as_f64().is_none_or(|z| z <= 0.11))
                .map(|p| {
                    let on = p["onset_mono_ns"].as_u64().unwrap_or(0);
                    let since = kills
                        .iter()
                        .rev()
                        .find(|k| k.0 <= on)
                        .map(|k| (on - k.0) as f64 / 1e9);
                    // The tap's decay lasts until the next tap (--repeat 2 s).
                    let frozen = frozen_ms(on, on + 2_000_000_000);
                    json!({"onset_s": p["onset_s"], "zeta_eq": p["zeta_eq"], "s_after_a_rigd_kill": since,
                           "frozen_ms_in_its_decay": frozen})
                })
                .collect()
        })
        .unwrap_or_default();
    let zetas: Vec<f64> = b["pulses"]
        .as_array()
        .map(|a| a.iter().filter_map(|p| p["zeta_eq"].as_f64()).collect())
        .unwrap_or_default();
    let mut sorted = zetas.clone();
    sorted.sort_by(f64::total_cmp);
    let controlled = zetas.iter().filter(|z| **z > 0.11).count();
    let written = d["commands_written"].as_u64().unwrap_or(0);
    let received = b["commands_received"].as_u64().unwrap_or(0);
    let out = json!({
        "minutes": minutes,
        "rigd_restarts": kills.len(),
        "samples_produced": b["samples_produced"],
        "board_bytes_corrupted": b["serial"]["corrupted_bytes"],
        "rig_daq": {
            "frames_ok": d["frames_ok"], "crc_errors": d["crc_errors"],
            "framing_errors": d["framing_errors"],
            "samples_lost_on_the_link": d["seq_gaps"],
            "commands_written": written, "controller_losses": d["controller_losses"],
        },
        "rigd_lost_samples_reported": rigd_lost,
        "board_commands_received": received,
        "lost_commands": written.saturating_sub(received),
        "board_host_crc_errors": b["serial"]["host_crc_errors"],
        "board_watchdog_trips": b["serial"]["watchdog_trips"],
        "rss_start": rss_start,
        "rss_end": rss_end,
        "safe_state": safe,
        "taps": zetas.len(),
        "taps_controlled": controlled,
        "taps_not_damped": weak,
        "zeta_median": sorted.get(sorted.len() / 2),
        "zeta_min": sorted.first(),
        "freeze_witness": witness.how(),
        "freezes": freezes_json(&freezes),
        "freezes_per_rigd_run": per_rigd,
    });
    if as_json {
        println!("{}", serde_json::to_string_pretty(&out).unwrap());
    } else {
        println!("{}", serde_json::to_string_pretty(&out).unwrap());
        println!(
            "soak: {} taps, {} damped (ζ > 0.11), median ζ {:.3}; lost commands {}; link losses {}; \
             the machine: {}",
            zetas.len(),
            controlled,
            sorted.get(sorted.len() / 2).copied().unwrap_or(0.0),
            written.saturating_sub(received),
            d["seq_gaps"],
            freezes.describe()
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_rigd_runs_are_cut_at_the_kills() {
        assert_eq!(periods(10, &[], 50), vec![(10, 50)]);
        assert_eq!(
            periods(10, &[20, 35], 50),
            vec![(10, 20), (20, 35), (35, 50)]
        );
        // A kill outside the soak's span cuts nothing.
        assert_eq!(periods(10, &[5, 20, 60], 50), vec![(10, 20), (20, 50)]);
    }
}
