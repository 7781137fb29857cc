//! `[timing]`: the sample rate and the real-time options of the loop threads (applied by
//! the runtime, `rig_runtime::realtime::apply_timing`).

use rig_protocol::WaitMode;
use serde::{Deserialize, Serialize};

use super::ConfigError;
use super::check::word;
use super::check::{out_of_range, range};

/// Whether the control thread asks for its real-time options.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "arbitrary", derive(arbitrary::Arbitrary))]
#[serde(rename_all = "kebab-case")]
pub enum RealtimePolicy {
    /// Ask; where the system refuses, run on with normal scheduling and say so in the log
    /// and in `rigctl status` (the default: a PC without privileges still runs).
    Auto,
    /// Ask, and refuse to start when anything asked for is refused (a rig's control PC).
    Require,
    /// Ask for nothing (normal scheduling, memory not locked).
    Off,
}

/// Real-time options of the control thread.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "arbitrary", derive(arbitrary::Arbitrary))]
#[serde(deny_unknown_fields, default)]
pub struct TimingConfig {
    /// Expected sample rate, Hz (for buffers and the status; control uses sample time).
    pub rate_hz: f64,
    /// How the control thread waits for samples: anticipate (sleep on a timer until just
    /// before the next sample is due, then poll for it; the default), event (sleep on the
    /// source's wake-up) or busy (spin).
    #[serde(serialize_with = "word::write", deserialize_with = "word::wait")]
    pub wait: WaitMode,
    /// CPU to pin the control thread to (-1: no pinning).
    pub cpu: i32,
    /// SCHED_FIFO priority of the control thread (0: normal scheduling). Not taken with
    /// busy-polling while the kernel throttles real-time threads (it would stop the loop
    /// 50 ms every second): the RT log line says so and how to change it.
    pub fifo_priority: i32,
    /// Lock the process's memory (mlockall) so page faults cannot stall the loop.
    pub mlockall: bool,
    /// auto (default), require or off: see [`RealtimePolicy`].
    pub realtime: RealtimePolicy,
    /// Hold every CPU's wake-up latency at most this many µs while rigd runs (the kernel's
    /// PM QoS request, `/dev/cpu_dma_latency`; -1: leave the idle states to the kernel).
    /// 0 keeps idle CPUs polling rather than halting, so a sleeping loop wakes without a
    /// C-state exit or, in a VM, a halted vCPU's resume (docs/operating.md, *Real time*).
    pub cpu_latency_us: i32,
}

impl Default for TimingConfig {
    fn default() -> Self {
        Self {
            rate_hz: 10_000.0,
            // It wins over the event wake-up at its tail for a fifth of a core (the table in
            // docs/measurements.md, *Loop latency*), and keeps SCHED_FIFO under RT throttling.
            wait: WaitMode::Anticipate,
            cpu: -1,
            // The event wake-up under SCHED_FIFO: the loop latency of docs/measurements.md.
            fifo_priority: 50,
            mlockall: true,
            realtime: RealtimePolicy::Auto,
            // The anticipating wait sleeps most of every period: a wake-up from a halted
            // CPU cost it a p99 of 87-104 µs against 25-26 µs (docs/measurements.md).
            cpu_latency_us: 0,
        }
    }
}

impl RealtimePolicy {
    /// `auto`, `require` or `off` (the TOML and command-line spelling).
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "auto" => Some(Self::Auto),
            "require" => Some(Self::Require),
            "off" => Some(Self::Off),
            _ => None,
        }
    }
}

impl TimingConfig {
    /// `timing.*`.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let t = self;
        range(
            "timing.rate_hz",
            t.rate_hz,
            100.0,
            100_000.0,
            "[100, 100000] Hz",
        )?;
        if t.cpu < -1 || t.cpu > 1023 {
            return Err(out_of_range(
                "timing.cpu",
                t.cpu,
                "-1 (no pinning) or a CPU number",
            ));
        }
        if !(0..=99).contains(&t.fifo_priority) {
            return Err(out_of_range(
                "timing.fifo_priority",
                t.fifo_priority,
                "[0, 99] (0 = normal scheduling)",
            ));
        }
        if !(-1..=100_000).contains(&t.cpu_latency_us) {
            return Err(out_of_range(
                "timing.cpu_latency_us",
                t.cpu_latency_us,
                "-1 (not asked) or [0, 100000] µs",
            ));
        }
        Ok(())
    }
}
