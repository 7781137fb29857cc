//! rigctl against a running rigd and plant-sim: every command's effect and error messages,
//! the plain monitor, events.

use std::time::{Duration, Instant};

use rig_tests::{Rig, run_bin, text};

fn ok(rig: &Rig, args: &[&str]) -> String {
    let out = rig.rigctl(args);
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "rigctl {args:?} failed: {stderr}");
    stdout
}

fn refused(rig: &Rig, args: &[&str]) -> String {
    let out = rig.rigctl(args);
    let (_, stderr) = text(&out);
    assert!(
        !out.status.success(),
        "rigctl {args:?} should have been refused"
    );
    stderr
}

fn status(rig: &Rig) -> serde_json::Value {
    serde_json::from_str(&ok(rig, &["status", "--json"])).unwrap()
}

#[test]
fn commands_change_the_controller_and_explain_refusals() {
    let mut rig = Rig::new("commands");
    // Not running yet: a clear message, not a hang.
    let e = refused(&rig, &["status"]);
    assert!(e.contains("rigd is not running"), "{e}");
    let e = refused(&rig, &["arm"]);
    assert!(e.contains("rigd is not running"), "{e}");

    rig.rigd(&[]);
    let s = status(&rig);
    assert_eq!(s["stage"], "idle");
    assert_eq!(s["mode"], "combined");
    assert!(s["delay_limit_s"].as_f64().unwrap() > 0.005);
    assert!(ok(&rig, &["status"]).contains("stage idle"));

    assert!(ok(&rig, &["arm"]).contains("armed"));
    assert_eq!(status(&rig)["stage"], "armed");
    assert!(ok(&rig, &["mode", "passive-on"]).contains("mode passive-on"));
    let s = status(&rig);
    assert_eq!(
        (s["stage"].as_str(), s["coil"].as_str()),
        (Some("passive"), Some("on"))
    );
    let e = refused(&rig, &["arm"]);
    assert!(e.contains("not-allowed") && e.contains("passive"), "{e}");
    assert!(ok(&rig, &["mode", "passive-off"]).contains("passive-off"));
    assert_eq!(status(&rig)["coil"], "off");
    let e = refused(&rig, &["mode", "sideways"]);
    assert!(e.contains("use combined, shock, residual"), "{e}");
    ok(&rig, &["mode", "combined"]);
    assert_eq!(status(&rig)["stage"], "armed", "still armed from before");

    assert!(ok(&rig, &["set", "residual.hysteresis=0.03"]).contains("applied"));
    assert!(ok(&rig, &["get", "residual.hysteresis"]).contains("= 0.03"));
    assert!(ok(&rig, &["set", "residual.law=accel-vel"]).contains("applied"));
    assert!(ok(&rig, &["get", "residual.law"]).contains("= 1"));
    let e = refused(&rig, &["set", "residual.min_dwell_s=5"]);
    assert!(
        e.contains("residual.min_dwell_s = 5 is out of range: [0, 0.1] s"),
        "{e}"
    );
    let e = refused(&rig, &["set", "residual.colour=3"]);
    assert!(
        e.contains("unknown parameter") && e.contains("residual.colour"),
        "{e}"
    );
    let e = refused(&rig, &["set", "residual.hysteresis"]);
    assert!(e.contains("KEY=VALUE"), "{e}");
    let e = refused(&rig, &["set", "residual.hysteresis=lots"]);
    assert!(e.contains("must be a number"), "{e}");
    let e = refused(&rig, &["reset"]);
    assert!(e.contains("no fault is latched"), "{e}");

    assert!(ok(&rig, &["disarm"]).contains("disarmed"));
    assert_eq!(status(&rig)["stage"], "idle");

    // The history of what happened, for a client that connects late.
    let ev = ok(&rig, &["events"]);
    for needle in ["armed", "mode passive-on", "parameters changed", "disarmed"] {
        assert!(ev.contains(needle), "events lack {needle:?}:\n{ev}");
    }
}

#[test]
fn parameters_and_modes_are_refused_while_a_shock_is_handled() {
    let mut rig = Rig::new("busy");
    rig.rigd(&["--arm", "--mode", "residual"]);
    // Lock-step with a 3 s stall inside the residual stage: the controller stays in it.
    let p = rig.plant(&[
        "--lockstep",
        "--pulse",
        "impulse",
        "--duration",
        "1",
        "--fault",
        "stall@0.3+3",
        "--json",
    ]);
    let start = Instant::now();
    while status(&rig)["stage"] != "residual" {
        assert!(
            start.elapsed() < Duration::from_secs(10),
            "never reached the residual stage: {}",
            rig.logs()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let e = refused(&rig, &["set", "residual.hysteresis=0.05"]);
    assert!(
        e.contains("busy") && e.contains("shock is being handled"),
        "{e}"
    );
    let e = refused(&rig, &["mode", "passive-on"]);
    assert!(e.contains("busy"), "{e}");
    rig.wait(p, Duration::from_secs(30));
    // After it settled, the same change is accepted.
    let start = Instant::now();
    while status(&rig)["stage"] == "residual" {
        assert!(start.elapsed() < Duration::from_secs(10));
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(ok(&rig, &["set", "residual.hysteresis=0.05"]).contains("applied"));
}

#[test]
fn plain_monitor_prints_one_line_per_interval_and_the_shock_it_caught() {
    let mut rig = Rig::new("monitor");
    rig.rigd(&["--arm"]);
    let name = rig.name.clone();
    let m = rig.spawn(
        "monitor",
        "rigctl",
        &[
            "monitor",
            "--rig",
            &name,
            "--plain",
            "--interval",
            "0.5",
            "--duration",
            "3.5",
        ],
        &[],
    );
    // The shock only after the monitor is listening (its first line): the trigger sees it.
    let start = Instant::now();
    while rig.proc(m).stdout_text().is_empty() {
        assert!(start.elapsed() < Duration::from_secs(10), "{}", rig.logs());
        std::thread::sleep(Duration::from_millis(10));
    }
    rig.plant(&[
        "--pulse",
        "versed-sine",
        "--tau-hat",
        "0.44",
        "--duration",
        "2.5",
    ]);
    rig.wait(m, Duration::from_secs(20));
    let out = rig.proc(m).stdout_text();
    let (shots, lines): (Vec<&str>, Vec<&str>) =
        out.lines().partition(|l| l.starts_with("shock window:"));
    assert!(lines.len() >= 5, "{out}");
    for l in &lines {
        assert!(
            l.contains("stage=") && l.contains("rate=") && l.contains("lost="),
            "{l}"
        );
    }
    // Samples were flowing at the plant's 10 kHz for at least one interval.
    assert!(
        lines
            .iter()
            .any(|l| l.contains("rate=99") || l.contains("rate=100")),
        "{out}"
    );
    // One pulse, one window: from the onset (the pulse starts at the plant's 0.2 s, the
    // controller detects it within its onset delay) to the settle.
    assert_eq!(shots.len(), 1, "{out}");
    let field = |k: &str| -> f64 {
        let v = shots[0]
            .split_whitespace()
            .find_map(|w| w.strip_prefix(k))
            .unwrap_or_else(|| panic!("{k} in {}", shots[0]));
        v.trim_end_matches('s').parse().unwrap()
    };
    let onset = field("t=");
    assert!((0.2..0.25).contains(&onset), "{}", shots[0]);
    assert!(shots[0].contains("end=settled"), "{}", shots[0]);
    let duration = field("duration=");
    assert!(0.05 < duration && duration < 5.0, "{}", shots[0]);
    // The versed-sine's peak base acceleration ξc/2·(2π/τ)²: 16 m/s² for ξc 0.5 mm and
    // τ = 0.44 T_on of the nylon 12 V preset; sensor noise and sampling move it little.
    let peak = field("peak_base_mps2=");
    assert!((12.0..20.0).contains(&peak), "{}", shots[0]);
    assert!(field("peak_disp_mm=") > 0.0);
}

#[test]
fn help_is_helpful() {
    for (bin, needle) in [
        ("rigctl", "monitor"),
        ("rigd", "--config"),
        ("plant-sim", "sweep"),
    ] {
        let out = run_bin(bin, &["--help"]);
        let (stdout, _) = text(&out);
        assert!(
            out.status.success() && stdout.contains(needle),
            "{bin}: {stdout}"
        );
    }
}

/// `rigctl monitor` on a terminal (a pty, as tmux or ssh give it): ends when the terminal
/// goes away (the other end closed: tmux killed, ssh dropped) and on SIGTERM, SIGINT and
/// SIGHUP, instead of spinning at half a core and ignoring signals.
#[test]
fn monitor_on_a_terminal_ends_when_it_goes_away_and_on_every_signal() {
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};

    let mut rig = Rig::new("monitor_tty");
    rig.rigd(&[]);
    for how in ["hangup", "SIGTERM", "SIGINT", "SIGHUP"] {
        let ws = libc::winsize {
            ws_row: 40,
            ws_col: 120,
            ws_xpixel: 0,
            ws_ypixel: 0,
        };
        // Everything exec needs is made before the fork: the child only calls execv.
        let path = std::ffi::CString::new(rig_tests::bin("rigctl").to_str().unwrap()).unwrap();
        let args: Vec<std::ffi::CString> = ["rigctl", "monitor", "--rig", rig.name.as_str()]
            .iter()
            .map(|a| std::ffi::CString::new(*a).unwrap())
            .collect();
        let mut argv: Vec<*const libc::c_char> = args.iter().map(|a| a.as_ptr()).collect();
        argv.push(std::ptr::null());
        let mut master = 0;
        // SAFETY: forkpty gives the child a new session whose controlling terminal is the
        // pty's slave side (as a shell in tmux has it); the child only execs.
        let pid =
            unsafe { libc::forkpty(&mut master, std::ptr::null_mut(), std::ptr::null(), &ws) };
        assert!(pid >= 0, "forkpty");
        if pid == 0 {
            unsafe {
                libc::execv(path.as_ptr(), argv.as_ptr());
                libc::_exit(127);
            }
        }
        // forkpty's master is inherited across exec: a process another test starts now
        // (doctor --qualify runs for seconds) would hold the terminal open after this test
        // closes it, and the monitor would never see it go away.
        // SAFETY: fcntl on the descriptor forkpty just returned.
        unsafe { libc::fcntl(master, libc::F_SETFD, libc::FD_CLOEXEC) };
        // The terminal's other end reads everything (a full pty would block the monitor).
        let hang_up = Arc::new(AtomicBool::new(false));
        let h = hang_up.clone();
        let reader = std::thread::spawn(move || {
            let mut buf = [0u8; 4096];
            let mut got = 0usize;
            while !h.load(Ordering::Relaxed) {
                let mut p = libc::pollfd {
                    fd: master,
                    events: libc::POLLIN,
                    revents: 0,
                };
                // SAFETY: poll and read on the master descriptor this thread owns.
                if unsafe { libc::poll(&mut p, 1, 20) } > 0 {
                    let n = unsafe { libc::read(master, buf.as_mut_ptr().cast(), buf.len()) };
                    if n <= 0 {
                        break;
                    }
                    got += n as usize;
                }
            }
            unsafe { libc::close(master) };
            got
        });
        let exited = |pid: i32| -> Option<i32> {
            let mut st = 0;
            // SAFETY: waitpid on our own child.
            (unsafe { libc::waitpid(pid, &mut st, libc::WNOHANG) } == pid).then_some(st)
        };
        std::thread::sleep(Duration::from_millis(1500));
        assert!(exited(pid).is_none(), "{how}: the monitor ended by itself");
        let sig = match how {
            "SIGTERM" => libc::SIGTERM,
            "SIGINT" => libc::SIGINT,
            "SIGHUP" => libc::SIGHUP,
            _ => 0,
        };
        let t = Instant::now();
        if sig == 0 {
            hang_up.store(true, Ordering::Relaxed);
        } else {
            // SAFETY: a signal to our own child.
            unsafe { libc::kill(pid, sig) };
        }
        let mut ended = None;
        while t.elapsed() < Duration::from_secs(3) {
            if let Some(st) = exited(pid) {
                ended = Some(st);
                break;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        if ended.is_none() {
            // SAFETY: our own child.
            unsafe {
                libc::kill(pid, libc::SIGKILL);
                libc::waitpid(pid, std::ptr::null_mut(), 0);
            }
        }
        hang_up.store(true, Ordering::Relaxed);
        let drawn = reader.join().unwrap();
        assert!(
            ended.is_some(),
            "{how}: the monitor still ran 3 s later\n{}",
            rig.logs()
        );
        assert!(
            drawn > 1000,
            "{how}: the monitor drew nothing ({drawn} bytes)"
        );
        let st = ended.unwrap();
        eprintln!(
            "{how}: monitor ended after {:.0} ms (wait status {st:#x})",
            t.elapsed().as_secs_f64() * 1e3
        );
        assert!(
            libc::WIFEXITED(st) || libc::WTERMSIG(st) == libc::SIGKILL,
            "{how}: the monitor died of signal {} instead of exiting",
            libc::WTERMSIG(st)
        );
    }
}

/// `rigctl clean` refuses while a process of the rig lives, and afterwards removes every
/// resource of the rig, iceoryx2's global management segment included; any process then
/// starts after a `kill -9` of the others without it.
#[test]
fn clean_refuses_a_live_rig_and_removes_everything_of_a_dead_one() {
    let mut rig = Rig::new("clean");
    let leftovers = |prefix: &str| -> Vec<String> {
        [
            "/dev/shm",
            "/tmp/iceoryx2",
            "/tmp/iceoryx2/services",
            "/tmp/iceoryx2/nodes",
        ]
        .iter()
        .filter_map(|d| std::fs::read_dir(d).ok())
        .flat_map(|r| r.flatten())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(prefix))
        .collect()
    };
    let d = rig.rigd(&[]);
    let p = rig.plant(&["--coil", "on", "--duration", "30"]);
    std::thread::sleep(Duration::from_millis(300));
    let msg = refused(&rig, &["clean"]);
    assert!(
        msg.contains("live processes") && msg.contains("rigd") && msg.contains("plant-sim"),
        "{msg}"
    );
    for i in [d, p] {
        rig.proc(i).signal(libc::SIGKILL);
        rig.wait(i, Duration::from_secs(5));
    }
    assert!(
        !leftovers(&rig.prefix).is_empty(),
        "a killed rig leaves resources behind (the case tests nothing)"
    );
    // A process started after the kills works without any cleanup.
    rig.rigd(&[]);
    let status = ok(&rig, &["status"]);
    assert!(status.contains("stage"), "{status}");
    let d2 = rig.procs_len() - 1;
    rig.proc(d2).signal(libc::SIGKILL);
    rig.wait(d2, Duration::from_secs(5));
    let out = ok(&rig, &["clean"]);
    assert!(out.contains("removed"), "{out}");
    let left = leftovers(&rig.prefix);
    assert!(left.is_empty(), "left behind: {left:?}");
}

#[test]
fn the_rig_is_named_before_or_after_the_subcommand_or_by_the_environment() {
    // A rig of its own that no rigd serves: its scratch and the iceoryx2 files that
    // rigctl's node leaves under the rig's prefix go with it.
    let rig = Rig::new("nosuchrig");
    let name = rig.name.as_str();
    let forms: [(&[&str], Option<&str>); 3] = [
        (&["--rig", name, "status"], None),
        (&["status", "--rig", name], None),
        (&["status"], Some(name)),
    ];
    for (args, env) in forms {
        let mut cmd = std::process::Command::new(rig_tests::bin("rigctl"));
        cmd.args(args)
            .env_remove("RIG")
            .env_remove(rig_protocol::service::PREFIX_ENV);
        if let Some(v) = env {
            cmd.env("RIG", v);
        }
        let out = rig_tests::run_with_timeout(cmd, std::time::Duration::from_secs(30));
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?}");
        assert!(
            stderr.contains(&format!("rigd is not running on rig \"{name}\"")),
            "{args:?} {env:?}: {stderr}"
        );
    }
}

#[test]
fn doctor_names_what_the_pc_lacks_and_finds_a_crashed_rigd() {
    let mut rig = Rig::new("doctor");
    let d = rig.rigd(&[]);
    let doctor = |rig: &Rig| {
        let out = rig.rigctl(&["doctor", "--json", "--port", "/dev/no-such-board"]);
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("doctor JSON");
        let checks: std::collections::BTreeMap<String, serde_json::Value> = v["checks"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| (c["name"].as_str().unwrap().to_owned(), c.clone()))
            .collect();
        (
            out.status.code(),
            checks,
            v["verdict"].as_str().unwrap().to_owned(),
        )
    };
    let (code, checks, verdict) = doctor(&rig);
    let names: Vec<&str> = checks.keys().map(String::as_str).collect();
    assert_eq!(
        names,
        [
            "clock_source",
            "cpu_governor",
            "cpu_latency",
            "isolated_cpus",
            "memlock",
            "rigd",
            "rt_priority",
            "rt_throttling",
            "serial_port",
            "stale_resources"
        ]
    );
    // The missing board fails, with its fix; so the exit code says "not fit".
    assert_eq!(code, Some(1));
    assert_eq!(checks["serial_port"]["ok"], false);
    assert!(
        checks["serial_port"]["fix"]
            .as_str()
            .unwrap()
            .contains("dialout")
    );
    assert!(verdict.contains("serial_port"), "{verdict}");
    assert_eq!(checks["rigd"]["ok"], true, "{:?}", checks["rigd"]);
    assert!(
        checks["rigd"]["detail"]
            .as_str()
            .unwrap()
            .contains("stage idle")
    );
    assert_eq!(checks["stale_resources"]["ok"], true);
    // Every failed check says how to fix it.
    for (name, c) in &checks {
        assert_eq!(
            c["ok"] == false,
            !c["fix"].as_str().unwrap().is_empty(),
            "{name}"
        );
    }

    // rigd killed: its node is left behind and nothing answers.
    rig.proc(d).signal(libc::SIGKILL);
    rig.wait(d, Duration::from_secs(5));
    let (_, checks, verdict) = doctor(&rig);
    assert_eq!(checks["rigd"]["ok"], false);
    assert_eq!(
        checks["stale_resources"]["ok"], false,
        "{:?}",
        checks["stale_resources"]
    );
    assert!(
        checks["stale_resources"]["fix"]
            .as_str()
            .unwrap()
            .contains("rigctl clean"),
        "{verdict}"
    );
}

/// Files of iceoryx2 prefix `prefix` in /dev/shm and /tmp/iceoryx2 (recursively).
fn resources_of(prefix: &str) -> Vec<String> {
    fn walk(dir: &std::path::Path, prefix: &str, found: &mut Vec<String>) {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return;
        };
        for e in entries.flatten() {
            let path = e.path();
            if e.file_name().to_string_lossy().starts_with(prefix) {
                found.push(path.display().to_string());
            } else if path.is_dir() {
                walk(&path, prefix, found);
            }
        }
    }
    let mut found = Vec::new();
    for root in ["/dev/shm", "/tmp/iceoryx2"] {
        walk(std::path::Path::new(root), prefix, &mut found);
    }
    found
}

#[test]
fn doctor_qualifies_the_latency_on_a_private_rig_and_removes_it() {
    let rig = Rig::new("qualify");
    let out = rig.rigctl(&["doctor", "--qualify", "1", "--json"]);
    let (_, stderr) = text(&out);
    // The verdict is this machine's: pass or fail, but a verdict (not an error, code 2+).
    assert!(matches!(out.status.code(), Some(0 | 1)), "{stderr}");
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("doctor JSON");
    let check = v["checks"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["name"] == "latency_qualification")
        .expect("the qualification's check")
        .clone();
    let ok = check["ok"].as_bool().unwrap();
    assert_eq!(ok, check["fix"].as_str().unwrap().is_empty(), "{check}");
    assert!(
        check["detail"].as_str().unwrap().contains("p99.9"),
        "{check}"
    );
    if !ok {
        assert!(
            v["verdict"]
                .as_str()
                .unwrap()
                .contains("latency_qualification")
        );
    }
    let q = &v["qualification"];
    let f = |k: &str| {
        let x = q[k].as_f64().unwrap_or_else(|| panic!("{k} in {q}"));
        assert!(x.is_finite(), "{k} = {x}");
        x
    };
    assert_eq!(f("sample_rate_hz"), 10_000.0, "rigd's default rate");
    // One sample per due time, a late wake-up catches up: exactly rate × seconds, the
    // 0.25 s warm-up apart.
    assert_eq!(q["samples"].as_u64(), Some(10_000), "{q}");
    // The echo's buffer holds 100 ms of samples: only a longer stall loses answers.
    let answered = q["answered"].as_u64().unwrap();
    assert!(answered >= 9_000, "{q}");
    assert!(q["late"].as_u64().unwrap() <= 10_000);
    let (p50, p99, p999, max) = (f("p50_us"), f("p99_us"), f("p999_us"), f("max_us"));
    assert!(
        0.0 < p50 && p50 <= p99 && p99 <= p999 && p999 <= max,
        "{p50} {p99} {p999} {max}"
    );
    // Through two threads' wake-ups and the transport, well below a second.
    assert!(max < 1e6, "{max}");
    // rigd's default configuration (nylon 12 V): the limit rigd's status reports (> 5 ms).
    assert!(f("delay_limit_ms") > 5.0, "{q}");
    assert_eq!(q["ok"].as_bool(), Some(ok));
    // Its private rig is gone with every file.
    let private = q["rig"].as_str().unwrap();
    assert!(private.starts_with("qualify-"), "{private}");
    let left = resources_of(&format!("rig_{private}_"));
    assert!(left.is_empty(), "left behind: {left:?}");
}

#[test]
fn an_interrupted_qualification_removes_its_private_rig() {
    let mut rig = Rig::new("qualifyterm");
    let name = rig.name.clone();
    let q = rig.spawn(
        "doctor",
        "rigctl",
        &["doctor", "--rig", &name, "--qualify", "60"],
        &[],
    );
    let prefix = format!("rig_qualify-{}_", rig.proc(q).pid());
    let start = Instant::now();
    while resources_of(&prefix).is_empty() {
        assert!(start.elapsed() < Duration::from_secs(10), "{}", rig.logs());
        std::thread::sleep(Duration::from_millis(10));
    }
    std::thread::sleep(Duration::from_millis(300));
    rig.proc(q).signal(libc::SIGTERM);
    let st = rig.wait(q, Duration::from_secs(10));
    assert_eq!(st.code(), Some(1), "{}", rig.logs());
    let err = rig.proc(q).stderr_text();
    assert!(err.contains("qualification interrupted after"), "{err}");
    let left = resources_of(&prefix);
    assert!(left.is_empty(), "left behind: {left:?}");
}

#[test]
fn doctor_refuses_a_qualification_length_that_is_not_one() {
    let rig = Rig::new("qualifybad");
    for bad in ["0", "-1", "3601", "inf", "NaN", "ten"] {
        let out = rig.rigctl(&["doctor", &format!("--qualify={bad}")]);
        let (stdout, stderr) = text(&out);
        assert_eq!(out.status.code(), Some(2), "{bad}: {stdout}{stderr}");
        assert!(
            stderr.contains("--qualify") && stderr.contains("seconds")
                || stderr.contains("at most 3600 s"),
            "{bad}: {stderr}"
        );
        assert!(stdout.is_empty(), "{bad}: nothing checked: {stdout}");
    }
}
