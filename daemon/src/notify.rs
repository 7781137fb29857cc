//! rigd under systemd (`Type=notify`, `WatchdogSec=`): READY=1 once the ports exist and the
//! real-time setup is done, WATCHDOG=1 only while the control loop makes progress, STATUS=
//! with the stage and the sample rate, STOPPING=1 on the way out. Outside systemd
//! (`NOTIFY_SOCKET` unset) every call is a no-op.
//!
//! The supervisor thread sends, never the control thread: a datagram is I/O, and the control
//! loop's progress is read from its heartbeat instead, so a stuck control thread stops the
//! pings and lets systemd's watchdog fire.

use std::time::{Duration, Instant};

use sd_notify::NotifyState;

/// The service manager's end of the notify protocol.
pub struct Notifier {
    enabled: bool,
    /// Half the watchdog interval (systemd's advice), if the unit has `WatchdogSec=`.
    ping_every: Option<Duration>,
    last_ping: Instant,
    last_status: Instant,
    status: String,
}

impl Notifier {
    /// Reads `NOTIFY_SOCKET` and `WATCHDOG_USEC` (and `WATCHDOG_PID`, which must be ours).
    pub fn from_env() -> Self {
        let enabled = std::env::var_os("NOTIFY_SOCKET").is_some();
        let ping_every = sd_notify::watchdog_enabled().map(|d| d / 2);
        Self {
            enabled,
            ping_every,
            last_ping: Instant::now(),
            last_status: Instant::now(),
            status: String::new(),
        }
    }

    /// Under a service manager (`NOTIFY_SOCKET` set).
    pub fn enabled(&self) -> bool {
        self.enabled
    }

    pub fn watchdog(&self) -> Option<Duration> {
        self.ping_every.map(|d| d * 2)
    }

    fn send(&self, states: &[NotifyState]) {
        if self.enabled
            && let Err(e) = sd_notify::notify(states)
        {
            tracing::warn!("cannot notify the service manager: {e}");
        }
    }

    /// The ports exist and the real-time setup is done.
    pub fn ready(&mut self, status: &str) {
        self.status = status.to_owned();
        self.send(&[NotifyState::Ready, NotifyState::Status(status)]);
        self.last_ping = Instant::now();
        self.last_status = Instant::now();
    }

    /// One supervision turn: pings the watchdog when due and the control loop made progress
    /// since the last turn; the status line when it changed (at most once a second).
    pub fn tick(&mut self, progress: bool, status: impl FnOnce() -> String) {
        if !self.enabled {
            return;
        }
        if progress
            && let Some(every) = self.ping_every
            && self.last_ping.elapsed() >= every
        {
            self.send(&[NotifyState::Watchdog]);
            self.last_ping = Instant::now();
        }
        if self.last_status.elapsed() >= Duration::from_secs(1) {
            self.last_status = Instant::now();
            let s = status();
            if s != self.status {
                self.send(&[NotifyState::Status(&s)]);
                self.status = s;
            }
        }
    }

    /// Shutdown has begun (the coils go to the safe state next).
    pub fn stopping(&self) {
        self.send(&[NotifyState::Stopping, NotifyState::Status("stopping")]);
    }
}
