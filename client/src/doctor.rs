//! `rigctl doctor`: is this PC fit to run a rig? Named checks, each with what was found and
//! the fix, read from the kernel's own files and limits (nothing is changed).

use std::path::Path;

use anyhow::Result;
use rig_protocol::{ControlOp, RigName, Stage};
use serde_json::{Value, json};

use crate::ctl::Ctl;

/// One finding.
pub struct Check {
    pub name: &'static str,
    pub ok: bool,
    pub detail: String,
    pub fix: String,
}

fn check(name: &'static str, ok: bool, detail: String, fix: &str) -> Check {
    Check {
        name,
        ok,
        detail,
        fix: if ok { String::new() } else { fix.to_owned() },
    }
}

fn read_trim(path: impl AsRef<Path>) -> Option<String> {
    std::fs::read_to_string(path)
        .ok()
        .map(|s| s.trim().to_owned())
}

fn is_root() -> bool {
    // SAFETY: geteuid has no preconditions.
    unsafe { libc::geteuid() == 0 }
}

/// A resource limit (soft, hard); `u64::MAX` for unlimited.
fn rlimit(resource: libc::__rlimit_resource_t) -> (u64, u64) {
    let mut r = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: getrlimit writes into the struct it is given.
    unsafe { libc::getrlimit(resource, &mut r) };
    (r.rlim_cur, r.rlim_max)
}

fn rt_priority() -> Check {
    let (soft, _) = rlimit(libc::RLIMIT_RTPRIO);
    let ok = is_root() || soft >= 50;
    check(
        "rt_priority",
        ok,
        if is_root() {
            "running as root: SCHED_FIFO 50 (timing.fifo_priority) is permitted".into()
        } else {
            format!("RLIMIT_RTPRIO {soft}: SCHED_FIFO 50 needs at least 50")
        },
        "give the rig's user LimitRTPRIO=95 (the systemd units do) or an rtprio line in \
         /etc/security/limits.d",
    )
}

fn memlock() -> Check {
    let (soft, _) = rlimit(libc::RLIMIT_MEMLOCK);
    let ok = is_root() || soft == libc::RLIM_INFINITY || soft >= 256 << 20;
    let shown = if soft == libc::RLIM_INFINITY {
        "unlimited".to_string()
    } else {
        format!("{} KiB", soft / 1024)
    };
    check(
        "memlock",
        ok,
        format!(
            "RLIMIT_MEMLOCK {shown}{}",
            if is_root() { " (root)" } else { "" }
        ),
        "LimitMEMLOCK=infinity (the systemd units do) or a memlock line in \
         /etc/security/limits.d, so mlockall keeps the control thread out of page faults",
    )
}

fn cpu_latency() -> Check {
    // access(2) asks what this account may do with the device, without holding a request.
    // SAFETY: the path is a NUL-terminated literal.
    let writable = unsafe { libc::access(c"/dev/cpu_dma_latency".as_ptr(), libc::W_OK) } == 0;
    check(
        "cpu_latency",
        writable,
        if writable {
            "/dev/cpu_dma_latency is writable: rigd holds the CPUs' wake-up latency at \
             timing.cpu_latency_us while it runs"
                .into()
        } else {
            format!(
                "/dev/cpu_dma_latency is not writable by this account: {}; idle CPUs may sleep \
                 in states slow to leave, which every sleeping loop's wake-up then waits for",
                std::io::Error::last_os_error()
            )
        },
        "install deploy/udev/60-rig-cpu-latency.rules (the rig group may write the device), \
         or run rigd as root",
    )
}

fn rt_throttling() -> Check {
    let v = rig_runtime::realtime::rt_runtime_us();
    check(
        "rt_throttling",
        v == Some(-1),
        match v {
            Some(-1) => {
                "kernel.sched_rt_runtime_us = -1: real-time threads are not throttled".into()
            }
            Some(us) => format!(
                "kernel.sched_rt_runtime_us = {us}: a busy-polling SCHED_FIFO thread would be \
                 stopped {} ms of every second, so rigd runs timing.wait = \"busy\" without \
                 SCHED_FIFO (event wake-up is unaffected)",
                (1_000_000 - us) / 1000
            ),
            None => "kernel.sched_rt_runtime_us unreadable".into(),
        },
        "sysctl kernel.sched_rt_runtime_us=-1 (only with busy waiting on an isolated CPU)",
    )
}

fn isolated_cpus() -> Check {
    let iso = read_trim("/sys/devices/system/cpu/isolated").unwrap_or_default();
    check(
        "isolated_cpus",
        !iso.is_empty(),
        if iso.is_empty() {
            "no CPU is isolated: the control thread shares its CPU with everything else".into()
        } else {
            format!("isolated CPUs {iso}: pin the control thread there (timing.cpu)")
        },
        "boot with isolcpus=N nohz_full=N (or a cpuset) and set timing.cpu = N",
    )
}

fn cpu_governor() -> Check {
    let governors: Vec<String> = (0..1024)
        .map_while(|i| {
            read_trim(format!(
                "/sys/devices/system/cpu/cpu{i}/cpufreq/scaling_governor"
            ))
        })
        .collect();
    let ok = governors.iter().all(|g| g == "performance");
    check(
        "cpu_governor",
        ok,
        if governors.is_empty() {
            "no cpufreq driver (a VM, or the frequency is fixed by the firmware)".into()
        } else {
            format!("scaling governors: {}", governors.join(" "))
        },
        "cpupower frequency-set -g performance (frequency changes add wake-up latency)",
    )
}

fn clock_source() -> Check {
    let cur = read_trim("/sys/devices/system/clocksource/clocksource0/current_clocksource")
        .unwrap_or_else(|| "?".into());
    check(
        "clock_source",
        cur == "tsc",
        format!("clock source {cur}"),
        "use the TSC (tsc=reliable on the kernel command line if the kernel distrusts it): \
         other clock sources make every CLOCK_MONOTONIC read a slow system call",
    )
}

fn stale_resources(rig: &RigName) -> Check {
    let fix = format!("rigctl clean --rig {rig} (refuses while a process of the rig is alive)");
    let nodes = match rig_runtime::rig_nodes(rig, false) {
        Ok(n) => n,
        Err(e) => {
            return check(
                "stale_resources",
                false,
                format!("cannot list the nodes: {e}"),
                &fix,
            );
        }
    };
    let dead = nodes.iter().filter(|n| !n.alive).count();
    check(
        "stale_resources",
        dead == 0,
        format!(
            "rig {rig}: {} live node(s), {dead} dead node(s) of crashed processes",
            nodes.len() - dead
        ),
        &fix,
    )
}

fn serial_port(port: &str) -> Check {
    let c_path = std::ffi::CString::new(port).unwrap_or_default();
    // SAFETY: access only reads the path.
    let rw = unsafe { libc::access(c_path.as_ptr(), libc::R_OK | libc::W_OK) } == 0;
    check(
        "serial_port",
        rw,
        if rw {
            format!("{port} is readable and writable")
        } else if Path::new(port).exists() {
            format!("{port} exists but this user cannot open it read-write")
        } else {
            format!("{port} does not exist (board unplugged, or another name)")
        },
        "add the rig's user to the port's group (dialout): usermod -aG dialout USER",
    )
}

fn rigd_running(rig: &RigName) -> Check {
    match Ctl::connect(rig).and_then(|mut c| c.op(ControlOp::GetStatus)) {
        Ok(r) => {
            let s = r.status;
            let stage = Stage::from_u32(s.stage).map_or("?", |v| v.as_str());
            check(
                "rigd",
                true,
                format!(
                    "rigd runs on rig {rig}: stage {stage}, {:.0} samples/s, control thread: {}",
                    s.sample_rate_hz,
                    rig_runtime::realtime::describe(s.realtime)
                ),
                "",
            )
        }
        Err(e) => check(
            "rigd",
            false,
            format!("{e:#}"),
            &format!("start it: rigd --rig {rig} (or systemctl start rigd@{rig})"),
        ),
    }
}

/// Every check, for `rig` and optionally the board's serial `port`.
pub fn checks(rig: &RigName, port: Option<&str>) -> Vec<Check> {
    let mut all = vec![
        rt_priority(),
        memlock(),
        cpu_latency(),
        rt_throttling(),
        isolated_cpus(),
        cpu_governor(),
        clock_source(),
        stale_resources(rig),
    ];
    if let Some(p) = port {
        all.push(serial_port(p));
    }
    all.push(rigd_running(rig));
    all
}

/// Prints the checks (text or JSON), with the latency qualification of `qualify` seconds
/// against the rig configured in `config` (rigd's TOML; its defaults without one) when asked
/// for; true when all passed.
pub fn run(
    rig: &RigName,
    port: Option<&str>,
    as_json: bool,
    qualify: Option<f64>,
    config: Option<&Path>,
) -> Result<bool> {
    let mut all = checks(rig, port);
    let qualification = match qualify {
        Some(seconds) => {
            let cfg = rig_runtime::config::load_rigd(config)?;
            rig_runtime::say!(
                "rigctl doctor: qualifying this machine's latency for {seconds} s at {:.0} Hz",
                cfg.timing.rate_hz
            );
            let q = crate::qualify::run(seconds, &cfg)?;
            all.push(Check {
                name: "latency_qualification",
                ok: q.ok,
                detail: q.detail(),
                fix: q.fix(),
            });
            Some(q)
        }
        None => None,
    };
    let failed: Vec<&str> = all.iter().filter(|c| !c.ok).map(|c| c.name).collect();
    let verdict = if failed.is_empty() {
        "fit for a rig".to_string()
    } else {
        format!("not fit yet: {}", failed.join(", "))
    };
    if as_json {
        let checks: Vec<Value> = all
            .iter()
            .map(|c| json!({"name": c.name, "ok": c.ok, "detail": c.detail, "fix": c.fix}))
            .collect();
        let mut out = json!({"checks": checks, "verdict": verdict});
        if let Some(q) = &qualification {
            out["qualification"] = q.json();
        }
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        for c in &all {
            println!(
                "{} {:<21} {}",
                if c.ok { "ok  " } else { "FAIL" },
                c.name,
                c.detail
            );
            if !c.ok {
                println!("     {:<21} fix: {}", "", c.fix);
            }
        }
        if let Some(q) = &qualification {
            print!("{}", q.text());
        }
        println!("verdict: {verdict}");
    }
    Ok(failed.is_empty())
}
