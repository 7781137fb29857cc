//! The hardware path through a real tty: plant-sim as the DAQ board on a pseudo-terminal →
//! rig-daq → rigd → rig-daq → the board. Real time (the board paces itself), so the tests
//! of this file run one at a time.

use std::sync::Mutex;
use std::time::{Duration, Instant};

use rig_tests::{Pause, Rig, run_bin, text};

static SERIAL: Mutex<()> = Mutex::new(());

/// Starts the board, waits for its port (the first line of stdout), returns its index.
fn board(rig: &mut Rig, extra: &[&str]) -> usize {
    let link = rig.path("board.tty");
    let mut args = vec!["--serial", "--link", link.to_str().unwrap(), "--json"];
    args.extend_from_slice(extra);
    let i = rig.plant(&args);
    let start = Instant::now();
    while !rig.proc(i).stdout_text().starts_with("/dev/pts/") || !link.exists() {
        assert!(
            start.elapsed() < Duration::from_secs(10),
            "no pty: {}",
            rig.logs()
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    i
}

fn daq(rig: &mut Rig) -> usize {
    daq_with(rig, &[])
}

fn daq_with(rig: &mut Rig, extra: &[&str]) -> usize {
    let name = rig.name.clone();
    let link = rig.path("board.tty");
    let mut args = vec![
        "--rig",
        name.as_str(),
        "--port",
        link.to_str().unwrap(),
        "--json",
    ];
    args.extend_from_slice(extra);
    rig.spawn("rig-daq", "rig-daq", &args, &[])
}

/// The board's JSON summary (after the port lines).
fn board_json(rig: &mut Rig, i: usize) -> serde_json::Value {
    let st = rig.wait(i, Duration::from_secs(60));
    assert!(st.success(), "board failed: {}", rig.logs());
    rig_tests::json_after_ports(&rig.proc(i).stdout_text())
}

/// Runs a real-time closed-loop check up to three times. The serial path paces itself in
/// real time, so a machine that cannot keep up (another job eating the two cores) delays
/// commands by milliseconds, which is the App. D instability the controller is built to
/// catch, not a wrong result. A run counts as inconclusive, and is repeated, only when its
/// own latency figures show the machine was not keeping real time (p99.9 over 2 ms).
fn with_retries(name: &str, mut attempt: impl FnMut(&str) -> (bool, f64, String)) {
    let mut log = String::new();
    for i in 0..3 {
        let (ok, p99_9_us, report) = attempt(&format!("{name}{i}"));
        if ok {
            return;
        }
        log.push_str(&format!("attempt {i}: {report}\n"));
        assert!(
            p99_9_us > 2000.0,
            "failed with a machine that kept real time:\n{log}"
        );
        eprintln!("inconclusive (latency p99.9 {p99_9_us:.0} µs), repeating: {report}");
    }
    panic!("three inconclusive runs:\n{log}");
}

/// One residual-law run over the tty: an impulse at 0.8 s on a 2.5 s board run, with the
/// extra board and rig-daq flags of the test. Returns the rig (still up), the board's summary
/// and rig-daq's.
fn impulse_loop(
    name: &str,
    board_extra: &[&str],
    daq_extra: &[&str],
) -> (Rig, serde_json::Value, serde_json::Value) {
    let mut rig = Rig::new(name);
    rig.rigd(&["--arm", "--mode", "residual"]);
    let mut args = vec!["--pulse", "impulse", "--onset", "0.8", "--duration", "2.5"];
    args.extend_from_slice(board_extra);
    let b = board(&mut rig, &args);
    let d = daq_with(&mut rig, daq_extra);
    let j = board_json(&mut rig, b);
    let dq = stop_daq(&mut rig, d);
    (rig, j, dq)
}

fn stop_daq(rig: &mut Rig, i: usize) -> serde_json::Value {
    rig.proc(i).signal(libc::SIGINT);
    assert!(
        rig.wait(i, Duration::from_secs(10)).success(),
        "{}",
        rig.logs()
    );
    rig.proc(i).json()
}

#[test]
fn the_closed_loop_over_serial_reaches_the_damping_band() {
    let _s = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    with_retries("serial_loop", |name| {
        let (_rig, j, dq) = impulse_loop(name, &[], &[]);
        let zeta = j["residual"]["zeta_eq"].as_f64().unwrap();
        let l = &j["latency_us"];
        let report = format!(
            "ζ_t {zeta:.4}; loop latency p50 {} p99 {} p99.9 {} max {} µs; rig-daq {dq}",
            l["p50"], l["p99"], l["p99_9"], l["max"]
        );
        eprintln!("serial: {report}");
        assert_eq!(dq["crc_errors"], 0);
        assert!(dq["samples"].as_u64().unwrap() > 15_000);
        (
            (0.13..=0.16).contains(&zeta),
            l["p99_9"].as_f64().unwrap_or(0.0),
            report,
        )
    });
}

#[test]
fn the_ascii_format_closes_the_loop_too() {
    let _s = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    with_retries("serial_ascii", |name| {
        let (_rig, j, dq) =
            impulse_loop(name, &["--serial-format", "ascii"], &["--format", "ascii"]);
        let zeta = j["residual"]["zeta_eq"].as_f64().unwrap();
        let report = format!("ζ_t {zeta:.4}; latency {}; rig-daq {dq}", j["latency_us"]);
        eprintln!("ascii: {report}");
        assert_eq!(dq["format"], "ascii");
        (
            (0.13..=0.16).contains(&zeta),
            j["latency_us"]["p99_9"].as_f64().unwrap_or(0.0),
            report,
        )
    });
}

/// A sine dwell over the tty (docs/forcing.md), below the switching crossover (13 Hz: the
/// law held off, rigd is the stiff rig) and at f_on (17.75 Hz: the law cuts the response
/// to 0.29 of the stiff rig's in lock-step): no fault, and the benefit kept. In real time
/// over the pty the loop's latency has a tail (p99 20-80 ms here, as in the impulse test
/// above), during which the coils hold their state, so 0.51-0.61 was measured: the bound
/// at f_on is 0.7.
#[test]
fn a_sine_dwell_over_serial_is_held_stiff_below_the_crossover_and_damped_at_f_on() {
    let _s = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    for (f, limit) in [("13", 1.1), ("17.75", 0.7)] {
        let dwell = [
            "--pulse",
            "sine",
            "--freq",
            f,
            "--amplitude",
            "0.6",
            "--duration",
            "3",
        ];
        let on =
            rig_tests::passive_on_maximax_um(&format!("serial_sine_on{}", &f[..2]), &dwell) * 1e-6;
        with_retries(&format!("serial_sine{}", &f[..2]), |name| {
            let mut rig = Rig::new(name);
            rig.rigd(&["--arm", "--mode", "residual"]);
            let b = board(&mut rig, &dwell);
            let d = daq(&mut rig);
            let j = board_json(&mut rig, b);
            let _ = stop_daq(&mut rig, d);
            let status: serde_json::Value =
                serde_json::from_slice(&rig.rigctl(&["status", "--json"]).stdout).unwrap();
            let ratio = j["maximax"]["rel_disp_m"].as_f64().unwrap() / on;
            let report = format!(
                "{f} Hz: rigd/passive on {ratio:.3} (limit {limit}), {} switches, fault {}, latency {}",
                j["switch_count"], status["fault"], j["latency_us"]
            );
            eprintln!("serial sine: {report}");
            (
                ratio <= limit && status["fault"] == "none",
                j["latency_us"]["p99_9"].as_f64().unwrap_or(0.0),
                report,
            )
        });
    }
}

#[test]
fn one_percent_corrupted_bytes_are_counted_and_the_loop_keeps_working() {
    let _s = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    with_retries("serial_corrupt", |name| {
        let (rig, j, dq) = impulse_loop(name, &["--serial-corrupt", "0.01"], &[]);
        let zeta = j["residual"]["zeta_eq"].as_f64().unwrap();
        let errors = dq["crc_errors"].as_u64().unwrap() + dq["framing_errors"].as_u64().unwrap();
        let report = format!(
            "ζ_t {zeta:.4}; {} bytes corrupted, rig-daq {dq}",
            j["serial"]["corrupted_bytes"]
        );
        eprintln!("1 % corrupt bytes: {report}");
        assert!(j["serial"]["corrupted_bytes"].as_u64().unwrap() > 1000);
        assert!(errors > 500, "errors counted: {dq}");
        assert!(dq["seq_gaps"].as_u64().unwrap() > 0);
        let ev = text(&rig.rigctl(&["events"])).0;
        assert!(ev.contains("samples lost"), "{ev}");
        // Still controlling: most samples answered, and the vibration still damped by the law.
        let answered = j["commands_received"].as_u64().unwrap() as f64
            > 0.6 * j["samples_sent"].as_u64().unwrap() as f64;
        (
            answered && zeta > 0.10,
            j["latency_us"]["p99_9"].as_f64().unwrap_or(0.0),
            report,
        )
    });
}

#[test]
fn the_port_closing_and_reopening_is_survived() {
    let _s = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let mut rig = Rig::new("serial_reopen");
    rig.rigd(&["--arm", "--mode", "combined"]);
    let b = board(
        &mut rig,
        &[
            "--pulse",
            "none",
            "--duration",
            "3",
            "--serial-reopen",
            "1.0+0.5",
        ],
    );
    let d = daq(&mut rig);
    let j = board_json(&mut rig, b);
    let dq = stop_daq(&mut rig, d);
    let back = j["serial"]["reopen_to_first_command_ms"][0]
        .as_f64()
        .expect("commands after the reopen");
    eprintln!("reopen: first command {back:.1} ms after the port came back; rig-daq {dq}");
    assert!(back < 1000.0, "{back} ms");
    assert_eq!(dq["connects"], 2);
    assert!(
        rig.proc(d).stderr_text().contains("board lost")
            && rig.proc(d).stderr_text().contains("board back")
    );
    // The loop resumed: commands kept coming until the end.
    assert!(j["commands_received"].as_u64().unwrap() > 15_000, "{j:#}");
}

#[test]
fn killing_rig_daq_puts_the_coils_in_the_safe_state_within_the_watchdog_time() {
    let _s = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let mut rig = Rig::new("serial_kill");
    rig.rigd(&["--mode", "passive-on"]);
    let b = board(
        &mut rig,
        &[
            "--pulse",
            "none",
            "--duration",
            "3",
            "--watchdog-ms",
            "100",
            "--safe-coil",
            "off",
        ],
    );
    let d = daq(&mut rig);
    std::thread::sleep(Duration::from_millis(1200));
    rig.proc(d).signal(libc::SIGKILL);
    let j = board_json(&mut rig, b);
    let trips = j["serial"]["watchdog_after_last_command_ms"]
        .as_array()
        .unwrap();
    let after = trips
        .last()
        .and_then(|v| v.as_f64())
        .expect("a watchdog trip after the kill");
    let at = j["serial"]["watchdog_trip_mono_ns"]
        .as_array()
        .and_then(|v| v.last())
        .and_then(|v| v.as_u64())
        .unwrap();
    // The board's own time, less what the machine stood still meanwhile (the simulated
    // board shares the VM's CPUs; a real one does not).
    let took = Pause::between(at - (after * 1e6) as u64, at);
    eprintln!("watchdog: safe state {took} after the last command (watchdog 100 ms)");
    assert!(
        after >= 100.0 && took.share_ms() < 160.0,
        "safe state {took} after the last command"
    );
    assert_eq!(j["final_coil"], "off");
}

#[test]
fn a_missing_or_forbidden_port_is_a_clear_error() {
    let out = run_bin(
        "rig-daq",
        &["--rig", "nodev", "--port", "/dev/does-not-exist"],
    );
    let (_, err) = text(&out);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        err.contains("cannot open serial port /dev/does-not-exist")
            && err.contains("no such device"),
        "{err}"
    );
    let out = run_bin("rig-daq", &["--rig", "nodev", "--port", "/dev/null"]);
    let (_, err) = text(&out);
    assert!(
        !out.status.success() && err.contains("cannot open serial port /dev/null"),
        "{err}"
    );
}
