//! The one idle wait: what a loop does when it found nothing to do this turn.
//!
//! rigd's control thread, plant-sim's lock-step and rigctl's qualification echo all wait for
//! the next sample (or command) the same way, set by one [`WaitMode`] (`timing.wait`):
//! busy spins, event sleeps on the publisher's wake-up service, anticipate sleeps on a timer
//! until just before the next sample is due ([`Waiter`]; docs/architecture.md, *Timing
//! rules*).

use core::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::*;
pub use rig_protocol::WaitMode;

/// One idle turn: busy spins once; event sleeps until a wake-up on `listener` comes or
/// `turn` passes, whichever is first (the pending wake-ups are consumed). Anticipate, which
/// needs the arrivals of a periodic source ([`Waiter`]), waits as event here.
///
/// A wait that fails at once (the listener's socket gone) would make a SCHED_FIFO thread
/// spin and starve its core, so the turn is then slept out.
pub fn idle(mode: WaitMode, listener: &Listener<ipc::Service>, turn: Duration) {
    match mode {
        WaitMode::Busy => std::hint::spin_loop(),
        WaitMode::Event | WaitMode::Anticipate => {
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

/// What the anticipating wait did, since it was made (rigd's status and log).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct WaitStats {
    /// Waits that slept on the timer until a margin before the next sample was due.
    pub anticipated: u64,
    /// The sample came while the wait polled for it (the timer woke in time).
    pub caught: u64,
    /// The sample was already there when the timer woke it (woke later than the margin).
    pub late_wakes: u64,
    /// A sample expected did not come within the poll window, or the polling budget was
    /// spent: the wait fell back to the event wake-up.
    pub fallbacks: u64,
    /// Of those, the polling budget was spent.
    pub budget_spent: u64,
    /// The schedule lost its lock (a stall, a gap, a new session or rate).
    pub locks_lost: u64,
    /// The margin and the window in use at the last anticipated wait, ns.
    pub margin_ns: u64,
    pub window_ns: u64,
}

impl core::fmt::Display for WaitStats {
    /// The counters in a line for the log.
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(
            f,
            "{} waits anticipated: {} samples caught polling, {} already there at the wake \
             (the timer later than the margin), {} fallbacks to the event wake-up ({} with \
             the polling budget spent), {} locks on the source's schedule lost; margin {:.1} \
             µs, window {:.1} µs",
            self.anticipated,
            self.caught,
            self.late_wakes,
            self.fallbacks,
            self.budget_spent,
            self.locks_lost,
            self.margin_ns as f64 / 1e3,
            self.window_ns as f64 / 1e3,
        )
    }
}

/// The wait of a loop fed by a periodic source, in any [`WaitMode`]: busy spins, event sleeps
/// on the wake-up, and anticipate learns the source's schedule from the arrivals
/// ([`crate::anticipate::Schedule`]) and
///
/// 1. sleeps (`clock_nanosleep`, absolute, CLOCK_MONOTONIC) until `margin` before the next
///    sample is due, never longer than the loop's turn;
/// 2. polls for it until `window` after it was due;
/// 3. falls back to the event wake-up if it has not come (a late, missing or irregular
///    source; while the schedule is not locked, every wait is an event wait).
///
/// The margin is the p99 of the timer's own lateness over the last second plus 2 µs, within
/// [2 µs, min(0.4 P, 100 µs)]: a timer that woke later than the margin finds the sample
/// there (it costs that wake's lateness, as event would), one that woke in time polls for
/// margin + the source's lateness; beyond 100 µs a wake is the host's preemption, which no
/// affordable margin hides. The window is the p99.9 of the arrivals' lateness after their
/// prediction plus 2 µs, within [5 µs, min(0.4 P, 100 µs)] (it costs CPU only when a sample
/// is late). Polling is budgeted to half of
/// every second (a SCHED_FIFO thread under the kernel's RT throttling must leave time): past
/// it, the wait sleeps on the event wake-up until the second is over. So the CPU time is at
/// most half a core whatever the source does, and about (margin + lateness + the loop's
/// work) / P on a quiet machine.
pub struct Waiter {
    mode: WaitMode,
    schedule: crate::anticipate::Schedule,
    timer_late: crate::anticipate::Quantile,
    arrival_late: crate::anticipate::Quantile,
    /// The polling budget's second: its start and the polling in it, ns.
    budget_start_ns: u64,
    polled_ns: u64,
    stats: WaitStats,
    slack_set: bool,
}

/// The quantiles of the timer's lateness (the margin) and of the arrivals' (the window).
const MARGIN_QUANTILE: f64 = 0.99;
const WINDOW_QUANTILE: f64 = 0.999;
/// Bounds of the margin and the window, ns, and the polling budget per second.
const MARGIN_MIN_NS: u64 = 2_000;
const WINDOW_MIN_NS: u64 = 5_000;
const BOUND_MAX_NS: u64 = 100_000;
const QUANTILE_SLACK_NS: u64 = 2_000;
const POLL_BUDGET_NS: u64 = 500_000_000;
/// A sleep shorter than this costs more than it saves (the timer's own overhead): poll.
const MIN_SLEEP_NS: u64 = 3_000;

impl Waiter {
    pub fn new(mode: WaitMode) -> Self {
        Self {
            mode,
            schedule: Default::default(),
            timer_late: crate::anticipate::Quantile::new(MARGIN_QUANTILE),
            arrival_late: crate::anticipate::Quantile::new(WINDOW_QUANTILE),
            budget_start_ns: 0,
            polled_ns: 0,
            stats: WaitStats::default(),
            slack_set: false,
        }
    }

    /// What the anticipating wait did so far.
    pub fn stats(&self) -> WaitStats {
        WaitStats {
            locks_lost: self.schedule.lost,
            ..self.stats
        }
    }

    /// Sample `seq` (sample time `t_ns`) arrived: published at `publish_mono_ns` (0: not
    /// stamped), received at `recv_ns`. Allocates nothing.
    #[inline]
    pub fn arrived(&mut self, seq: u64, t_ns: u64, publish_mono_ns: u64, recv_ns: u64) {
        if self.mode != WaitMode::Anticipate {
            return;
        }
        // The publish stamp is free of this loop's own wake-up lateness.
        let a = if publish_mono_ns != 0 && publish_mono_ns <= recv_ns {
            publish_mono_ns
        } else {
            recv_ns
        };
        if let Some((due, _)) = self.schedule.due() {
            self.arrival_late.add(a.saturating_sub(due), recv_ns);
        }
        self.schedule.arrived(seq, t_ns, a);
    }

    /// The margin before the due time at which the timer is set, for period `p`, ns.
    fn margin_ns(&self, p: u64) -> u64 {
        let hi = (p * 2 / 5).clamp(MARGIN_MIN_NS, BOUND_MAX_NS);
        // Before a second of wakes is measured: the widest.
        self.timer_late
            .get()
            .map_or(hi, |q| (q + QUANTILE_SLACK_NS).clamp(MARGIN_MIN_NS, hi))
    }

    /// How long after the due time the wait polls, for period `p`, ns.
    fn window_ns(&self, p: u64) -> u64 {
        let hi = (p * 2 / 5).clamp(WINDOW_MIN_NS, BOUND_MAX_NS);
        self.arrival_late
            .get()
            .map_or(hi, |q| (q + QUANTILE_SLACK_NS).clamp(WINDOW_MIN_NS, hi))
    }

    /// One idle turn: `has_sample` tells whether a sample is waiting (never takes it). Returns
    /// within `turn` (plus the timer's lateness).
    pub fn idle(
        &mut self,
        listener: &Listener<ipc::Service>,
        mut has_sample: impl FnMut() -> bool,
        turn: Duration,
    ) {
        match self.mode {
            WaitMode::Busy => std::hint::spin_loop(),
            WaitMode::Event => idle(WaitMode::Event, listener, turn),
            WaitMode::Anticipate => self.anticipate(listener, &mut has_sample, turn),
        }
    }

    fn anticipate(
        &mut self,
        listener: &Listener<ipc::Service>,
        has_sample: &mut dyn FnMut() -> bool,
        turn: Duration,
    ) {
        let start = crate::mono_ns();
        let turn_ns = turn.as_nanos() as u64;
        let Some((due, p)) = self.schedule.due() else {
            return event_wait(listener, has_sample, turn_ns);
        };
        if !self.slack_set {
            // A thread under normal scheduling has 50 µs of timer slack by default: every
            // wake would come up to 50 µs late. (SCHED_FIFO threads have none.)
            // SAFETY: prctl on the calling thread, integer arguments only.
            unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong) };
            self.slack_set = true;
        }
        if start.saturating_sub(self.budget_start_ns) >= 1_000_000_000 {
            self.budget_start_ns = start;
            self.polled_ns = 0;
        }
        self.stats.margin_ns = self.margin_ns(p);
        self.stats.window_ns = self.window_ns(p);
        let wake = due.saturating_sub(self.stats.margin_ns);
        if wake > start + MIN_SLEEP_NS {
            let target = wake.min(start + turn_ns);
            sleep_until_ns(target);
            let woke = crate::mono_ns();
            self.timer_late.add(woke.saturating_sub(target), woke);
            if target < wake {
                // The turn is over before the sample is due: the loop's bookkeeping first.
                return;
            }
            self.stats.anticipated += 1;
        }
        if has_sample() {
            if wake > start + MIN_SLEEP_NS {
                self.stats.late_wakes += 1;
            }
            return;
        }
        let deadline = due + self.stats.window_ns;
        if self.polled_ns < POLL_BUDGET_NS {
            let t0 = crate::mono_ns();
            let mut now = t0;
            let found = loop {
                if has_sample() {
                    break true;
                }
                now = crate::mono_ns();
                if now >= deadline {
                    break false;
                }
                std::hint::spin_loop();
            };
            self.polled_ns += now.saturating_sub(t0);
            if found {
                self.stats.caught += 1;
                return;
            }
        } else {
            self.stats.budget_spent += 1;
        }
        self.stats.fallbacks += 1;
        let spent = crate::mono_ns().saturating_sub(start);
        event_wait(listener, has_sample, turn_ns.saturating_sub(spent));
    }
}

/// The event wake-up after a spell without it: the wake-ups left pending while the wait
/// anticipated are consumed first, so that the one this wait sleeps on is news (the
/// publisher stamps a sample before it notifies, so a sample that came meanwhile is seen by
/// `has_sample`).
fn event_wait(listener: &Listener<ipc::Service>, has_sample: &mut dyn FnMut() -> bool, ns: u64) {
    let _ = listener.try_wait(|_| {});
    if has_sample() || ns == 0 {
        return;
    }
    let t0 = crate::mono_ns();
    // A ppoll that fails at once (the socket gone) would make a SCHED_FIFO loop spin: the
    // rest is slept out, as `idle` does.
    if !wait_wakeup(listener, Duration::from_nanos(ns)) {
        let spent = crate::mono_ns().saturating_sub(t0);
        if spent < ns / 2 {
            std::thread::sleep(Duration::from_nanos(ns - spent));
        }
    }
}

/// Sleeps until CLOCK_MONOTONIC reaches `t_ns` (absolute: a wake-up late by the
/// scheduler is not carried into the next one).
fn sleep_until_ns(t_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (t_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (t_ns % 1_000_000_000) as libc::c_long,
    };
    // SAFETY: a valid timespec; no remainder is asked for (absolute sleeps need none).
    unsafe {
        libc::clock_nanosleep(
            libc::CLOCK_MONOTONIC,
            libc::TIMER_ABSTIME,
            &ts,
            std::ptr::null_mut(),
        );
    }
}
