//! The iceoryx2 node every process creates, and the services of a rig opened with the
//! contract's names and settings (`rig_protocol::service`).

use std::path::PathBuf;

use iceoryx2::port::event_id::EventId;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe, request_response};
use rig_protocol::service::{
    CONTROL_MAX_ACTIVE_REQUESTS, CONTROL_MAX_CLIENTS, CONTROL_MAX_NODES, CONTROL_MAX_SERVERS,
    CONTROL_RESPONSE_BUFFER, CONTROL_SUFFIX, InvalidRigName, RigName, Topic, WAKEUP_DATA_ID,
    WAKEUP_MAX_LISTENERS, WAKEUP_MAX_NODES, WAKEUP_MAX_NOTIFIERS, WAKEUP_PEER_DIED_ID,
    wakeup_service_name,
};
use rig_protocol::{AccelSample, ControlRequest, ControlResponse};

/// Errors of node and service creation.
#[derive(Debug, thiserror::Error)]
pub enum ProtocolError {
    #[error(transparent)]
    InvalidRigName(#[from] InvalidRigName),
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

/// Event id notified after a sample was sent on a topic's wake-up service.
pub const WAKEUP_DATA: EventId = EventId::new(WAKEUP_DATA_ID);
/// Event id a listener receives when a notifier's node died (peer crashed).
pub const WAKEUP_PEER_DIED: EventId = EventId::new(WAKEUP_PEER_DIED_ID);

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
        .max_notifiers(WAKEUP_MAX_NOTIFIERS)
        .max_listeners(WAKEUP_MAX_LISTENERS)
        .max_nodes(WAKEUP_MAX_NODES)
        .notifier_dead_event(WAKEUP_PEER_DIED)
        .open_or_create()
        .map_err(|e| ProtocolError::Service {
            service: format!("{full} (event)"),
            reason: format!("{e:?}"),
        })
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
        .max_servers(CONTROL_MAX_SERVERS)
        .max_clients(CONTROL_MAX_CLIENTS)
        .max_nodes(CONTROL_MAX_NODES)
        .max_active_requests_per_client(CONTROL_MAX_ACTIVE_REQUESTS)
        .max_response_buffer_size(CONTROL_RESPONSE_BUFFER))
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

    use rig_protocol::CoilCommand;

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
