//! Payload types of the rig's shared-memory services (docs/architecture.md, *Services*).
//!
//! Every payload is `#[repr(C)]`, has no implicit padding (explicit `_pad` fields instead, so
//! the bytes a C++ or Python reader sees are fully defined), starts its 4-byte block with the
//! protocol `version`, and carries an explicit versioned type name. The byte layouts are pinned
//! by tests and documented in `protocol/PROTOCOL.md`; change them only deliberately, together
//! with [`PROTOCOL_VERSION`] and the `.vN` suffix of the type names.

// The derive names the trait unqualified.
#[cfg(feature = "zero-copy")]
use iceoryx2::prelude::ZeroCopySend;

/// Version of the shared-memory payload layouts. Every payload carries it in `version`.
pub const PROTOCOL_VERSION: u32 = 3;

/// Fixed-capacity, NUL-padded UTF-8 text inside a payload.
///
/// Writing truncates on a character boundary, so the stored bytes are always valid UTF-8.
pub fn write_text<const N: usize>(dst: &mut [u8; N], text: &str) {
    dst.fill(0);
    let mut end = text.len().min(N);
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    dst[..end].copy_from_slice(&text.as_bytes()[..end]);
}

/// Reads text written by [`write_text`] (up to the first NUL); invalid UTF-8 from a foreign
/// writer is replaced rather than rejected, since the text is for people.
pub fn read_text<const N: usize>(src: &[u8; N]) -> String {
    let end = src.iter().position(|&b| b == 0).unwrap_or(N);
    String::from_utf8_lossy(&src[..end]).into_owned()
}

macro_rules! u32_enum {
    ($(#[$meta:meta])* $name:ident { $($(#[$vmeta:meta])* $variant:ident = $value:expr => $text:expr),+ $(,)? }) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        #[cfg_attr(feature = "arbitrary", derive(arbitrary::Arbitrary))]
        #[repr(u32)]
        pub enum $name {
            $($(#[$vmeta])* $variant = $value),+
        }

        impl $name {
            /// All variants, in discriminant order.
            pub const ALL: &'static [$name] = &[$($name::$variant),+];

            /// The variant with this wire value, if any.
            pub fn from_u32(value: u32) -> Option<Self> {
                match value {
                    $($value => Some($name::$variant),)+
                    _ => None,
                }
            }

            /// The lower-case name used on command lines, in logs and in JSON.
            pub fn as_str(self) -> &'static str {
                match self {
                    $($name::$variant => $text,)+
                }
            }

            /// Parses the name produced by [`Self::as_str`].
            pub fn parse(text: &str) -> Option<Self> {
                match text {
                    $($text => Some($name::$variant),)+
                    _ => None,
                }
            }
        }

        /// As its u32 wire value; an unknown value is an error, never a guess.
        #[cfg(feature = "serde")]
        impl serde::Serialize for $name {
            fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                s.serialize_u32(*self as u32)
            }
        }

        #[cfg(feature = "serde")]
        impl<'de> serde::Deserialize<'de> for $name {
            fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
                let v = <u32 as serde::Deserialize>::deserialize(d)?;
                Self::from_u32(v).ok_or_else(|| {
                    serde::de::Error::custom(format_args!(
                        "{} has no value {v}",
                        stringify!($name)
                    ))
                })
            }
        }

        impl core::fmt::Display for $name {
            fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
                f.write_str(self.as_str())
            }
        }
    };
}

u32_enum! {
    /// Controller stage (docs/architecture.md, *The pipeline*, the stage machine).
    Stage {
        /// Running, not armed: the coils are held in the configured idle state.
        Idle = 0 => "idle",
        /// Waiting for a shock onset on the base accelerometer.
        Armed = 1 => "armed",
        /// A shock pulse is acting: the shock-stage schedule (3.3) drives the coils.
        Shock = 2 => "shock",
        /// After the pulse: the on-off law (4.3 or 6.3) removes residual energy.
        Residual = 3 => "residual",
        /// The residual amplitude fell below the threshold; coils held on.
        Settled = 4 => "settled",
        /// Operator-selected passive state (coils held on or off).
        Passive = 5 => "passive",
        /// Latched fault: safe coil state until an operator reset.
        Fault = 6 => "fault",
    }
}

u32_enum! {
    /// Coil state: `On` = coils energised = high stiffness `k`; `Off` = `k - Δk`.
    CoilState {
        Off = 0 => "off",
        On = 1 => "on",
    }
}

u32_enum! {
    /// Operating mode chosen by the operator (`rigctl mode ...`).
    Mode {
        /// Shock stage, then residual stage (6.6). The default.
        Combined = 0 => "combined",
        /// Shock stage only (3.3); coils held on afterwards.
        Shock = 1 => "shock",
        /// Residual on-off law only (4.3 / 6.3), entered on the first oscillation.
        Residual = 2 => "residual",
        /// Coils held on (the passive high-stiffness rig).
        PassiveOn = 3 => "passive-on",
        /// Coils held off (the passive low-stiffness rig).
        PassiveOff = 4 => "passive-off",
    }
}

u32_enum! {
    /// Why a coil command was sent.
    CommandReason {
        /// The residual on-off law decided.
        Law = 0 => "law",
        /// The shock-stage schedule decided.
        ShockStage = 1 => "shock-stage",
        /// Held by the stage (idle, armed, settled) or by a passive mode.
        Hold = 2 => "hold",
        /// Safe state because of a latched fault.
        Fault = 3 => "fault",
        /// Safe state because samples stopped arriving.
        SampleTimeout = 4 => "sample-timeout",
        /// Safe state because the daemon is shutting down (signal or panic).
        Shutdown = 5 => "shutdown",
        /// Safe state because the sample was invalid (NaN, saturated).
        InvalidSample = 6 => "invalid-sample",
        /// Safe state commanded by the source side (rig-daq) when the board went away.
        SourceLost = 7 => "source-lost",
        /// Safe state because an accelerometer channel is frozen or dead: the law is blind.
        SensorFault = 8 => "sensor-fault",
    }
}

u32_enum! {
    /// Kind of an [`Event`].
    EventKind {
        /// The controller changed stage (`stage_from` → `stage_to`).
        StageChange = 0 => "stage",
        /// The commanded coil state changed (`coil` is the new state).
        Switch = 1 => "switch",
        /// Something an operator should see, not a fault (e.g. a sequence gap).
        Alarm = 2 => "alarm",
        /// A fault latched; `code` is the [`FaultCode`].
        Fault = 3 => "fault",
        /// A parameter or the mode changed.
        Config = 4 => "config",
        /// Samples stopped; the safe state was commanded. `value_a`: how long, ms (the sample
        /// timeout, or how long the control thread stood still); for a stall of the control
        /// thread, `value_b`: the part of it during which rigd's freeze witness saw a CPU of
        /// the machine stand still, ms (the machine's share, not rigd's).
        SamplesStopped = 5 => "samples-stopped",
        /// Samples came back after a stop.
        SamplesResumed = 6 => "samples-resumed",
        /// The daemon started or is stopping.
        Lifecycle = 7 => "lifecycle",
        /// An operator command (arm, disarm, reset).
        Operator = 8 => "operator",
        /// A residual decay identified the rig (`value_a` f_on Hz, `value_b` f_off Hz).
        Identified = 9 => "identified",
        /// The identified rig left the configured model by more than `monitor.model_margin`
        /// (`value_a`, `value_b`: relative deviation of f_on, f_off); the text suggests the
        /// `[rig]` settings.
        ModelMismatch = 10 => "model-mismatch",
        /// Samples came too old to act on (older than the sample timeout when rigd got them:
        /// its loop, or the machine under it, stood still) and were skipped; `value_a`,
        /// `value_b`: the first and last sequence number skipped. Not a loss: the source
        /// sent them and the recorder has them.
        SamplesSkipped = 11 => "samples-skipped",
        /// The controller's state: a snapshot adopted or refused, a replay seeded, the coils
        /// assumed hot (docs/architecture.md, *State that outlives a rigd*).
        State = 12 => "state",
    }
}

u32_enum! {
    /// Reason of a latched fault or an alarm.
    FaultCode {
        None = 0 => "none",
        /// Energy `V` grew over N consecutive half cycles while the residual law acted (App. D).
        EnergyGrowth = 1 => "energy-growth",
        /// More switches per estimated period than the law can produce (chatter or delay).
        SwitchRate = 2 => "switch-rate",
        /// Too many invalid samples (NaN, saturation) in a row.
        InvalidSamples = 3 => "invalid-samples",
        /// Sequence numbers jumped (samples lost).
        SequenceGap = 4 => "sequence-gap",
        /// Samples stopped for longer than the timeout.
        SampleTimeout = 5 => "sample-timeout",
        /// The control thread panicked.
        Panic = 6 => "panic",
        /// The estimated displacement left the configured rattle space.
        Amplitude = 7 => "amplitude",
        /// A coil winding's modelled temperature passed `coil.max_temperature_c` (or, as an
        /// alarm, `coil.warn_temperature_c`); the coils are de-energised.
        Thermal = 8 => "thermal",
        /// An accelerometer channel clipped, froze, died or turned noisy (an alarm;
        /// `value_a`: the channel, 0 base, 1 mass; `value_b`: its [`SensorHealth`]).
        Sensor = 9 => "sensor",
    }
}

u32_enum! {
    /// Operation of a [`ControlRequest`].
    ControlOp {
        GetStatus = 0 => "status",
        Arm = 1 => "arm",
        Disarm = 2 => "disarm",
        SetMode = 3 => "mode",
        SetParam = 4 => "set",
        GetParam = 5 => "get",
        /// Clears a latched fault (the operator's explicit reset).
        ResetFault = 6 => "reset",
        /// Publish a snapshot of the controller's state on `<rig>/snapshot` now.
        Snapshot = 7 => "snapshot",
        /// Adopt the last snapshot offered on `<rig>/seed` (a replay's seed); refused while a
        /// source is running.
        Seed = 8 => "seed",
    }
}

u32_enum! {
    /// Error code of a [`ControlResponse`] (0 = success).
    ControlError {
        Ok = 0 => "ok",
        UnknownOp = 1 => "unknown-op",
        UnknownKey = 2 => "unknown-key",
        OutOfRange = 3 => "out-of-range",
        /// Refused because a shock is being handled (parameters change only between shocks).
        Busy = 4 => "busy",
        /// Refused because a fault is latched (reset first).
        Faulted = 5 => "faulted",
        BadMode = 6 => "bad-mode",
        /// The request's protocol version differs from the daemon's.
        Version = 7 => "version",
        /// Not possible in the current stage or mode (e.g. arm while passive).
        NotAllowed = 8 => "not-allowed",
    }
}

/// Sample flags (`AccelSample::flags`).
pub mod sample_flags {
    /// The base channel's ADC (or sensor model) saturated.
    pub const BASE_SATURATED: u32 = 1 << 0;
    /// The mass channel's ADC (or sensor model) saturated.
    pub const MASS_SATURATED: u32 = 1 << 1;
    /// The source knows it lost samples just before this one (board overrun, serial gap).
    pub const SOURCE_GAP: u32 = 1 << 2;
    /// Produced by plant-sim rather than a DAQ board.
    pub const SIMULATED: u32 = 1 << 3;
    /// The source reports the coils as energised (board read-back, or the simulator's coil).
    pub const COIL_ON: u32 = 1 << 4;
    /// The source's watchdog has put the coils in the safe state (commands stopped).
    pub const WATCHDOG: u32 = 1 << 5;
    /// The first sample of a new session of the source: a (re)started plant-sim, a board
    /// that was reset or reconnected. The controller restarts conditioning and estimation.
    pub const NEW_SESSION: u32 = 1 << 6;
}

/// Bits of [`RigStatus::realtime`]: what the control thread got.
pub mod realtime_flags {
    /// The thread runs under SCHED_FIFO.
    pub const FIFO: u32 = 1;
    /// The process's memory is locked (mlockall).
    pub const MEMORY_LOCKED: u32 = 2;
    /// The thread is pinned to one CPU.
    pub const PINNED: u32 = 4;
    /// Something asked for was refused by the system (the log line says what and why).
    pub const REFUSED: u32 = 8;
    /// SCHED_FIFO was not taken: the thread busy-polls and the kernel throttles real-time
    /// threads (`kernel.sched_rt_runtime_us` ≠ −1), which would stop it for tens of ms a second.
    pub const FIFO_SKIPPED_THROTTLING: u32 = 16;
    /// Real-time options were switched off (`timing.realtime = "off"`).
    pub const OFF: u32 = 32;
    /// The CPUs' wake-up latency is held down for the loop (`timing.cpu_latency_us`, the
    /// kernel's PM QoS request): idle CPUs stay out of the sleep states slow to leave.
    pub const CPU_LATENCY_HELD: u32 = 64;
}

/// One accelerometer sample: `<rig>/accel`, source (rig-daq or plant-sim) → rigd.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("rig.AccelSample.v3")
)]
#[repr(C)]
pub struct AccelSample {
    /// Sample sequence number from the source; consecutive samples differ by one.
    pub seq: u64,
    /// Acquisition time on the source's clock (board counter or simulator clock), ns.
    pub t_ns: u64,
    /// CLOCK_MONOTONIC when the sample was published, ns. Latency statistics only, never control.
    pub publish_mono_ns: u64,
    /// Base (shaker table) absolute acceleration, m/s².
    pub base_accel_mps2: f64,
    /// Isolated-mass absolute acceleration, m/s².
    pub mass_accel_mps2: f64,
    /// [`PROTOCOL_VERSION`].
    pub version: u32,
    /// Bit set of [`sample_flags`].
    pub flags: u32,
}

/// One coil command: `<rig>/coil`, rigd → source. Exactly one publisher per rig.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("rig.CoilCommand.v3")
)]
#[repr(C)]
pub struct CoilCommand {
    /// Command sequence number (rigd's counter).
    pub seq: u64,
    /// Sequence number of the sample this command answers.
    pub answers_seq: u64,
    /// `t_ns` of the sample this command answers, ns on the source clock.
    pub sample_t_ns: u64,
    /// CLOCK_MONOTONIC when the command was published, ns.
    pub publish_mono_ns: u64,
    /// Coil drive level 0..1 (1 = the supply voltage). On-off laws send 0 or 1.
    pub level: f64,
    /// [`PROTOCOL_VERSION`].
    pub version: u32,
    /// [`CoilState`] as u32.
    pub state: u32,
    /// [`CommandReason`] as u32.
    pub reason: u32,
    /// [`Stage`] of the controller when it sent the command.
    pub stage: u32,
}

/// Identification flags (`RigStatus::ident_flags`).
pub mod ident_flags {
    /// The identified rig leaves the configured model by more than `identify.margin`.
    pub const MODEL_MISMATCH: u32 = 1 << 0;
    /// The last decay could not be fitted (too short, one state only, no convergence).
    pub const LAST_FIT_FAILED: u32 = 1 << 1;
}

/// Telemetry flags (`Telemetry::flags`).
pub mod telemetry_flags {
    /// The sample was rejected by conditioning (NaN or saturated); estimates were held.
    pub const SAMPLE_REJECTED: u32 = 1 << 0;
    /// A sequence gap was detected before this sample.
    pub const SEQUENCE_GAP: u32 = 1 << 1;
    /// The command was switched early by the predictive delay compensation.
    pub const PREDICTED: u32 = 1 << 2;
    /// The controller is armed.
    pub const ARMED: u32 = 1 << 3;
    /// A channel of the sample was clipped (at its full scale, or flagged saturated): the
    /// estimator ran on its model without that channel's measurement.
    pub const CLIPPED: u32 = 1 << 4;
    /// A channel is frozen or dead: the coils are in the safe state while it lasts.
    pub const SENSOR_BLIND: u32 = 1 << 5;
}

u32_enum! {
    /// Health of one accelerometer channel, as rigd judges it from the samples.
    SensorHealth {
        /// Nothing wrong seen (or not yet judged: the noise floor is not measured).
        Ok = 0 => "ok",
        /// At its full scale (or flagged saturated), within the ride-through bound.
        Clipped = 1 => "clipped",
        /// Its noise fell far below the floor the auto-zero measured: it no longer follows
        /// the motion.
        Frozen = 2 => "frozen",
        /// It reads an exact constant, or stayed at its rail past the ride-through bound.
        Dead = 3 => "dead",
        /// Its noise rose far above the measured floor (a loose cable, a ground loop).
        Noisy = 4 => "noisy",
    }
}

/// [`RigStatus::sensor_health`]: the base channel's [`SensorHealth`] in bits 0-7, the mass
/// channel's in bits 8-15.
pub mod sensor_health {
    use super::SensorHealth;

    /// Packs the two channels' health.
    pub fn pack(base: SensorHealth, mass: SensorHealth) -> u32 {
        base as u32 | (mass as u32) << 8
    }

    /// Unpacks (base, mass); a value this build does not know reads as `None`.
    pub fn unpack(v: u32) -> (Option<SensorHealth>, Option<SensorHealth>) {
        (
            SensorHealth::from_u32(v & 0xff),
            SensorHealth::from_u32((v >> 8) & 0xff),
        )
    }
}

/// Per-sample controller state: `<rig>/telemetry`, rigd → rigctl and recorders.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("rig.Telemetry.v3")
)]
#[repr(C)]
pub struct Telemetry {
    /// Sequence number of the sample this row describes.
    pub seq: u64,
    /// Sample time, ns on the source clock.
    pub t_ns: u64,
    /// Conditioned base acceleration (offset removed), m/s².
    pub base_accel_mps2: f64,
    /// Conditioned mass acceleration (offset removed), m/s².
    pub mass_accel_mps2: f64,
    /// Estimated absolute displacement of the mass `v`, m.
    pub mass_disp_m: f64,
    /// Estimated absolute velocity of the mass `v̇`, m/s.
    pub mass_vel_mps: f64,
    /// Estimated base displacement `ξ`, m.
    pub base_disp_m: f64,
    /// Estimated base velocity `ξ̇`, m/s.
    pub base_vel_mps: f64,
    /// Estimated relative displacement `v - ξ`, m.
    pub rel_disp_m: f64,
    /// Energy-like function `V = ½ m v̇² + ½ k_eff v²` of App. D, J.
    pub energy_j: f64,
    /// Live amplitude ratio per cycle from the last peaks (1 = no decay), dimensionless.
    pub decay_ratio: f64,
    /// Live equivalent damping ratio from the peaks (4.11, 4.13), dimensionless.
    pub zeta_eq: f64,
    /// Live estimate of the vibration period from successive peaks, s (0 = unknown).
    pub period_s: f64,
    /// Coil drive level commanded for this sample, 0..1.
    pub coil_level: f64,
    /// Time the pipeline took for this sample, ns (wall clock).
    pub compute_ns: u64,
    /// Sample age at the controller: receive time − `publish_mono_ns`, ns.
    pub sample_age_ns: u64,
    /// Coil switches commanded since start.
    pub switch_count: u64,
    /// Samples lost (sequence gaps) since start.
    pub lost_samples: u64,
    /// Samples rejected by conditioning since start.
    pub rejected_samples: u64,
    /// [`PROTOCOL_VERSION`].
    pub version: u32,
    /// [`Stage`] as u32.
    pub stage: u32,
    /// Commanded [`CoilState`] as u32.
    pub coil_state: u32,
    /// [`Mode`] as u32.
    pub mode: u32,
    /// Bit set of [`telemetry_flags`].
    pub flags: u32,
    /// [`FaultCode`] latched (0 = none).
    pub fault: u32,
    /// Estimated coil winding temperature (the thermal model of `[coil]`), °C.
    pub coil_temperature_c: f64,
}

/// Capacity of [`Event::text`], bytes.
pub const EVENT_TEXT_LEN: usize = 128;

/// A stage change, switch, alarm or fault: `<rig>/events` (with history), rigd → rigctl.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend), type_name("rig.Event.v3"))]
#[repr(C)]
pub struct Event {
    /// Event sequence number (rigd's counter, from 0).
    pub seq: u64,
    /// Sequence number of the sample at which the event happened.
    pub sample_seq: u64,
    /// Sample time of the event, ns on the source clock.
    pub t_ns: u64,
    /// CLOCK_MONOTONIC when the event was raised, ns.
    pub mono_ns: u64,
    /// Kind-specific value (e.g. the energy ratio that latched a fault).
    pub value_a: f64,
    /// Kind-specific value (e.g. the threshold it crossed).
    pub value_b: f64,
    /// [`PROTOCOL_VERSION`].
    pub version: u32,
    /// [`EventKind`] as u32.
    pub kind: u32,
    /// [`Stage`] before (stage changes) or the current stage.
    pub stage_from: u32,
    /// [`Stage`] after (stage changes) or the current stage.
    pub stage_to: u32,
    /// [`FaultCode`] for faults and alarms, 0 otherwise.
    pub code: u32,
    /// [`CoilState`] commanded after the event.
    pub coil: u32,
    /// Human-readable description, NUL-padded UTF-8.
    pub text: [u8; EVENT_TEXT_LEN],
}

impl Event {
    /// The first and last sequence number of a `samples-skipped` event; `None` for any other
    /// event (or a damaged range).
    pub fn skipped_range(&self) -> Option<(u64, u64)> {
        (EventKind::from_u32(self.kind) == Some(EventKind::SamplesSkipped)
            && self.value_b >= self.value_a)
            .then_some((self.value_a as u64, self.value_b as u64))
    }
}

impl Default for Event {
    fn default() -> Self {
        Self {
            seq: 0,
            sample_seq: 0,
            t_ns: 0,
            mono_ns: 0,
            value_a: 0.0,
            value_b: 0.0,
            version: PROTOCOL_VERSION,
            kind: 0,
            stage_from: 0,
            stage_to: 0,
            code: 0,
            coil: 0,
            text: [0; EVENT_TEXT_LEN],
        }
    }
}

/// Snapshot of the controller: `<rig>/status` (history 1) and inside every [`ControlResponse`].
#[derive(Debug, Clone, Copy, Default, PartialEq)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("rig.RigStatus.v3")
)]
#[repr(C)]
pub struct RigStatus {
    /// Sequence number of the last sample processed.
    pub last_seq: u64,
    /// Sample time of the last sample processed, ns.
    pub last_t_ns: u64,
    /// Samples processed since start.
    pub samples: u64,
    /// Samples lost (sequence gaps) since start.
    pub lost_samples: u64,
    /// Samples rejected by conditioning since start.
    pub rejected_samples: u64,
    /// Coil switches commanded since start.
    pub switch_count: u64,
    /// Events raised since start.
    pub events: u64,
    /// Seconds since rigd started (wall clock).
    pub uptime_s: f64,
    /// Measured sample rate over the last second, Hz.
    pub sample_rate_hz: f64,
    /// Stiffness ratio `σ = Δk/k` (3.12) of the configuration.
    pub sigma: f64,
    /// Theoretical residual-law damping `ζ_eq` (4.13) for `σ`.
    pub zeta_eq_theory: f64,
    /// Live `ζ_eq` from the peaks.
    pub zeta_eq_live: f64,
    /// Actuation delay used by the controller, s.
    pub actuation_delay_s: f64,
    /// Stability limit of the delay for `σ` (App. D, fig. E2), s.
    pub delay_limit_s: f64,
    /// Actuation delay measured from the source's coil read-back (median of the recent
    /// switches), s; 0 until measured.
    pub measured_delay_s: f64,
    /// p99 of the pipeline compute time over the last second, ns.
    pub compute_p99_ns: u64,
    /// Maximum pipeline compute time since start, ns.
    pub compute_max_ns: u64,
    /// [`PROTOCOL_VERSION`].
    pub version: u32,
    /// [`Stage`] as u32.
    pub stage: u32,
    /// [`Mode`] as u32.
    pub mode: u32,
    /// Commanded [`CoilState`] as u32.
    pub coil_state: u32,
    /// 1 when armed.
    pub armed: u32,
    /// Latched [`FaultCode`] (0 = none).
    pub fault: u32,
    /// 1 while samples are arriving, 0 after the sample timeout.
    pub samples_flowing: u32,
    /// What the control thread got of its real-time options: [`crate::realtime::flags`]
    /// (this was padding before; 0 from an older rigd means "not reported").
    pub realtime: u32,
    /// Online identification from the residual decays (0 until identified): natural
    /// frequency with the coils on, Hz.
    pub ident_f_on_hz: f64,
    /// Natural frequency with the coils off, Hz.
    pub ident_f_off_hz: f64,
    /// Stiffness ratio σ = 1 − (f_off/f_on)² (5.1) of the identified frequencies.
    pub ident_sigma: f64,
    /// Damping ratio with the coils on.
    pub ident_zeta_on: f64,
    /// Damping ratio with the coils off.
    pub ident_zeta_off: f64,
    /// Theoretical residual-law `ζ_eq` (4.13) for the identified σ.
    pub ident_zeta_eq: f64,
    /// One standard deviation of `ident_f_on_hz`, Hz.
    pub ident_f_on_sd_hz: f64,
    /// One standard deviation of `ident_f_off_hz`, Hz.
    pub ident_f_off_sd_hz: f64,
    /// One standard deviation of `ident_sigma`.
    pub ident_sigma_sd: f64,
    /// How much later the coils switched than the actuation delay in use says, s.
    pub ident_switch_offset_s: f64,
    /// Estimated coil winding temperature (the thermal model of `[coil]`), °C.
    pub coil_temperature_c: f64,
    /// Electrical power in the coils at the commanded level, W.
    pub coil_power_w: f64,
    /// Samples in the decays the identification used.
    pub ident_samples: u64,
    /// Decays the identification used.
    pub ident_decays: u32,
    /// Bit set of [`ident_flags`].
    pub ident_flags: u32,
    /// Thermal guard: 0 normal, 1 above the warning, 2 the maximum was passed (the thermal
    /// fault is latched until reset).
    pub thermal_state: u32,
    /// Decays the identification refused as not physical (ζ ≤ 0, σ outside (0, 1),
    /// f_off ≥ f_on, or a residual past the bound): a forced response taken for a free
    /// decay (this was padding before; 0 from an older rigd).
    pub ident_refused: u32,
    /// Each accelerometer channel's health: [`sensor_health::pack`].
    pub sensor_health: u32,
    /// Times the anticipating wait (`timing.wait = "anticipate"`) expected a sample that did
    /// not come within its poll window, or had spent its polling budget, and fell back to the
    /// event wake-up, since rigd started (wrapping; 0 in the other modes, and from an older
    /// rigd, for which this was padding).
    pub wait_fallbacks: u32,
}

/// Capacity of [`ControlRequest::key`], bytes.
pub const CONTROL_KEY_LEN: usize = 48;
/// Capacity of [`ControlResponse::message`], bytes.
pub const CONTROL_MESSAGE_LEN: usize = 160;

/// An operator command: `<rig>/control` request, rigctl → rigd.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("rig.ControlRequest.v3")
)]
#[repr(C)]
pub struct ControlRequest {
    /// Client-chosen id, echoed in the response.
    pub request_id: u64,
    /// Value for `SetParam`.
    pub value: f64,
    /// [`PROTOCOL_VERSION`].
    pub version: u32,
    /// [`ControlOp`] as u32.
    pub op: u32,
    /// [`Mode`] as u32 for `SetMode`.
    pub mode: u32,
    /// Explicit padding.
    pub _pad: u32,
    /// Parameter key for `SetParam` / `GetParam`, NUL-padded UTF-8 (e.g. `residual.hysteresis`).
    pub key: [u8; CONTROL_KEY_LEN],
}

impl ControlRequest {
    /// A request for `op` with the current protocol version and everything else zero.
    pub fn new(request_id: u64, op: ControlOp) -> Self {
        Self {
            request_id,
            value: 0.0,
            version: PROTOCOL_VERSION,
            op: op as u32,
            mode: 0,
            _pad: 0,
            key: [0; CONTROL_KEY_LEN],
        }
    }
}

/// The answer to a [`ControlRequest`]: `<rig>/control` response, rigd → rigctl.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("rig.ControlResponse.v3")
)]
#[repr(C)]
pub struct ControlResponse {
    /// The request's id.
    pub request_id: u64,
    /// Value read (`GetParam`) or applied (`SetParam`).
    pub value: f64,
    /// Controller state after the request was handled.
    pub status: RigStatus,
    /// [`PROTOCOL_VERSION`].
    pub version: u32,
    /// [`ControlError`] as u32 (0 = accepted).
    pub error: u32,
    /// What happened, or why it was refused, NUL-padded UTF-8.
    pub message: [u8; CONTROL_MESSAGE_LEN],
}

impl Default for ControlResponse {
    fn default() -> Self {
        Self {
            request_id: 0,
            value: 0.0,
            status: RigStatus::default(),
            version: PROTOCOL_VERSION,
            error: 0,
            message: [0; CONTROL_MESSAGE_LEN],
        }
    }
}

/// Simulator ground truth for one sample: `<rig>/truth`, plant-sim → tests and rigctl.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("rig.SimTruth.v3")
)]
#[repr(C)]
pub struct SimTruth {
    /// Sequence number of the sample published at the same instant.
    pub seq: u64,
    /// Simulation time, ns.
    pub t_ns: u64,
    /// Absolute displacement of the (primary) mass `v`, m.
    pub disp_m: f64,
    /// Absolute velocity `v̇`, m/s.
    pub vel_mps: f64,
    /// Absolute acceleration `v̈`, m/s² (before the sensor model).
    pub accel_mps2: f64,
    /// Base displacement `ξ`, m.
    pub base_disp_m: f64,
    /// Base velocity `ξ̇`, m/s.
    pub base_vel_mps: f64,
    /// Base acceleration `ξ̈`, m/s² (before the sensor model).
    pub base_accel_mps2: f64,
    /// Effective stiffness acting on the mass at this instant, N/m.
    pub k_eff_npm: f64,
    /// Coil current, A (0 for an ideal coil that is off).
    pub coil_current_a: f64,
    /// Secondary-mass displacement (compound model; equals `disp_m` while clamped), m.
    pub secondary_disp_m: f64,
    /// Secondary-mass velocity (compound model), m/s.
    pub secondary_vel_mps: f64,
    /// Mechanical energy `½ m v̇² + ½ k_eff (v-ξ)²` (plus the secondary's, compound), J.
    pub energy_j: f64,
    /// [`PROTOCOL_VERSION`].
    pub version: u32,
    /// Coil state the plant is applying now (after the actuation delay), [`CoilState`].
    pub coil_applied: u32,
    /// Compound model: 1 while the secondary mass is clamped to the primary.
    pub attached: u32,
    /// Copy of the flags of the published sample ([`sample_flags`]).
    pub flags: u32,
}

/// Serial link counters of rig-daq: `<rig>/daq_status` (history 1), rig-daq → rigctl, tests.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("rig.DaqStatus.v3")
)]
#[repr(C)]
pub struct DaqStatus {
    /// Status message counter.
    pub seq: u64,
    /// CLOCK_MONOTONIC at publish, ns.
    pub mono_ns: u64,
    /// Intact frames decoded since start.
    pub frames_ok: u64,
    /// Frames dropped for a bad CRC (binary) or checksum (ASCII).
    pub crc_errors: u64,
    /// Frames dropped for bad framing (stuffing, length, unknown type, unparsable line).
    pub framing_errors: u64,
    /// Samples missing according to the board's sequence numbers.
    pub seq_gaps: u64,
    /// Bytes read from the port since start.
    pub bytes_read: u64,
    /// Times the port was (re)opened successfully.
    pub connects: u64,
    /// Coil commands written to the board.
    pub commands_written: u64,
    /// Sample rate the board announced in its hello, Hz.
    pub board_rate_hz: f64,
    /// [`PROTOCOL_VERSION`].
    pub version: u32,
    /// 1 while the port is open and the board's hello was accepted.
    pub connected: u32,
    /// Wire format in use: 0 binary, 1 ASCII.
    pub format: u32,
    /// Board protocol version from its hello.
    pub board_protocol: u32,
}

/// Room for one encoded controller snapshot in a [`SnapshotFrame`], bytes.
pub const SNAPSHOT_FRAME_BYTES: usize = 32 * 1024;

/// One controller snapshot: `<rig>/snapshot`, rigd → recorders and a restarted rigd. The
/// bytes are the snapshot's own versioned, checksummed encoding (PROTOCOL.md part 3); the
/// frame only carries them.
#[derive(Clone, Copy, PartialEq)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("rig.SnapshotFrame.v3")
)]
#[repr(C)]
pub struct SnapshotFrame {
    /// CLOCK_MONOTONIC at publish, ns.
    pub mono_ns: u64,
    /// [`PROTOCOL_VERSION`].
    pub version: u32,
    /// The bytes of `bytes` in use.
    pub len: u32,
    pub bytes: [u8; SNAPSHOT_FRAME_BYTES],
}

impl Default for SnapshotFrame {
    fn default() -> Self {
        Self {
            mono_ns: 0,
            len: 0,
            version: PROTOCOL_VERSION,
            bytes: [0; SNAPSHOT_FRAME_BYTES],
        }
    }
}

impl core::fmt::Debug for SnapshotFrame {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("SnapshotFrame")
            .field("mono_ns", &self.mono_ns)
            .field("len", &self.len)
            .field("version", &self.version)
            .finish_non_exhaustive()
    }
}

/// A snapshot offered to rigd as the state to replay from: `<rig>/seed`, rigctl replay →
/// rigd, adopted on [`ControlOp::Seed`].
#[derive(Clone, Copy, Default, PartialEq, Debug)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("rig.SeedFrame.v3")
)]
#[repr(C)]
pub struct SeedFrame {
    pub frame: SnapshotFrame,
}

impl SnapshotFrame {
    /// A frame holding `bytes`; `None` when they do not fit.
    pub fn of(bytes: &[u8], mono_ns: u64) -> Option<Self> {
        let mut f = Self {
            mono_ns,
            ..Self::default()
        };
        f.bytes.get_mut(..bytes.len())?.copy_from_slice(bytes);
        f.len = bytes.len() as u32;
        Some(f)
    }

    /// The encoded snapshot (`len` clamped to the frame: a foreign writer cannot make a
    /// reader run past it).
    pub fn payload(&self) -> &[u8] {
        &self.bytes[..(self.len as usize).min(SNAPSHOT_FRAME_BYTES)]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::mem::{align_of, offset_of, size_of};

    // Pinned layouts: a failing assertion here means a wire-visible change. Update
    // PROTOCOL.md, PROTOCOL_VERSION and the type names' `.vN` together, then these numbers.
    #[test]
    fn accel_sample_layout() {
        assert_eq!(size_of::<AccelSample>(), 48);
        assert_eq!(align_of::<AccelSample>(), 8);
        assert_eq!(offset_of!(AccelSample, seq), 0);
        assert_eq!(offset_of!(AccelSample, t_ns), 8);
        assert_eq!(offset_of!(AccelSample, publish_mono_ns), 16);
        assert_eq!(offset_of!(AccelSample, base_accel_mps2), 24);
        assert_eq!(offset_of!(AccelSample, mass_accel_mps2), 32);
        assert_eq!(offset_of!(AccelSample, version), 40);
        assert_eq!(offset_of!(AccelSample, flags), 44);
    }

    #[test]
    fn coil_command_layout() {
        assert_eq!(size_of::<CoilCommand>(), 56);
        assert_eq!(align_of::<CoilCommand>(), 8);
        assert_eq!(offset_of!(CoilCommand, answers_seq), 8);
        assert_eq!(offset_of!(CoilCommand, sample_t_ns), 16);
        assert_eq!(offset_of!(CoilCommand, publish_mono_ns), 24);
        assert_eq!(offset_of!(CoilCommand, level), 32);
        assert_eq!(offset_of!(CoilCommand, version), 40);
        assert_eq!(offset_of!(CoilCommand, state), 44);
        assert_eq!(offset_of!(CoilCommand, reason), 48);
        assert_eq!(offset_of!(CoilCommand, stage), 52);
    }

    #[test]
    fn telemetry_layout() {
        assert_eq!(size_of::<Telemetry>(), 184);
        assert_eq!(align_of::<Telemetry>(), 8);
        assert_eq!(offset_of!(Telemetry, base_accel_mps2), 16);
        assert_eq!(offset_of!(Telemetry, mass_disp_m), 32);
        assert_eq!(offset_of!(Telemetry, rel_disp_m), 64);
        assert_eq!(offset_of!(Telemetry, energy_j), 72);
        assert_eq!(offset_of!(Telemetry, coil_level), 104);
        assert_eq!(offset_of!(Telemetry, compute_ns), 112);
        assert_eq!(offset_of!(Telemetry, rejected_samples), 144);
        assert_eq!(offset_of!(Telemetry, version), 152);
        assert_eq!(offset_of!(Telemetry, stage), 156);
        assert_eq!(offset_of!(Telemetry, coil_state), 160);
        assert_eq!(offset_of!(Telemetry, mode), 164);
        assert_eq!(offset_of!(Telemetry, flags), 168);
        assert_eq!(offset_of!(Telemetry, fault), 172);
        assert_eq!(offset_of!(Telemetry, coil_temperature_c), 176);
    }

    #[test]
    fn event_layout() {
        assert_eq!(size_of::<Event>(), 200);
        assert_eq!(align_of::<Event>(), 8);
        assert_eq!(offset_of!(Event, value_a), 32);
        assert_eq!(offset_of!(Event, version), 48);
        assert_eq!(offset_of!(Event, kind), 52);
        assert_eq!(offset_of!(Event, code), 64);
        assert_eq!(offset_of!(Event, coil), 68);
        assert_eq!(offset_of!(Event, text), 72);
    }

    #[test]
    fn status_and_control_layout() {
        assert_eq!(size_of::<RigStatus>(), 296);
        assert_eq!(offset_of!(RigStatus, sensor_health), 288);
        assert_eq!(offset_of!(RigStatus, realtime), 164);
        assert_eq!(offset_of!(RigStatus, ident_f_on_hz), 168);
        assert_eq!(offset_of!(RigStatus, coil_temperature_c), 248);
        assert_eq!(offset_of!(RigStatus, ident_samples), 264);
        assert_eq!(offset_of!(RigStatus, ident_decays), 272);
        assert_eq!(offset_of!(RigStatus, ident_refused), 284);
        assert_eq!(offset_of!(RigStatus, uptime_s), 56);
        assert_eq!(offset_of!(RigStatus, measured_delay_s), 112);
        assert_eq!(offset_of!(RigStatus, compute_p99_ns), 120);
        assert_eq!(offset_of!(RigStatus, version), 136);
        assert_eq!(offset_of!(RigStatus, samples_flowing), 160);
        assert_eq!(size_of::<ControlRequest>(), 80);
        assert_eq!(offset_of!(ControlRequest, op), 20);
        assert_eq!(offset_of!(ControlRequest, key), 32);
        assert_eq!(size_of::<ControlResponse>(), 480);
        assert_eq!(offset_of!(ControlResponse, status), 16);
        assert_eq!(offset_of!(ControlResponse, version), 312);
        assert_eq!(offset_of!(ControlResponse, error), 316);
        assert_eq!(offset_of!(ControlResponse, message), 320);
    }

    #[test]
    fn truth_and_daq_status_layout() {
        assert_eq!(size_of::<SimTruth>(), 120);
        assert_eq!(offset_of!(SimTruth, k_eff_npm), 64);
        assert_eq!(offset_of!(SimTruth, energy_j), 96);
        assert_eq!(offset_of!(SimTruth, version), 104);
        assert_eq!(offset_of!(SimTruth, flags), 116);
        assert_eq!(size_of::<DaqStatus>(), 96);
        assert_eq!(offset_of!(DaqStatus, board_rate_hz), 72);
        assert_eq!(offset_of!(DaqStatus, version), 80);
        assert_eq!(offset_of!(DaqStatus, board_protocol), 92);
    }

    #[test]
    fn snapshot_frames_layout() {
        assert_eq!(size_of::<SnapshotFrame>(), 32_784);
        assert_eq!(align_of::<SnapshotFrame>(), 8);
        assert_eq!(offset_of!(SnapshotFrame, mono_ns), 0);
        assert_eq!(offset_of!(SnapshotFrame, version), 8);
        assert_eq!(offset_of!(SnapshotFrame, len), 12);
        assert_eq!(offset_of!(SnapshotFrame, bytes), 16);
        assert_eq!(size_of::<SeedFrame>(), 32_784);
        assert_eq!(align_of::<SeedFrame>(), 8);
        assert_eq!(offset_of!(SeedFrame, frame), 0);
    }

    #[test]
    fn a_snapshot_frame_holds_what_fits_and_clamps_a_foreign_length() {
        let f = SnapshotFrame::of(b"RIGSNAP", 7).unwrap();
        assert_eq!((f.mono_ns, f.len, f.version), (7, 7, PROTOCOL_VERSION));
        assert_eq!(f.payload(), b"RIGSNAP");
        assert!(SnapshotFrame::of(&[0; SNAPSHOT_FRAME_BYTES + 1], 0).is_none());
        let foreign = SnapshotFrame { len: u32::MAX, ..f };
        assert_eq!(foreign.payload().len(), SNAPSHOT_FRAME_BYTES);
    }

    #[test]
    fn text_round_trip_truncates_on_char_boundary() {
        let mut buf = [0u8; 5];
        write_text(&mut buf, "abcé!"); // é is 2 bytes: only "abc" + é fits in 5
        assert_eq!(read_text(&buf), "abcé");
        write_text(&mut buf, "aaaaé");
        assert_eq!(read_text(&buf), "aaaa");
        write_text(&mut buf, "");
        assert_eq!(read_text(&buf), "");
    }

    #[test]
    fn enums_round_trip() {
        for s in Stage::ALL {
            assert_eq!(Stage::from_u32(*s as u32), Some(*s));
            assert_eq!(Stage::parse(s.as_str()), Some(*s));
        }
        for m in Mode::ALL {
            assert_eq!(Mode::parse(m.as_str()), Some(*m));
        }
        assert_eq!(Mode::parse("passive-on"), Some(Mode::PassiveOn));
        assert_eq!(Stage::from_u32(99), None);
    }
}
