//! Real-time setup of the control thread: CPU pinning, SCHED_FIFO, mlockall. Each step is
//! optional and reported in one line, ok or failed with the reason, and a failure never stops
//! the daemon (a lab PC without privileges still runs, with its timing stated honestly).

use std::fmt::Write;

/// What was asked and what happened.
#[derive(Debug, Clone, Default)]
pub struct RtReport {
    pub lines: Vec<String>,
}

impl RtReport {
    pub fn one_line(&self) -> String {
        if self.lines.is_empty() {
            "RT: no real-time options requested (timing.cpu, timing.fifo_priority, timing.mlockall)"
                .into()
        } else {
            format!("RT: {}", self.lines.join("; "))
        }
    }
}

fn errno_text() -> String {
    let e = std::io::Error::last_os_error();
    let hint = match e.raw_os_error() {
        Some(libc::EPERM) => " (needs CAP_SYS_NICE / rtprio, or root)",
        Some(libc::ENOMEM) => " (RLIMIT_MEMLOCK too small: raise memlock in limits.conf)",
        Some(libc::EINVAL) => " (no such CPU or value)",
        _ => "",
    };
    format!("{e}{hint}")
}

/// Pins the calling thread to `cpu`.
pub fn pin_current_thread(cpu: usize) -> Result<(), String> {
    // SAFETY: cpu_set_t is plain data; CPU_SET writes inside it; sched_setaffinity(0) targets
    // the calling thread.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if cpu >= libc::CPU_SETSIZE as usize {
            return Err(format!("CPU {cpu} is beyond CPU_SETSIZE"));
        }
        libc::CPU_SET(cpu, &mut set);
        if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) != 0 {
            return Err(errno_text());
        }
    }
    Ok(())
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
        let e = std::io::Error::from_raw_os_error(rc);
        let hint = if rc == libc::EPERM {
            " (needs CAP_SYS_NICE / rtprio, or root)"
        } else {
            ""
        };
        return Err(format!("{e}{hint}"));
    }
    Ok(())
}

/// Locks all current and future pages of the process in RAM.
pub fn lock_memory() -> Result<(), String> {
    // SAFETY: mlockall has no memory-safety preconditions.
    if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } != 0 {
        return Err(errno_text());
    }
    Ok(())
}

/// Applies the requested options to the calling (control) thread.
pub fn apply(cpu: i32, fifo_priority: i32, mlockall: bool) -> RtReport {
    let mut r = RtReport::default();
    let mut line = |what: &str, res: Result<(), String>| {
        let mut s = String::new();
        match res {
            Ok(()) => {
                let _ = write!(s, "{what}: ok");
            }
            Err(e) => {
                let _ = write!(s, "{what}: failed: {e}");
            }
        }
        r.lines.push(s);
    };
    if mlockall {
        line("mlockall", lock_memory());
    }
    if cpu >= 0 {
        line(
            &format!("pin to CPU {cpu}"),
            pin_current_thread(cpu as usize),
        );
    }
    if fifo_priority > 0 {
        line(
            &format!("SCHED_FIFO priority {fifo_priority}"),
            fifo_current_thread(fifo_priority),
        );
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn report_says_what_happened() {
        let r = apply(-1, 0, false);
        assert!(r.one_line().contains("no real-time options"));
        // Pinning to CPU 0 works in any sandbox that has a CPU 0; a huge CPU fails clearly.
        let r = std::thread::spawn(|| apply(0, 0, false)).join().unwrap();
        assert!(
            r.one_line().contains("pin to CPU 0: ok"),
            "{}",
            r.one_line()
        );
        assert!(pin_current_thread(100_000).is_err());
    }
}
