//! The one idle wait: what a loop does when it found nothing to do this turn.
//!
//! rigd's control thread, plant-sim's lock-step and rigctl's qualification echo all wait for
//! the next sample (or command) the same way, set by one [`WaitMode`] (`timing.wait`):
//! busy spins, event sleeps on the publisher's wake-up service (docs/architecture.md,
//! *Timing rules*).

use core::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::*;
pub use rig_protocol::WaitMode;

/// One idle turn: busy spins once; event sleeps until a wake-up on `listener` comes or
/// `turn` passes, whichever is first (the pending wake-ups are consumed).
///
/// A wait that fails at once (the listener's socket gone) would make a SCHED_FIFO thread
/// spin and starve its core, so the turn is then slept out.
pub fn idle(mode: WaitMode, listener: &Listener<ipc::Service>, turn: Duration) {
    match mode {
        WaitMode::Busy => std::hint::spin_loop(),
        WaitMode::Event => {
            if listener.timed_wait(|_| {}, turn).is_err() {
                std::thread::sleep(turn);
            }
        }
    }
}

/// Waits up to `timeout` for a wake-up on `listener` and consumes the pending ones; true if
/// one came. Unlike `Listener::timed_wait`, whose timeout becomes the socket's SO_RCVTIMEO
/// (kernel jiffies: a 95 µs wait lasts up to a tick, 1-4 ms, and under 1 µs it rounds to 0,
/// which blocks for ever), this sleeps in `ppoll` on the listener's descriptor, on a
/// high-resolution timer.
pub fn wait_wakeup(listener: &Listener<ipc::Service>, timeout: Duration) -> bool {
    // SAFETY: the descriptor stays owned by the listener, which outlives this call; ppoll only
    // reads it.
    let fd = unsafe { listener.file_descriptor().native_handle() };
    let mut pfd = libc::pollfd {
        fd,
        events: libc::POLLIN,
        revents: 0,
    };
    let ts = libc::timespec {
        tv_sec: timeout.as_secs() as libc::time_t,
        tv_nsec: timeout.subsec_nanos() as libc::c_long,
    };
    // SAFETY: one valid pollfd, a valid timespec, no signal mask.
    let n = unsafe { libc::ppoll(&mut pfd, 1, &ts, std::ptr::null()) };
    if n > 0 {
        let _ = listener.try_wait(|_| {});
        true
    } else {
        false
    }
}

/// Waits until `f` returns true or `timeout` passes, polling every millisecond.
/// For start-up handshakes (a subscriber connecting), never for control timing.
pub fn wait_until(timeout: Duration, mut f: impl FnMut() -> bool) -> bool {
    let start = std::time::Instant::now();
    loop {
        if f() {
            return true;
        }
        if start.elapsed() >= timeout {
            return false;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}
