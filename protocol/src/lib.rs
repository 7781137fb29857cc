//! The contract between the rig's processes: what they agree on, with no runtime in it.
//!
//! - [`payload`]: the `#[repr(C)]` payloads of every shared-memory service;
//! - [`service`]: service names and their settings, as data;
//! - [`wire`]: the serial wire format between a DAQ board and the host (encode/decode only).
//!
//! Nodes, ports, the lifecycle, real-time setup and clocks are `rig-runtime`'s; without the
//! `zero-copy` feature (iceoryx2's `ZeroCopySend` on the payloads) this crate needs neither
//! iceoryx2 nor libc, so the pure libraries of core/ build on it alone. Byte layouts and the
//! wire format are documented in `protocol/PROTOCOL.md`.

pub mod payload;
pub mod service;
pub mod wire;

pub use payload::*;
pub use service::{InvalidRigName, PubSubSettings, RigName, Topic, WaitMode};
