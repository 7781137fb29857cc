//! The contract between the rig's processes.
//!
//! - [`payload`]: the `#[repr(C)]` payloads of every shared-memory service;
//! - [`service`]: service names and settings of a rig, node creation, cleanup;
//! - [`wire`]: the serial wire format between a DAQ board and the host (encode/decode only);
//! - [`freeze`]: the freeze witness, which tells the machine's pauses from a process's;
//! - [`lifecycle`]: open the ports, report ready, run, end in the safe state (every process).
//!
//! Byte layouts and the wire format are documented in `protocol/PROTOCOL.md`.

pub mod freeze;
pub mod lifecycle;
pub mod payload;
pub mod realtime;
pub mod service;
pub mod wire;

pub use payload::*;
pub use service::{
    NodeOptions, ProtocolError, PubSubSettings, RigName, RigNode, RigNodeInfo, Topic, create_node,
    create_source_publisher, open_control, open_control_existing, open_topic, open_wakeup,
    remove_prefix_resources, rig_nodes,
};

/// CLOCK_MONOTONIC now, ns. The same clock in every process on the machine, so a publish
/// stamp from one process can be compared with a receive time in another (latency only).
pub fn mono_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: ts is a valid timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe {
        libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts);
    }
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// `eprintln!` that cannot panic: a process whose terminal went away (ssh dropped, tmux
/// killed) must still shut down cleanly, and `eprintln!` panics on EIO.
#[macro_export]
macro_rules! say {
    ($($arg:tt)*) => {{
        use ::std::io::Write as _;
        let _ = ::std::writeln!(::std::io::stderr(), $($arg)*);
    }};
}
