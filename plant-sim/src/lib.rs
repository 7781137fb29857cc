//! plant-sim as a library: the simulator process's parts (scenario, sample source, iceoryx2
//! transport, summary) and the model-study sweeps, so that `rigd demo` can embed the
//! simulated rig and tests can drive it.

pub mod board;
pub mod chapter6;
pub mod closed_loop;
pub mod ipc;
pub mod scenario;
pub mod sensor_faults;
pub mod shard;
pub mod sim;
pub mod summary;
pub mod sweep;
pub mod transmissibility;
