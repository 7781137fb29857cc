//! The runtime every rig process shares, on the contract of `rig-protocol`:
//!
//! - [`node`]: the iceoryx2 node of a process, the rig's services opened with the contract's
//!   names and settings, the rig's nodes, cleanup;
//! - [`lifecycle`]: open the ports, report ready, run, end in the safe state;
//! - [`wait`]: the one idle wait, set by the one [`WaitMode`];
//! - [`realtime`]: CPU pinning, SCHED_FIFO, mlockall, reported step by step;
//! - [`freeze`]: the freeze witness, which tells the machine's pauses from a process's;
//! - [`clock`], [`log`], [`config`]: the clock, the log and configuration loading with the
//!   command line's overrides;
//! - [`say!`]: `eprintln!` that cannot panic.
//!
//! docs/architecture.md describes the processes, threads and services built on it.

pub mod anticipate;
pub mod clock;
pub mod config;
pub mod freeze;
pub mod lifecycle;
pub mod log;
pub mod node;
pub mod realtime;
pub mod wait;

pub use clock::mono_ns;
pub use node::{
    NodeOptions, ProtocolError, RigNode, RigNodeInfo, WAKEUP_DATA, WAKEUP_PEER_DIED, create_node,
    create_source_publisher, open_control, open_control_existing, open_topic, open_wakeup,
    remove_prefix_resources, rig_nodes,
};
pub use rig_protocol::WaitMode;
pub use wait::{wait_until, wait_wakeup};

/// `eprintln!` that cannot panic: a process whose terminal went away (ssh dropped, tmux
/// killed) must still shut down cleanly, and `eprintln!` panics on EIO.
#[macro_export]
macro_rules! say {
    ($($arg:tt)*) => {{
        use ::std::io::Write as _;
        let _ = ::std::writeln!(::std::io::stderr(), $($arg)*);
    }};
}

#[cfg(test)]
mod payload_names {
    use iceoryx2::prelude::ZeroCopySend;
    use rig_protocol::*;

    #[test]
    fn type_names_are_versioned() {
        // SAFETY: type_name() only returns a static string.
        let names = unsafe {
            [
                AccelSample::type_name(),
                CoilCommand::type_name(),
                Telemetry::type_name(),
                Event::type_name(),
                RigStatus::type_name(),
                ControlRequest::type_name(),
                ControlResponse::type_name(),
                SimTruth::type_name(),
                DaqStatus::type_name(),
                SnapshotFrame::type_name(),
                SeedFrame::type_name(),
            ]
        };
        for name in names {
            assert!(name.starts_with("rig."), "{name}");
            assert!(
                name.ends_with(&format!(".v{PROTOCOL_VERSION}")),
                "{name} does not carry protocol version {PROTOCOL_VERSION}"
            );
        }
    }

    #[test]
    fn protocol_md_documents_every_payload() {
        // The layout tables of PROTOCOL.md part 1 name each payload with its type name and
        // size; a layout change must update them.
        let doc = include_str!("../../PROTOCOL.md");
        // SAFETY: type_name() only returns a static string.
        let cases = unsafe {
            [
                (AccelSample::type_name(), size_of::<AccelSample>()),
                (CoilCommand::type_name(), size_of::<CoilCommand>()),
                (Telemetry::type_name(), size_of::<Telemetry>()),
                (Event::type_name(), size_of::<Event>()),
                (RigStatus::type_name(), size_of::<RigStatus>()),
                (ControlRequest::type_name(), size_of::<ControlRequest>()),
                (ControlResponse::type_name(), size_of::<ControlResponse>()),
                (SimTruth::type_name(), size_of::<SimTruth>()),
                (DaqStatus::type_name(), size_of::<DaqStatus>()),
                (SnapshotFrame::type_name(), size_of::<SnapshotFrame>()),
                (SeedFrame::type_name(), size_of::<SeedFrame>()),
            ]
        };
        for (name, size) in cases {
            let needle = format!("type name `{name}`, {size} bytes");
            assert!(doc.contains(&needle), "PROTOCOL.md lacks {needle:?}");
        }
    }
}
