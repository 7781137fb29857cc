//! A lab of rigs on Zenoh, on loopback with multicast scouting off: a router (`rig-bridge
//! --router`), rigs of rigd + plant-sim + rig-bridge, and rigctl's fleet view, recorder and
//! commands through the router. The tests of this file run one at a time: their plants pace
//! in real time and each holds the machine's two cores.

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use rig_tests::{Rig, run_with_timeout};
use serde_json::Value;

static SERIAL: Mutex<()> = Mutex::new(());

/// Starts the rig's rig-bridge to `endpoint` with `extra` arguments; returns its index once
/// it has found rigd.
fn bridge(rig: &mut Rig, endpoint: &str, extra: &[&str]) -> usize {
    let name = rig.name.clone();
    let mut args = vec!["--rig", &name, "--zenoh", endpoint, "--json"];
    args.extend_from_slice(extra);
    let i = rig.spawn("bridge", "rig-bridge", &args, &[]);
    rig.wait_for_log(i, "rigd found", Duration::from_secs(20));
    i
}

/// `rigctl --zenoh endpoint [--zenoh-config config] ARGS`, to completion (at most 60 s).
fn rigctl(endpoint: &str, config: Option<&Path>, args: &[&str]) -> std::process::Output {
    let mut cmd = std::process::Command::new(rig_tests::bin("rigctl"));
    cmd.args(["--zenoh", endpoint]);
    if let Some(c) = config {
        cmd.arg("--zenoh-config").arg(c);
    }
    cmd.args(args);
    run_with_timeout(cmd, Duration::from_secs(60))
}

/// `rigctl fleet --json`, once.
fn fleet(endpoint: &str, config: Option<&Path>) -> Value {
    let out = rigctl(endpoint, config, &["fleet", "--json"]);
    assert!(out.status.success(), "{}", rig_tests::text(&out).1);
    serde_json::from_slice(&out.stdout).expect("fleet --json is JSON")
}

/// Waits until the fleet lists every rig of `names` with a fresh status and, if `flowing`,
/// samples coming in (rigd's rate is measured over its first second); returns it.
fn fleet_with(
    endpoint: &str,
    config: Option<&Path>,
    names: &[&str],
    flowing: bool,
    within: Duration,
) -> Value {
    let t = Instant::now();
    loop {
        let f = fleet(endpoint, config);
        let fresh = |n: &&str| {
            f["rigs"].as_array().unwrap().iter().any(|r| {
                r["rig"] == *n
                    && r["status"]["age_s"].as_f64().is_some_and(|a| a < 1.0)
                    && (!flowing
                        || r["status"]["sample_rate_hz"]
                            .as_f64()
                            .is_some_and(|h| h > 1000.0))
            })
        };
        if names.iter().all(fresh) {
            return f;
        }
        assert!(
            t.elapsed() < within,
            "the fleet never listed {names:?}: {f:#}"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// Starts `rigctl record --zenoh --rigs PATTERN` into the directory `out` for `seconds`.
fn record(lab: &mut Rig, endpoint: &str, pattern: &str, out: &Path, seconds: f64) -> usize {
    let secs = seconds.to_string();
    let args = [
        "--zenoh",
        endpoint,
        "record",
        "--rigs",
        pattern,
        "--out",
        out.to_str().unwrap(),
        "--duration",
        &secs,
        "--json",
    ];
    let i = lab.spawn("record", "rigctl", &args, &[]);
    let t = Instant::now();
    while lab.proc(i).stderr_text().matches("recording rig").count() < 2 {
        assert!(
            t.elapsed() < Duration::from_secs(20) && lab.proc(i).is_running(),
            "the recorder did not start: {}",
            lab.logs()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    i
}

/// The summaries of a finished `record --rigs --json`, by rig.
fn summaries(lab: &mut Rig, i: usize) -> Vec<Value> {
    assert!(
        lab.wait(i, Duration::from_secs(60)).success(),
        "the recording failed: {}",
        lab.logs()
    );
    lab.proc(i)
        .json()
        .as_array()
        .expect("one summary per rig")
        .clone()
}

fn of<'a>(summaries: &'a [Value], rig: &str) -> &'a Value {
    summaries
        .iter()
        .find(|s| s["rig"] == rig)
        .unwrap_or_else(|| panic!("no recording of {rig}: {summaries:#?}"))
}

/// When the bridge took the latest of a recording's telemetry from iceoryx2 (its MCAP
/// publish time: CLOCK_MONOTONIC, ns).
fn last_telemetry_ns(file: &Path) -> u64 {
    let bytes = std::fs::read(file).unwrap();
    mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(Result::unwrap)
        .filter(|m| m.channel.topic.ends_with("/telemetry"))
        .map(|m| m.publish_time)
        .max()
        .unwrap_or(0)
}

#[test]
fn a_lab_of_two_rigs_is_listed_recorded_without_a_gap_and_rides_out_router_and_rigd_restarts() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let endpoint = format!("tcp/127.0.0.1:{}", rig_tests::free_port());
    let mut lab = Rig::new("zenohlab");
    let mut router_i = lab.zenoh_router(&endpoint, None);
    let mut rigs = [Rig::new("zenoha"), Rig::new("zenohb")];
    for rig in &mut rigs {
        rig.rigd(&[]);
        rig.plant(&["--pulse", "impulse", "--repeat", "1", "--duration", "120"]);
        bridge(rig, &endpoint, &[]);
    }
    let names: Vec<String> = rigs.iter().map(|r| r.name.clone()).collect();
    let names: Vec<&str> = names.iter().map(String::as_str).collect();

    // The fleet: both rigs, each with its stage and a fresh status.
    let f = fleet_with(&endpoint, None, &names, true, Duration::from_secs(20));
    assert_eq!(f["count"], 2, "{f:#}");
    for r in f["rigs"].as_array().unwrap() {
        let stage = r["status"]["stage"].as_str().unwrap_or_default();
        assert!(
            ["idle", "armed", "shock", "residual"].contains(&stage),
            "{r:#}"
        );
        assert_eq!(r["status"]["samples_flowing"], true, "{r:#}");
        assert_eq!(r["bridge"]["control"], false, "read-only by default: {r:#}");
        assert!(
            r["status"]["sample_rate_hz"].as_f64().unwrap() > 1000.0,
            "{r:#}"
        );
    }

    // The monitor over the network: its plain lines come.
    let out = rigctl(
        &endpoint,
        None,
        &["monitor", "--rig", names[0], "--plain", "--duration", "2.5"],
    );
    let (stdout, stderr) = rig_tests::text(&out);
    assert!(
        out.status.success() && stdout.lines().filter(|l| l.contains("stage=")).count() >= 1,
        "remote monitor: {stdout}\n{stderr}"
    );

    // Ten seconds of both rigs into one archive: nothing lost against the bridges' numbers.
    let pattern = format!("e{}_zenoh*", std::process::id());
    let clean = lab.path("clean");
    let rec = record(&mut lab, &endpoint, &pattern, &clean, 10.0);
    let s = summaries(&mut lab, rec);
    assert_eq!(s.len(), 2, "{s:#?}");
    for name in &names {
        let r = of(&s, name);
        let net = &r["network"];
        eprintln!(
            "{name}: {} messages, network {}",
            r["messages_written"], net["latency_us"]
        );
        assert_eq!(net["lost"], 0, "{name}: {net:#}");
        assert_eq!(
            net["outages"].as_array().unwrap().len(),
            0,
            "{name}: {net:#}"
        );
        for stream in ["accel", "coil", "telemetry", "truth", "status"] {
            let n = &net["streams"][stream];
            assert!(n["received"].as_u64().unwrap() > 0, "{name} {stream}: {n}");
            assert_eq!(n["late"], 0, "{name} {stream}: {n}");
        }
        // At 10 kHz on a loaded machine the plant's pacing may slip; a tenth of it is plenty
        // to tell a flowing stream from a trickle.
        let tele = r["streams"]["telemetry"]["messages"].as_u64().unwrap();
        assert!(tele > 10_000, "{name}: {tele} telemetry messages in 10 s");
        assert_eq!(r["recorder_gaps"], 0, "{name}: {r:#}");
        let file = PathBuf::from(r["file"].as_str().unwrap());
        let decoded = rig_tests::ros2::check_recording(&file)
            .unwrap_or_else(|e| panic!("{name}: not a ROS 2 recording: {e}"));
        assert_eq!(
            decoded.get(&format!("/{name}/telemetry")).copied(),
            Some(tele),
            "{name}"
        );
    }

    // The router killed and started again mid-recording, then rig A's rigd restarted.
    let rough = lab.path("rough");
    let rec = record(&mut lab, &endpoint, &pattern, &rough, 20.0);
    std::thread::sleep(Duration::from_secs(4));
    lab.proc(router_i).signal(libc::SIGKILL);
    let _ = lab.wait(router_i, Duration::from_secs(5));
    std::thread::sleep(Duration::from_secs(2));
    router_i = lab.zenoh_router(&endpoint, None);
    let f = fleet_with(&endpoint, None, &names, true, Duration::from_secs(15));
    assert_eq!(f["count"], 2, "the fleet after the router came back: {f:#}");
    std::thread::sleep(Duration::from_secs(2));
    let rigd_a = 0;
    rigs[0].proc(rigd_a).signal(libc::SIGINT);
    assert!(rigs[0].wait(rigd_a, Duration::from_secs(10)).success());
    std::thread::sleep(Duration::from_millis(1500));
    rigs[0].rigd(&[]);
    let s = summaries(&mut lab, rec);
    for (k, name) in names.iter().enumerate() {
        let r = of(&s, name);
        let net = &r["network"];
        let outages = net["outages"].as_array().unwrap();
        assert!(
            outages.iter().any(|o| o["ms"].as_f64().unwrap() > 1500.0),
            "{name}: the router's absence is an outage of the recording: {net:#}"
        );
        assert!(
            !r["silences"].as_array().unwrap().is_empty(),
            "{name}: the silence is recorded: {r:#}"
        );
        let missed: u64 = net["streams"]
            .as_object()
            .unwrap()
            .values()
            .map(|v| v["outage_missed"].as_u64().unwrap())
            .sum();
        assert!(
            missed > 0,
            "{name}: what was published meanwhile is counted: {net:#}"
        );
        assert_eq!(
            net["lost"], 0,
            "{name}: no loss outside the outage: {net:#}"
        );
        let events = net["bridge_events"].to_string();
        assert!(events.contains("router-reconnected"), "{name}: {events}");
        // The recording carried on after the router came back, and after rigd's restart.
        let last = last_telemetry_ns(Path::new(r["file"].as_str().unwrap()));
        let back = outages.last().unwrap()["to_mono_ns"].as_u64().unwrap();
        assert!(
            last > back + 5_000_000_000,
            "{name}: telemetry until {last} ns, the router back at {back} ns"
        );
        if k == 0 {
            assert!(
                events.contains("rigd-restarted") || events.contains("rigd-back"),
                "{name}: the bridge followed rigd's restart: {events}"
            );
        }
    }
    // And the fleet shows rig A's new rigd.
    let t = Instant::now();
    loop {
        let f = fleet_with(&endpoint, None, &names, true, Duration::from_secs(10));
        let a = f["rigs"]
            .as_array()
            .unwrap()
            .iter()
            .find(|r| r["rig"] == names[0])
            .unwrap()
            .clone();
        if a["status"]["uptime_s"].as_f64().unwrap() < 15.0 {
            break;
        }
        assert!(
            t.elapsed() < Duration::from_secs(10),
            "rig A's old rigd still: {a:#}"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    // The bridges carried everything they took from iceoryx2 through it all.
    for rig in &mut rigs {
        let b = rig.procs_len() - 1;
        let b = (0..=b)
            .find(|&i| rig.proc(i).name == "bridge")
            .expect("the bridge");
        rig.proc(b).signal(libc::SIGINT);
        assert!(
            rig.wait(b, Duration::from_secs(10)).success(),
            "{}",
            rig.logs()
        );
        let summary = rig.proc(b).json();
        for stream in ["accel", "telemetry", "coil", "truth"] {
            let st = &summary["streams"][stream];
            assert_eq!(st["received"], st["published"], "{stream}: {summary:#}");
        }
    }
    lab.proc(router_i).signal(libc::SIGINT);
}

/// The deploy/ example configuration `file`, with the router's user dictionary where this
/// checkout has it.
fn deploy_config(lab: &Rig, file: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/zenoh");
    let text = std::fs::read_to_string(dir.join(file)).unwrap();
    let users = dir.join("users.txt").canonicalize().unwrap();
    lab.write(
        file,
        &text.replace("/etc/rig/zenoh/users.txt", users.to_str().unwrap()),
    )
}

#[test]
fn commands_through_zenoh_pass_only_whom_the_router_admits_and_are_logged_with_the_caller() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let endpoint = format!("tcp/127.0.0.1:{}", rig_tests::free_port());
    let mut lab = Rig::new("zenohacl");
    let router_cfg = deploy_config(&lab, "router.json5");
    let [bridge_cfg, desk, alice] =
        ["bridge.json5", "desk.json5", "alice.json5"].map(|f| deploy_config(&lab, f));
    let router_i = lab.zenoh_router(&endpoint, Some(&router_cfg));
    let mut ctl = Rig::new("zenohctl");
    ctl.rigd(&[]);
    let ctl_bridge = bridge(
        &mut ctl,
        &endpoint,
        &[
            "--zenoh-config",
            bridge_cfg.to_str().unwrap(),
            "--allow-control",
        ],
    );
    let mut ro = Rig::new("zenohro");
    ro.rigd(&[]);
    bridge(
        &mut ro,
        &endpoint,
        &["--zenoh-config", bridge_cfg.to_str().unwrap()],
    );
    let (rig, ro_name) = (ctl.name.clone(), ro.name.clone());
    let ro_armed = ro.status_json()["armed"].clone();
    assert!(ctl.rigctl(&["arm"]).status.success());
    let armed = |ctl: &Rig| ctl.status_json()["armed"].as_bool().unwrap();
    assert!(armed(&ctl));
    let f = fleet_with(
        &endpoint,
        Some(&desk),
        &[&rig, &ro_name],
        false,
        Duration::from_secs(20),
    );
    assert_eq!(f["count"], 2, "a desk sees the lab: {f:#}");

    // No credentials: the router refuses the session, and says so.
    let out = rigctl(&endpoint, None, &["--rig", &rig, "disarm"]);
    let (_, err) = rig_tests::text(&out);
    assert!(
        !out.status.success() && err.contains("credentials"),
        "{err}"
    );
    // A desk's: authenticated, but its access control admits no command from it.
    let out = rigctl(&endpoint, Some(&desk), &["--rig", &rig, "disarm"]);
    let (_, err) = rig_tests::text(&out);
    assert!(
        !out.status.success() && err.contains("access control refused"),
        "{err}"
    );
    assert!(armed(&ctl), "a refused command changes nothing");
    let log = lab.proc(router_i).stderr_text();
    assert!(
        log.contains("refused a session at the handshake"),
        "the router logs the session without credentials: {log}"
    );
    assert!(
        log.contains(&format!("refused a command for rig {rig} from user desk")),
        "the router logs the refused command with its caller: {log}"
    );
    assert!(
        !log.contains("access control refused user bridge"),
        "no refusal of what the rules admit: {log}"
    );

    // An operator's: disarm and set go through, and the bridge logs them with alice.
    let out = rigctl(&endpoint, Some(&alice), &["--rig", &rig, "disarm"]);
    let (stdout, err) = rig_tests::text(&out);
    assert!(out.status.success(), "{stdout}{err}");
    assert!(stdout.contains("disarmed"), "{stdout}");
    assert!(!armed(&ctl));
    let out = rigctl(
        &endpoint,
        Some(&alice),
        &["--rig", &rig, "set", "residual.hysteresis=0.1"],
    );
    assert!(out.status.success(), "{}", rig_tests::text(&out).1);
    let got = ctl.rigctl(&["get", "residual.hysteresis"]);
    assert!(
        rig_tests::text(&got)
            .0
            .contains("residual.hysteresis = 0.1"),
        "{:?}",
        rig_tests::text(&got)
    );
    // rigd's refusal comes back through the network as an error, and is logged too.
    let out = rigctl(
        &endpoint,
        Some(&alice),
        &["--rig", &rig, "set", "no.such.key=1"],
    );
    assert!(!out.status.success());
    let blog = ctl.proc(ctl_bridge).stderr_text();
    for what in ["\"disarm\"", "residual.hysteresis=0.1", "no.such.key=1"] {
        assert!(
            blog.lines()
                .any(|l| l.contains(what) && l.contains("from alice")),
            "the bridge logs {what} with its caller: {blog}"
        );
    }
    assert!(
        blog.lines()
            .any(|l| l.contains("no.such.key=1") && !l.contains("accepted")),
        "{blog}"
    );

    // A bridge without --allow-control declares no command queryable: nothing answers, for
    // an operator either, and rigctl says why.
    let out = rigctl(&endpoint, Some(&alice), &["--rig", &ro_name, "disarm"]);
    let (_, err) = rig_tests::text(&out);
    assert!(!out.status.success() && err.contains("read-only"), "{err}");
    assert_eq!(
        ro.status_json()["armed"],
        ro_armed,
        "the read-only rig is as it was"
    );
    let f = fleet(&endpoint, Some(&desk));
    let ro_entry = f["rigs"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["rig"] == ro_name.as_str())
        .unwrap()
        .clone();
    assert_eq!(ro_entry["bridge"]["control"], false, "{ro_entry:#}");
}
