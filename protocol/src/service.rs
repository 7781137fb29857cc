//! Service names and settings for one rig, and the iceoryx2 node every process creates.
//!
//! Each payload type is bound to exactly one service suffix and one set of settings through
//! the [`Topic`] trait, so whichever process opens a service first creates it with the same
//! settings every other process asks for: an opener and a creator can never disagree.

use core::fmt;
use core::time::Duration;
use std::path::PathBuf;

use iceoryx2::port::event_id::EventId;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe, request_response};

use crate::payload::{
    AccelSample, CoilCommand, ControlRequest, ControlResponse, DaqStatus, Event, RigStatus,
    SimTruth, Telemetry,
};

/// Errors of node and service creation.
#[derive(Debug, thiserror::Error)]
pub enum ProtocolError {
    #[error(
        "invalid rig name {name:?}: use 1 to {max} characters from A-Z, a-z, 0-9, '_' and '-'",
        max = RigName::MAX_LEN
    )]
    InvalidRigName { name: String },
    #[error("invalid iceoryx2 prefix {prefix:?}: {reason}")]
    InvalidPrefix { prefix: String, reason: String },
    #[error("cannot create the iceoryx2 node {node:?} for rig {rig:?}: {reason}")]
    Node {
        rig: String,
        node: String,
        reason: String,
    },
    #[error("cannot open service {service:?}: {reason}")]
    Service { service: String, reason: String },
    #[error("rigd is not running on rig {rig:?} (no {service} service; start `rigd --rig {rig}`)")]
    NotRunning { rig: String, service: String },
    #[error(
        "cannot publish {service}: {reason}. Another sample source (plant-sim or rig-daq) is \
         already running for rig {rig:?}; a rig has exactly one sample source"
    )]
    SourceTaken {
        rig: String,
        service: String,
        reason: String,
    },
}

/// A validated rig name: the first part of every service name and of the iceoryx2 prefix.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct RigName(String);

impl RigName {
    /// Longest accepted rig name (the prefix and service names must stay well inside
    /// iceoryx2's file-name limits).
    pub const MAX_LEN: usize = 40;

    pub fn new(name: &str) -> Result<Self, ProtocolError> {
        let ok = !name.is_empty()
            && name.len() <= Self::MAX_LEN
            && name
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
        if ok {
            Ok(Self(name.to_owned()))
        } else {
            Err(ProtocolError::InvalidRigName {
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

/// A payload type bound to its service: suffix and settings are defined here once.
pub trait Topic: fmt::Debug + Copy + ZeroCopySend + 'static {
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
pub const WAKEUP_DATA: EventId = EventId::new(1);
/// Event id a listener receives when a notifier's node died (peer crashed).
pub const WAKEUP_PEER_DIED: EventId = EventId::new(2);

/// Options for [`create_node`].
#[derive(Debug, Clone)]
pub struct NodeOptions {
    /// iceoryx2 node name, e.g. `rigd` or `plant-sim`.
    pub node_name: String,
}

/// An iceoryx2 node of one rig, with its resolved prefix.
pub struct RigNode {
    pub rig: RigName,
    pub node: Node<ipc::Service>,
    prefix: String,
}

impl RigNode {
    pub fn prefix(&self) -> &str {
        &self.prefix
    }
}

/// The iceoryx2 configuration for a rig: `Config::default()` (no config-file search, so a
/// stray `config/iceoryx2.toml` in the working directory cannot change behaviour) with the
/// rig's prefix, so rigs and parallel tests never share resources.
pub fn rig_config(rig: &RigName) -> Result<Config, ProtocolError> {
    let prefix = rig.iceoryx2_prefix();
    let mut config = Config::default();
    config.global.prefix =
        FileName::new(prefix.as_bytes()).map_err(|e| ProtocolError::InvalidPrefix {
            prefix: prefix.clone(),
            reason: format!("{e:?}"),
        })?;
    Ok(config)
}

/// Creates the node of one process of `rig`.
///
/// Signal handling is disabled: iceoryx2 must not install its own SIGINT/SIGTERM handlers,
/// which would replace the `ctrlc` handler that commands the safe coil state. Dead nodes of
/// crashed processes of this rig are removed when the node is created (iceoryx2's
/// `cleanup_dead_nodes_on_creation`), and once more explicitly so that a crashed rigd's coil
/// publisher slot is free before anyone opens the coil service.
pub fn create_node(rig: &RigName, options: &NodeOptions) -> Result<RigNode, ProtocolError> {
    let config = rig_config(rig)?;
    let err = |reason: String| ProtocolError::Node {
        rig: rig.to_string(),
        node: options.node_name.clone(),
        reason,
    };
    let name = NodeName::new(&options.node_name).map_err(|e| err(format!("{e:?}")))?;
    let node = NodeBuilder::new()
        .name(&name)
        .config(&config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| err(format!("{e:?}")))?;
    let _ = node.try_cleanup_dead_nodes();
    Ok(RigNode {
        rig: rig.clone(),
        node,
        prefix: rig.iceoryx2_prefix(),
    })
}

fn service_name(full: &str) -> Result<ServiceName, ProtocolError> {
    ServiceName::new(full).map_err(|e| ProtocolError::Service {
        service: full.to_owned(),
        reason: format!("{e:?}"),
    })
}

/// Opens (or creates) the publish-subscribe service of topic `T` on `rig`.
pub fn open_topic<T: Topic>(
    node: &RigNode,
) -> Result<publish_subscribe::PortFactory<ipc::Service, T, ()>, ProtocolError> {
    let full = node.rig.service(T::SUFFIX);
    let s = T::SETTINGS;
    node.node
        .service_builder(&service_name(&full)?)
        .publish_subscribe::<T>()
        .max_publishers(s.max_publishers)
        .max_subscribers(s.max_subscribers)
        .max_nodes(s.max_nodes)
        .subscriber_max_buffer_size(s.subscriber_max_buffer_size)
        .subscriber_max_borrowed_samples(s.subscriber_max_borrowed_samples)
        .history_size(s.history_size)
        .enable_safe_overflow(s.safe_overflow)
        .open_or_create()
        .map_err(|e| ProtocolError::Service {
            service: full,
            reason: format!("{e:?}"),
        })
}

/// The publisher of `<rig>/accel`. `max_publishers` is 1, so a second sample source fails
/// here with [`ProtocolError::SourceTaken`]: two sources would interleave their samples.
pub fn create_source_publisher(
    node: &RigNode,
) -> Result<iceoryx2::port::publisher::Publisher<ipc::Service, AccelSample, ()>, ProtocolError> {
    open_topic::<AccelSample>(node)?
        .publisher_builder()
        .create()
        .map_err(|e| ProtocolError::SourceTaken {
            rig: node.rig.to_string(),
            service: node.rig.service(AccelSample::SUFFIX),
            reason: format!("{e:?}"),
        })
}

/// Opens (or creates) the wake-up event service that accompanies topic `T`.
pub fn open_wakeup<T: Topic>(
    node: &RigNode,
) -> Result<event::PortFactory<ipc::Service>, ProtocolError> {
    let full = wakeup_service_name::<T>(&node.rig);
    node.node
        .service_builder(&service_name(&full)?)
        .event()
        .max_notifiers(8)
        .max_listeners(8)
        .max_nodes(16)
        .notifier_dead_event(WAKEUP_PEER_DIED)
        .open_or_create()
        .map_err(|e| ProtocolError::Service {
            service: format!("{full} (event)"),
            reason: format!("{e:?}"),
        })
}

/// Waits up to `timeout` for a wake-up on `listener` and consumes the pending ones; true if
/// one came. Unlike `Listener::timed_wait`, whose timeout becomes the socket's SO_RCVTIMEO
/// (kernel jiffies: a 95 µs wait lasts up to a tick, 1-4 ms, and under 1 µs it rounds to 0,
/// which blocks for ever), this sleeps in `ppoll` on the listener's descriptor, on a
/// high-resolution timer.
pub fn wait_wakeup(
    listener: &iceoryx2::port::listener::Listener<ipc::Service>,
    timeout: Duration,
) -> bool {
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

/// The `<rig>/control` service with its settings, ready to open or create.
fn control_builder(
    node: &RigNode,
    full: &str,
) -> Result<
    iceoryx2::service::builder::request_response::Builder<
        ControlRequest,
        (),
        ControlResponse,
        (),
        ipc::Service,
    >,
    ProtocolError,
> {
    Ok(node
        .node
        .service_builder(&service_name(full)?)
        .request_response::<ControlRequest, ControlResponse>()
        .max_servers(1)
        .max_clients(8)
        .max_nodes(16)
        .max_active_requests_per_client(CONTROL_MAX_ACTIVE_REQUESTS)
        .max_response_buffer_size(4))
}

type ControlService =
    request_response::PortFactory<ipc::Service, ControlRequest, (), ControlResponse, ()>;

/// Opens (or creates) the `<rig>/control` request-response service.
pub fn open_control(node: &RigNode) -> Result<ControlService, ProtocolError> {
    let full = node.rig.service(CONTROL_SUFFIX);
    control_builder(node, &full)?
        .open_or_create()
        .map_err(|e| ProtocolError::Service {
            service: full,
            reason: format!("{e:?}"),
        })
}

/// Opens the `<rig>/control` service only if it exists (a client must not create it):
/// [`ProtocolError::NotRunning`] when no rigd has created it.
pub fn open_control_existing(node: &RigNode) -> Result<ControlService, ProtocolError> {
    use iceoryx2::service::builder::request_response::RequestResponseOpenError;
    let full = node.rig.service(CONTROL_SUFFIX);
    control_builder(node, &full)?.open().map_err(|e| match e {
        RequestResponseOpenError::DoesNotExist => ProtocolError::NotRunning {
            rig: node.rig.to_string(),
            service: full.clone(),
        },
        e => ProtocolError::Service {
            service: full.clone(),
            reason: format!("{e:?}"),
        },
    })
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

/// One iceoryx2 node of a rig, as `Node::list` reports it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RigNodeInfo {
    /// The node's name (`rigd`, `plant-sim`, `rig-daq`, `rigctl-...`), or `?`.
    pub name: String,
    pub pid: Option<u32>,
    /// Alive (its process holds the node's lock); otherwise dead or inaccessible.
    pub alive: bool,
}

/// The nodes of `rig`; with `remove_dead`, the stale resources of dead ones are removed on
/// the way (what a crashed process left behind).
pub fn rig_nodes(rig: &RigName, remove_dead: bool) -> Result<Vec<RigNodeInfo>, ProtocolError> {
    use iceoryx2::node::{NodeState, NodeView};
    let config = rig_config(rig)?;
    let mut nodes = Vec::new();
    let info = |id: &iceoryx2::identifiers::UniqueNodeId,
                details: &Option<iceoryx2::node::NodeDetails>,
                alive: bool| RigNodeInfo {
        name: details
            .as_ref()
            .map_or("?".to_string(), |d| d.name().to_string()),
        pid: id.pid::<ipc::Service>().ok().map(|p| p.value() as u32),
        alive,
    };
    Node::<ipc::Service>::list(&config, |state| {
        match state {
            NodeState::Alive(v) => nodes.push(info(v.id(), v.details(), true)),
            NodeState::Dead(v) => {
                nodes.push(info(v.id(), v.details(), false));
                if remove_dead {
                    let _ = v.try_remove_stale_resources();
                }
            }
            NodeState::Inaccessible(id) | NodeState::Undefined(id) => nodes.push(RigNodeInfo {
                name: "?".into(),
                pid: id.pid::<ipc::Service>().ok().map(|p| p.value() as u32),
                alive: false,
            }),
        }
        CallbackProgression::Continue
    })
    .map_err(|e| ProtocolError::Node {
        rig: rig.to_string(),
        node: "list".into(),
        reason: format!("{e:?}"),
    })?;
    Ok(nodes)
}

/// Removes every shared-memory segment and iceoryx2 file of `prefix`.
///
/// For tests and for `rigctl clean` after every process of the rig has stopped:
/// iceoryx2 leaves a small global management segment per prefix behind even after a clean
/// exit, and a crashed process leaves its segments until the next node of the same prefix
/// starts. Both the `/dev/shm` segments and the `/tmp/iceoryx2` files are removed together
/// (removing only one half corrupts the service on reuse).
pub fn remove_prefix_resources(prefix: &str) -> std::io::Result<usize> {
    let mut removed = 0;
    let roots = [
        PathBuf::from("/dev/shm"),
        PathBuf::from("/tmp/iceoryx2"),
        PathBuf::from("/tmp/iceoryx2/services"),
        PathBuf::from("/tmp/iceoryx2/nodes"),
    ];
    for root in roots {
        let Ok(entries) = std::fs::read_dir(&root) else {
            continue;
        };
        for entry in entries.flatten() {
            let name = entry.file_name();
            if !name.to_string_lossy().starts_with(prefix) {
                continue;
            }
            let path = entry.path();
            let result = if path.is_dir() {
                std::fs::remove_dir_all(&path)
            } else {
                std::fs::remove_file(&path)
            };
            if result.is_ok() {
                removed += 1;
            }
        }
    }
    Ok(removed)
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

    #[test]
    fn second_coil_publisher_is_refused_and_resources_are_removed() {
        let rig = RigName::new(&format!("unit_{}", std::process::id())).unwrap();
        let opts = NodeOptions {
            node_name: "unit".into(),
        };
        {
            let a = create_node(&rig, &opts).unwrap();
            let b = create_node(&rig, &opts).unwrap();
            let sa = open_topic::<CoilCommand>(&a).unwrap();
            let sb = open_topic::<CoilCommand>(&b).unwrap();
            let _pa = sa.publisher_builder().create().unwrap();
            assert!(sb.publisher_builder().create().is_err());
            // A subscriber in the other node sees what the publisher sends.
            let sub = sb.subscriber_builder().create().unwrap();
            let cmd = CoilCommand {
                seq: 7,
                answers_seq: 6,
                state: 1,
                ..Default::default()
            };
            _pa.send_copy(cmd).unwrap();
            let got = sub.receive().unwrap().expect("sample");
            assert_eq!(*got, cmd);
        }
        remove_prefix_resources(&rig.iceoryx2_prefix()).unwrap();
        let left: Vec<_> = std::fs::read_dir("/dev/shm")
            .unwrap()
            .flatten()
            .filter(|e| {
                e.file_name()
                    .to_string_lossy()
                    .starts_with(&rig.iceoryx2_prefix())
            })
            .collect();
        assert!(left.is_empty(), "{left:?}");
    }
}
