//! rigd as a systemd service: the test is the service manager (its own datagram socket as
//! NOTIFY_SOCKET, a 200 ms WATCHDOG_USEC) and checks READY=1 once the ports exist, WATCHDOG=1
//! only while the control loop turns (a stalled control thread must let the watchdog fire),
//! STATUS= with the stage, STOPPING=1 on SIGTERM; and the units in deploy/systemd pass
//! `systemd-analyze verify`.

use std::os::unix::net::UnixDatagram;
use std::process::Command;
use std::time::{Duration, Instant};

use rig_tests::{Rig, bin};

#[test]
fn rigd_notifies_ready_watchdog_only_while_its_loop_turns_and_stopping() {
    let mut rig = Rig::new("notify");
    let sock_path = rig.path("notify.sock");
    let sock = UnixDatagram::bind(&sock_path).expect("bind the notify socket");
    sock.set_read_timeout(Some(Duration::from_millis(20)))
        .unwrap();
    let name = rig.name.clone();
    let path = sock_path.to_str().unwrap().to_owned();
    // The control thread stalls for 1.5 s at sample 5000 (0.5 s into the run).
    let d = rig.spawn(
        "rigd",
        "rigd",
        &["--rig", &name, "--wait", "event"],
        &[
            ("NOTIFY_SOCKET", &path),
            ("WATCHDOG_USEC", "200000"),
            ("RIGD_TEST_STALL_AT_SEQ", "5000:1500"),
        ],
    );
    rig.wait_for_rigd(d);
    let t0 = Instant::now();
    let mut got: Vec<(f64, String)> = Vec::new();
    let mut buf = [0u8; 4096];
    let mut collect = |got: &mut Vec<(f64, String)>| {
        if let Ok(n) = sock.recv(&mut buf) {
            got.push((
                t0.elapsed().as_secs_f64(),
                String::from_utf8_lossy(&buf[..n]).into_owned(),
            ));
        }
    };
    let p = rig.plant(&["--pulse", "impulse", "--duration", "4", "--json"]);
    while rig.proc(p).is_running() && t0.elapsed() < Duration::from_secs(60) {
        collect(&mut got);
    }
    rig.proc(d).signal(libc::SIGTERM);
    let end = Instant::now();
    while rig.proc(d).is_running() && end.elapsed() < Duration::from_secs(10) {
        collect(&mut got);
    }
    for _ in 0..5 {
        collect(&mut got);
    }
    assert!(
        rig.wait(d, Duration::from_secs(5)).success(),
        "{}",
        rig.logs()
    );
    eprintln!(
        "{} datagrams: {:?} ... {:?}",
        got.len(),
        got.first(),
        got.last()
    );

    let first = &got.first().expect("no datagram at all").1;
    assert!(
        first.contains("READY=1") && first.contains("STATUS=stage"),
        "{first:?}"
    );
    assert!(
        got.iter().any(|(_, m)| m.contains("STATUS=stage")
            && m.contains("samples/s")
            && !m.contains("READY")),
        "no status update: {got:?}"
    );
    let last = &got.last().unwrap().1;
    assert!(last.contains("STOPPING=1"), "{last:?}");
    // Pings every 100 ms (half the watchdog) while the loop turns; none for the stall.
    let pings: Vec<f64> = got
        .iter()
        .filter(|(_, m)| m.contains("WATCHDOG=1"))
        .map(|(t, _)| *t)
        .collect();
    let gaps: Vec<f64> = pings.windows(2).map(|w| w[1] - w[0]).collect();
    let long: Vec<f64> = gaps.iter().copied().filter(|g| *g > 0.6).collect();
    eprintln!("{} pings, gaps over 0.6 s: {long:?}", pings.len());
    assert!(pings.len() > 20, "{pings:?}");
    assert_eq!(long.len(), 1, "one silence, the stall: {gaps:?}");
    assert!(
        (1.2..2.2).contains(&long[0]),
        "the stall of 1.5 s silenced the pings for {} s",
        long[0]
    );
}

#[test]
fn the_units_pass_systemd_analyze_verify() {
    if Command::new("systemd-analyze")
        .arg("--version")
        .output()
        .is_err()
    {
        eprintln!("systemd-analyze is not on this machine: nothing to verify");
        return;
    }
    let rig = Rig::new("units");
    let units = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/systemd");
    let bin_dir = bin("rigd").parent().unwrap().to_str().unwrap().to_owned();
    let mut paths = Vec::new();
    for unit in [
        "rigd@",
        "rig-daq@",
        "rig-foxglove@",
        "rig-bridge@",
        "rig-zenoh-router",
    ] {
        let text = std::fs::read_to_string(format!("{units}/{unit}.service")).unwrap();
        // The units name the installed binaries; here they are the ones just built.
        let text = text.replace("/usr/local/bin", &bin_dir);
        let instance = if unit.ends_with('@') { "bench" } else { "" };
        paths.push(rig.write(&format!("{unit}{instance}.service"), &text));
    }
    let out = Command::new("systemd-analyze")
        .arg("verify")
        .args(&paths)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    eprintln!("systemd-analyze verify: {stderr}");
    assert!(out.status.success(), "{stderr}");
    assert!(
        !stderr.contains("Unknown key")
            && !stderr.contains("Invalid")
            && !stderr.contains("not found"),
        "{stderr}"
    );
}
