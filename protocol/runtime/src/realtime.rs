//! Real-time setup of a loop thread: CPU pinning, SCHED_FIFO, mlockall, shared by rigd's
//! control thread, the latency program's echo and plant-sim's real-time loops. Each step is
//! reported in one line, ok or refused with the reason and the fix; a refusal never stops
//! the caller by itself (a lab PC without privileges still runs, with its timing stated
//! honestly), the caller decides whether it must (`timing.realtime = "require"`).

use std::fmt::Write;

use rig_control::config::{RealtimePolicy, TimingConfig};

/// Bits of [`rig_protocol::RigStatus::realtime`] (the contract's).
pub use rig_protocol::realtime_flags as flags;

/// What a loop thread asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Request {
    /// CPU to pin the calling thread to.
    pub cpu: Option<usize>,
    /// SCHED_FIFO priority (0: normal scheduling).
    pub fifo_priority: i32,
    /// Lock all current and future pages of the process.
    pub mlockall: bool,
    /// The thread busy-polls (never sleeps): SCHED_FIFO only without RT throttling.
    pub spins: bool,
    /// Hold the CPUs' wake-up latency at most this many µs while the process lives
    /// ([`hold_cpu_latency`]; None: leave the idle states to the kernel).
    pub cpu_latency_us: Option<u32>,
}

/// What was asked and what happened.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Report {
    pub lines: Vec<String>,
    /// [`flags`].
    pub flags: u32,
    /// The steps not granted (refused by the system, or skipped for RT throttling), one
    /// reason each.
    pub refused: Vec<String>,
}

impl Report {
    /// An empty report for real-time options switched off.
    pub fn off() -> Self {
        Self {
            lines: vec!["off (timing.realtime = \"off\")".into()],
            flags: flags::OFF,
            refused: Vec::new(),
        }
    }

    pub fn one_line(&self) -> String {
        if self.lines.is_empty() {
            "RT: no real-time options requested (timing.cpu, timing.fifo_priority, timing.mlockall)"
                .into()
        } else {
            format!("RT: {}", self.lines.join("; "))
        }
    }
}

/// The status bits in words, for `rigctl status`.
pub fn describe(bits: u32) -> String {
    if bits & flags::OFF != 0 {
        return "normal scheduling (real-time options off)".into();
    }
    let mut parts = Vec::new();
    parts.push(if bits & flags::FIFO != 0 {
        "SCHED_FIFO"
    } else if bits & flags::FIFO_SKIPPED_THROTTLING != 0 {
        "normal scheduling (SCHED_FIFO skipped: busy-poll under RT throttling)"
    } else {
        "normal scheduling"
    });
    if bits & flags::MEMORY_LOCKED != 0 {
        parts.push("memory locked");
    }
    if bits & flags::PINNED != 0 {
        parts.push("pinned");
    }
    if bits & flags::CPU_LATENCY_HELD != 0 {
        parts.push("CPU wake-up latency held");
    }
    if bits & flags::REFUSED != 0 {
        parts.push("REFUSED in part (see rigd's RT log line)");
    }
    parts.join(", ")
}

/// `kernel.sched_rt_runtime_us`: −1 means no RT throttling; `None` if unreadable.
pub fn rt_runtime_us() -> Option<i64> {
    std::fs::read_to_string("/proc/sys/kernel/sched_rt_runtime_us")
        .ok()
        .and_then(|s| s.trim().parse().ok())
}

fn errno_text(e: std::io::Error) -> String {
    let hint = match e.raw_os_error() {
        Some(libc::EPERM) => {
            " (needs CAP_SYS_NICE or an rtprio limit: run as root, give the binary \
             cap_sys_nice, or LimitRTPRIO= in its systemd unit)"
        }
        Some(libc::ENOMEM) => {
            " (RLIMIT_MEMLOCK too small: LimitMEMLOCK=infinity in the systemd unit, or memlock \
             in limits.conf)"
        }
        Some(libc::EINVAL) => " (no such CPU or value)",
        _ => "",
    };
    format!("{e}{hint}")
}

/// Pins the calling thread to `cpu`.
pub fn pin_current_thread(cpu: usize) -> Result<(), String> {
    if cpu >= libc::CPU_SETSIZE as usize {
        return Err(format!("CPU {cpu} is beyond CPU_SETSIZE"));
    }
    // SAFETY: cpu_set_t is plain data; CPU_SET writes inside it (cpu < CPU_SETSIZE);
    // sched_setaffinity(0) targets the calling thread.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) != 0 {
            return Err(errno_text(std::io::Error::last_os_error()));
        }
    }
    Ok(())
}

/// Keeps the calling thread, and the threads it starts from now on, off `cpu` (the control
/// thread's, `timing.cpu`), when another CPU is there to run on; returns whether it did.
///
/// A SCHED_FIFO thread that sleeps leaves its CPU to whatever else is runnable, and when it
/// wakes it preempts a normal thread only at that thread's next preemption point: a
/// helper thread of the same process inside a long system call (the state thread writing
/// and syncing its snapshot, the server publishing) delays the wake-up of the control
/// thread by the rest of that call (rigd's p99.9 loop latency was 300-425 µs with its helpers
/// free to run on the control CPU, against 74-102 µs for a bare echo). The control thread
/// pins itself to `cpu` afterwards, which this does not restrict.
pub fn keep_off_cpu(cpu: i32) -> bool {
    let Ok(cpu) = usize::try_from(cpu) else {
        return false;
    };
    // SAFETY: cpu_set_t is plain data; sched_getaffinity fills it and CPU_ISSET/CPU_CLR
    // stay inside it (indices below CPU_SETSIZE); pid 0 is the calling thread.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if cpu >= libc::CPU_SETSIZE as usize
            || libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0
            || !libc::CPU_ISSET(cpu, &set)
            || libc::CPU_COUNT(&set) < 2
        {
            return false;
        }
        libc::CPU_CLR(cpu, &mut set);
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) == 0
    }
}

/// The open PM QoS request of the process ([`hold_cpu_latency`]): the kernel keeps it as
/// long as the file is open, and drops it when the process ends, however it ends.
static CPU_LATENCY: std::sync::Mutex<Option<std::fs::File>> = std::sync::Mutex::new(None);

/// Asks the kernel to keep every CPU's wake-up latency at most `us` µs (the PM QoS request
/// of `/dev/cpu_dma_latency`, as cyclictest does) until the process ends or
/// [`release_cpu_latency`] is called; a second call replaces the first request.
///
/// A sleeping loop thread is woken on its CPU; when that CPU has gone idle, the wake-up
/// first waits for the CPU to leave its idle state. On a PC that is a C-state exit (tens to
/// hundreds of µs for the deep ones); in a VM it is the vCPU's halt, which the host resumes
/// when it gets to it. With a request of 0 µs the idle CPUs poll instead (cpuidle's POLL
/// state), the core stays free for any thread that becomes runnable, and the loop thread's
/// own CPU time does not change. Measured on the 2-vCPU VM of docs/measurements.md (*Loop
/// latency*), 10 kHz: the timer floor's p99 81 → 43-54 µs, the anticipating rigd's p99
/// 87-104 → 25-26 µs and its late share 0.6-1.1 % → 0.04-0.13 %.
pub fn hold_cpu_latency(us: u32) -> Result<(), String> {
    use std::io::Write as _;
    let us = i32::try_from(us).map_err(|_| format!("{us} µs is beyond the request's range"))?;
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/cpu_dma_latency")
        .map_err(|e| {
            let hint = match e.kind() {
                std::io::ErrorKind::PermissionDenied => {
                    " (root only by default: run as root, or give the service's group write \
                     access with the udev rule in deploy/udev/)"
                }
                std::io::ErrorKind::NotFound => " (this kernel has no PM QoS device)",
                _ => "",
            };
            format!("/dev/cpu_dma_latency: {e}{hint}")
        })?;
    // The device takes the request as a binary s32, in µs.
    f.write_all(&us.to_ne_bytes())
        .map_err(|e| format!("/dev/cpu_dma_latency: {e}"))?;
    *CPU_LATENCY.lock().unwrap_or_else(|p| p.into_inner()) = Some(f);
    Ok(())
}

/// Drops the request of [`hold_cpu_latency`], if any (the idle states are the kernel's
/// again).
pub fn release_cpu_latency() {
    CPU_LATENCY.lock().unwrap_or_else(|p| p.into_inner()).take();
}

/// SCHED_FIFO at `priority` for the calling thread.
pub fn fifo_current_thread(priority: i32) -> Result<(), String> {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: pthread_self is always valid for the calling thread; param outlives the call.
    let rc = unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
    if rc != 0 {
        // pthread functions return the error instead of setting errno.
        return Err(errno_text(std::io::Error::from_raw_os_error(rc)));
    }
    Ok(())
}

/// Locks all current and future pages of the process in RAM.
pub fn lock_memory() -> Result<(), String> {
    // SAFETY: mlockall has no memory-safety preconditions.
    if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } != 0 {
        return Err(errno_text(std::io::Error::last_os_error()));
    }
    Ok(())
}

/// Applies `req` to the calling thread (mlockall to the whole process).
pub fn apply(req: &Request) -> Report {
    apply_with(req, rt_runtime_us())
}

/// Applies a configuration's real-time options (`[timing]`) to the calling thread (`spins`:
/// it busy-polls). The report says what was granted; `Err` when `timing.realtime =
/// "require"` and something was not.
pub fn apply_timing(timing: &TimingConfig, spins: bool) -> Result<Report, String> {
    if timing.realtime == RealtimePolicy::Off {
        return Ok(Report::off());
    }
    let rt = apply(&Request {
        cpu: usize::try_from(timing.cpu).ok(),
        fifo_priority: timing.fifo_priority,
        mlockall: timing.mlockall,
        spins,
        cpu_latency_us: u32::try_from(timing.cpu_latency_us).ok(),
    });
    if timing.realtime == RealtimePolicy::Require && !rt.refused.is_empty() {
        return Err(format!(
            "timing.realtime = \"require\" and the system refused: {} (or set \
             timing.realtime = \"auto\" to run with what is granted)",
            rt.refused.join("; ")
        ));
    }
    Ok(rt)
}

fn apply_with(req: &Request, rt_runtime: Option<i64>) -> Report {
    let mut r = Report::default();
    let step = |r: &mut Report, what: &str, bit: u32, res: Result<(), String>| {
        let mut s = String::new();
        match res {
            Ok(()) => {
                let _ = write!(s, "{what}: ok");
                r.flags |= bit;
            }
            Err(e) => {
                let _ = write!(s, "{what}: refused: {e}");
                r.flags |= flags::REFUSED;
                r.refused.push(format!("{what}: {e}"));
            }
        }
        r.lines.push(s);
    };
    if req.mlockall {
        step(&mut r, "mlockall", flags::MEMORY_LOCKED, lock_memory());
    }
    if let Some(cpu) = req.cpu {
        step(
            &mut r,
            &format!("pin to CPU {cpu}"),
            flags::PINNED,
            pin_current_thread(cpu),
        );
    }
    if req.fifo_priority > 0 {
        let throttled = rt_runtime.is_some_and(|us| us >= 0);
        if req.spins && throttled {
            r.flags |= flags::FIFO_SKIPPED_THROTTLING;
            r.refused.push(format!(
                "SCHED_FIFO: not with busy-polling under RT throttling (kernel.sched_rt_runtime_us \
                 = {}; use the anticipating wait or the event wake-up, or sysctl \
                 kernel.sched_rt_runtime_us=-1)",
                rt_runtime.unwrap_or(0)
            ));
            r.lines.push(format!(
                "SCHED_FIFO skipped: a busy-polling thread under RT throttling \
                 (kernel.sched_rt_runtime_us = {}) would be stopped for {} ms every second; \
                 use the anticipating wait (timing.wait = \"anticipate\", the default) or the \
                 event wake-up (\"event\"), or switch the \
                 throttling off with `sysctl kernel.sched_rt_runtime_us=-1` on a rig PC whose \
                 other cores keep the system alive",
                rt_runtime.unwrap_or(0),
                (1_000_000 - rt_runtime.unwrap_or(0)).max(0) / 1000
            ));
        } else {
            step(
                &mut r,
                &format!("SCHED_FIFO priority {}", req.fifo_priority),
                flags::FIFO,
                fifo_current_thread(req.fifo_priority),
            );
        }
    }
    if let Some(us) = req.cpu_latency_us {
        step(
            &mut r,
            &format!("CPU wake-up latency ≤ {us} µs"),
            flags::CPU_LATENCY_HELD,
            hold_cpu_latency(us),
        );
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn report_says_what_happened() {
        let r = apply(&Request::default());
        assert!(r.one_line().contains("no real-time options"));
        assert_eq!(r.flags, 0);
        // Pinning to CPU 0 works in any sandbox that has a CPU 0; a huge CPU fails clearly.
        let r = std::thread::spawn(|| {
            apply(&Request {
                cpu: Some(0),
                ..Request::default()
            })
        })
        .join()
        .unwrap();
        assert!(
            r.one_line().contains("pin to CPU 0: ok"),
            "{}",
            r.one_line()
        );
        assert_eq!(r.flags, flags::PINNED);
        assert!(pin_current_thread(100_000).is_err());
    }

    #[test]
    fn the_cpu_latency_request_is_held_and_refused_with_the_fix() {
        // SAFETY: geteuid has no preconditions.
        let root = unsafe { libc::geteuid() } == 0;
        let r = apply(&Request {
            cpu_latency_us: Some(7),
            ..Request::default()
        });
        if root {
            assert_eq!(r.flags, flags::CPU_LATENCY_HELD, "{r:?}");
            assert!(r.one_line().contains("CPU wake-up latency ≤ 7 µs: ok"));
            // Reading the device gives the machine's request in force: the lowest held by
            // anyone, so at most ours while ours is held.
            let held = || -> i32 {
                let b = std::fs::read("/dev/cpu_dma_latency").unwrap();
                i32::from_ne_bytes(b[..4].try_into().unwrap())
            };
            assert!(held() <= 7, "{}", held());
            assert!(describe(r.flags).contains("wake-up latency held"));
            release_cpu_latency();
        } else {
            assert_eq!(r.flags, flags::REFUSED, "{r:?}");
            assert!(r.one_line().contains("udev rule"), "{}", r.one_line());
        }
        assert!(hold_cpu_latency(u32::MAX).unwrap_err().contains("beyond"));
    }

    #[test]
    fn a_spinning_thread_never_takes_fifo_under_throttling() {
        let spin = Request {
            fifo_priority: 50,
            spins: true,
            ..Request::default()
        };
        // Throttled: skipped with the fix in the line, nothing attempted.
        let r = std::thread::spawn(move || apply_with(&spin, Some(950_000)))
            .join()
            .unwrap();
        assert_eq!(r.flags, flags::FIFO_SKIPPED_THROTTLING);
        assert!(
            r.one_line().contains("50 ms every second"),
            "{}",
            r.one_line()
        );
        assert!(r.one_line().contains("sched_rt_runtime_us=-1"));
        assert!(describe(r.flags).contains("skipped"));
        // Unthrottled: attempted (granted or refused, depending on the privileges here).
        let r = std::thread::spawn(move || apply_with(&spin, Some(-1)))
            .join()
            .unwrap();
        assert!(r.flags & (flags::FIFO | flags::REFUSED) != 0, "{r:?}");
        assert!(r.flags & flags::FIFO_SKIPPED_THROTTLING == 0);
    }
}
