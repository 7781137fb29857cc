//! Service names and settings for one rig, as data: what every process agrees on before any
//! of them opens a port (the ports themselves are `rig-runtime`'s).
//!
//! Each payload type is bound to exactly one service suffix and one set of settings through
//! the [`Topic`] trait, so whichever process opens a service first creates it with the same
//! settings every other process asks for: an opener and a creator can never disagree.

use core::fmt;

use crate::payload::{
    AccelSample, CoilCommand, DaqStatus, Event, RigStatus, SeedFrame, SimTruth, SnapshotFrame,
    Telemetry,
};

/// A rig name that cannot name services.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "invalid rig name {name:?}: use 1 to {max} characters from A-Z, a-z, 0-9, '_' and '-'",
    max = RigName::MAX_LEN
)]
pub struct InvalidRigName {
    pub name: String,
}

/// A validated rig name: the first part of every service name and of the iceoryx2 prefix.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct RigName(String);

impl RigName {
    /// Longest accepted rig name (the prefix and service names must stay well inside
    /// iceoryx2's file-name limits).
    pub const MAX_LEN: usize = 40;

    pub fn new(name: &str) -> Result<Self, InvalidRigName> {
        let ok = !name.is_empty()
            && name.len() <= Self::MAX_LEN
            && name
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
        if ok {
            Ok(Self(name.to_owned()))
        } else {
            Err(InvalidRigName {
                name: name.to_owned(),
            })
        }
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }

    /// `<rig>/<suffix>`.
    pub fn service(&self, suffix: &str) -> String {
        format!("{}/{}", self.0, suffix)
    }

    /// The iceoryx2 prefix of this rig's shared-memory and file resources: `rig_<name>_`,
    /// unless the environment variable [`PREFIX_ENV`] overrides it.
    pub fn iceoryx2_prefix(&self) -> String {
        match std::env::var(PREFIX_ENV) {
            Ok(p) if !p.is_empty() => p,
            _ => format!("rig_{}_", self.0),
        }
    }
}

impl fmt::Display for RigName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

/// Environment variable that overrides the iceoryx2 prefix derived from the rig name. Every
/// process of one rig must see the same value.
pub const PREFIX_ENV: &str = "RIG_IOX2_PREFIX";

/// Settings of a publish-subscribe service. The creator uses them as given; an opener asks for
/// them as minimum requirements, which the creator's identical values always meet.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PubSubSettings {
    pub max_publishers: usize,
    pub max_subscribers: usize,
    pub max_nodes: usize,
    /// Largest buffer a subscriber may request (samples).
    pub subscriber_max_buffer_size: usize,
    pub subscriber_max_borrowed_samples: usize,
    /// Samples kept for late subscribers.
    pub history_size: usize,
    /// true: a full subscriber buffer drops its oldest sample (the publisher never blocks).
    pub safe_overflow: bool,
}

/// What a payload must be to travel in shared memory: iceoryx2's `ZeroCopySend` with the
/// `zero-copy` feature (the runtime's build), nothing without it (the pure libraries, which
/// only fill and read payloads).
#[cfg(feature = "zero-copy")]
pub trait Shareable: iceoryx2::prelude::ZeroCopySend {}
#[cfg(feature = "zero-copy")]
impl<T: iceoryx2::prelude::ZeroCopySend> Shareable for T {}
/// What a payload must be to travel in shared memory (nothing without `zero-copy`).
#[cfg(not(feature = "zero-copy"))]
pub trait Shareable {}
#[cfg(not(feature = "zero-copy"))]
impl<T> Shareable for T {}

/// A payload type bound to its service: suffix and settings are defined here once.
pub trait Topic: fmt::Debug + Copy + Shareable + 'static {
    /// Service suffix: the service is `<rig>/<SUFFIX>`.
    const SUFFIX: &'static str;
    const SETTINGS: PubSubSettings;
}

/// Subscriber buffer rigd requests on `<rig>/accel`: 0.4 s at 10 kHz. A controller that
/// stood still (descheduled, or on a virtual CPU the host stopped for ~100 ms) finds every
/// sample of the pause still queued: it skips those too old to act on, as events, and loses
/// none (at 1024, a 100 ms freeze of the VM overflowed the queue by 1-20 %).
pub const ACCEL_BUFFER: usize = 4096;
/// Subscriber buffer of recorders on the 10 kHz streams: 0.8 s at 10 kHz.
pub const RECORDER_BUFFER: usize = 8192;

impl Topic for AccelSample {
    const SUFFIX: &'static str = "accel";
    const SETTINGS: PubSubSettings = PubSubSettings {
        // One source per rig: a second plant-sim or rig-daq on the same rig is refused.
        max_publishers: 1,
        max_subscribers: 8,
        max_nodes: 16,
        subscriber_max_buffer_size: RECORDER_BUFFER,
        subscriber_max_borrowed_samples: 4,
        history_size: 0,
        safe_overflow: true,
    };
}

impl Topic for CoilCommand {
    const SUFFIX: &'static str = "coil";
    const SETTINGS: PubSubSettings = PubSubSettings {
        // Exactly one process may drive the coils.
        max_publishers: 1,
        max_subscribers: 8,
        max_nodes: 16,
        subscriber_max_buffer_size: RECORDER_BUFFER,
        subscriber_max_borrowed_samples: 4,
        history_size: 0,
        safe_overflow: true,
    };
}

impl Topic for Telemetry {
    const SUFFIX: &'static str = "telemetry";
    const SETTINGS: PubSubSettings = PubSubSettings {
        max_publishers: 1,
        max_subscribers: 8,
        max_nodes: 16,
        subscriber_max_buffer_size: RECORDER_BUFFER,
        subscriber_max_borrowed_samples: 4,
        history_size: 0,
        safe_overflow: true,
    };
}

impl Topic for Event {
    const SUFFIX: &'static str = "events";
    const SETTINGS: PubSubSettings = PubSubSettings {
        max_publishers: 1,
        max_subscribers: 8,
        max_nodes: 16,
        subscriber_max_buffer_size: 1024,
        subscriber_max_borrowed_samples: 4,
        // `rigctl events` shows recent history to a client that connects late.
        history_size: 128,
        safe_overflow: true,
    };
}

impl Topic for RigStatus {
    const SUFFIX: &'static str = "status";
    const SETTINGS: PubSubSettings = PubSubSettings {
        max_publishers: 1,
        max_subscribers: 8,
        max_nodes: 16,
        subscriber_max_buffer_size: 16,
        subscriber_max_borrowed_samples: 2,
        history_size: 1,
        safe_overflow: true,
    };
}

impl Topic for SimTruth {
    const SUFFIX: &'static str = "truth";
    const SETTINGS: PubSubSettings = PubSubSettings {
        max_publishers: 1,
        max_subscribers: 8,
        max_nodes: 16,
        subscriber_max_buffer_size: RECORDER_BUFFER,
        subscriber_max_borrowed_samples: 4,
        history_size: 0,
        safe_overflow: true,
    };
}

impl Topic for DaqStatus {
    const SUFFIX: &'static str = "daq_status";
    const SETTINGS: PubSubSettings = PubSubSettings {
        max_publishers: 1,
        max_subscribers: 8,
        max_nodes: 16,
        subscriber_max_buffer_size: 16,
        subscriber_max_borrowed_samples: 2,
        history_size: 1,
        safe_overflow: true,
    };
}

impl Topic for SnapshotFrame {
    const SUFFIX: &'static str = "snapshot";
    const SETTINGS: PubSubSettings = PubSubSettings {
        max_publishers: 1,
        max_subscribers: 8,
        max_nodes: 16,
        // 10 Hz: a recorder that polls at 50 Hz never needs more than a few.
        subscriber_max_buffer_size: 16,
        subscriber_max_borrowed_samples: 2,
        // A subscriber that connects late (a recorder, a replay asking for the
        // configuration) gets the last one at once.
        history_size: 1,
        safe_overflow: true,
    };
}

impl Topic for SeedFrame {
    const SUFFIX: &'static str = "seed";
    const SETTINGS: PubSubSettings = PubSubSettings {
        max_publishers: 1,
        max_subscribers: 2,
        max_nodes: 8,
        subscriber_max_buffer_size: 2,
        subscriber_max_borrowed_samples: 1,
        // rigd's server takes the seed published before the request that names it.
        history_size: 1,
        safe_overflow: true,
    };
}

/// Suffix of the request-response service.
pub const CONTROL_SUFFIX: &str = "control";
/// Requests a client may have in flight.
pub const CONTROL_MAX_ACTIVE_REQUESTS: usize = 4;

/// Event service (same name as the pub-sub service) that wakes a waiting reader.
///
/// A subscriber cannot be attached to a WaitSet by itself in iceoryx2 0.10, so every
/// publisher that has event-mode readers notifies this service after `send()`.
pub fn wakeup_service_name<T: Topic>(rig: &RigName) -> String {
    rig.service(T::SUFFIX)
}

/// Event id notified after a sample was sent on a topic's wake-up service.
pub const WAKEUP_DATA_ID: usize = 1;
/// Event id a listener receives when a notifier's node died (peer crashed).
pub const WAKEUP_PEER_DIED_ID: usize = 2;
/// Notifiers, listeners and nodes of a wake-up event service.
pub const WAKEUP_MAX_NOTIFIERS: usize = 8;
pub const WAKEUP_MAX_LISTENERS: usize = 8;
pub const WAKEUP_MAX_NODES: usize = 16;

/// Settings of the `<rig>/control` request-response service: one server (rigd), up to 8
/// clients on 16 nodes, [`CONTROL_MAX_ACTIVE_REQUESTS`] in flight per client, 4 responses
/// buffered.
pub const CONTROL_MAX_SERVERS: usize = 1;
pub const CONTROL_MAX_CLIENTS: usize = 8;
pub const CONTROL_MAX_NODES: usize = 16;
pub const CONTROL_RESPONSE_BUFFER: usize = 4;

/// How a reader waits for the next sample on a service (`timing.wait`): the setting every
/// waiting loop takes (rigd's control thread, plant-sim's lock-step, rigctl's qualification).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "arbitrary", derive(arbitrary::Arbitrary))]
pub enum WaitMode {
    /// Spin (lowest latency, a whole core).
    Busy,
    /// Sleep until the publisher's wake-up (the default).
    Event,
    /// Learn the source's period and phase from the arrivals, sleep on a timer until a margin
    /// before the next sample is due, poll for it for a bounded time, and fall back to the
    /// wake-up when it does not come (`rig_runtime::wait::Waiter`). A loop without a periodic
    /// source to learn (plant-sim's lock-step, a replay) waits as `Event` does.
    Anticipate,
}

impl WaitMode {
    /// `busy`, `event` or `anticipate` (the TOML and command-line spelling).
    pub fn as_str(self) -> &'static str {
        match self {
            WaitMode::Busy => "busy",
            WaitMode::Event => "event",
            WaitMode::Anticipate => "anticipate",
        }
    }

    pub fn parse(text: &str) -> Option<Self> {
        match text {
            "busy" => Some(WaitMode::Busy),
            "event" => Some(WaitMode::Event),
            "anticipate" => Some(WaitMode::Anticipate),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rig_names_are_validated() {
        assert!(RigName::new("rig").is_ok());
        assert!(RigName::new("test_e2e-01").is_ok());
        assert!(RigName::new("").is_err());
        assert!(RigName::new("a/b").is_err());
        assert!(RigName::new("rig name").is_err());
        assert!(RigName::new(&"x".repeat(41)).is_err());
        let msg = RigName::new("a b").unwrap_err().to_string();
        assert!(msg.contains("\"a b\""), "{msg}");
    }

    #[test]
    fn service_names_start_with_the_rig() {
        let rig = RigName::new("bench3").unwrap();
        assert_eq!(rig.service(AccelSample::SUFFIX), "bench3/accel");
        assert_eq!(rig.service(CoilCommand::SUFFIX), "bench3/coil");
        assert_eq!(rig.service(CONTROL_SUFFIX), "bench3/control");
    }

    // Checked at compile time: only one process may drive the coils, and a late `rigctl
    // events` must see recent history.
    const _: () = assert!(CoilCommand::SETTINGS.max_publishers == 1);
    const _: () = assert!(Event::SETTINGS.history_size > 0);
}
