//! The messages exchanged between a DAQ board and the host, independent of their encoding.

use core::fmt;

use super::{DEFAULT_WATCHDOG_MS, WIRE_VERSION};

/// Capacity of [`FirmwareName`], bytes of UTF-8.
pub const FIRMWARE_NAME_LEN: usize = 32;

/// Bits of [`Sample::status`].
///
/// The bit positions equal those of [`crate::sample_flags`] on purpose, so a reader of either
/// sees the same numbers; [`Sample::sample_flags`] still maps them one by one so that the two
/// sets may diverge later without a silent change of meaning.
pub mod status {
    /// The base channel's ADC saturated on this sample.
    pub const BASE_SATURATED: u16 = 1 << 0;
    /// The mass channel's ADC saturated on this sample.
    pub const MASS_SATURATED: u16 = 1 << 1;
    /// The board lost at least one sample (ADC or transmit overrun) just before this one.
    pub const OVERRUN: u16 = 1 << 2;
    /// The "board" is a simulator (plant-sim on a pseudo-terminal), not hardware.
    pub const SIMULATED: u16 = 1 << 3;
    /// The coils are energised (read back by the board, not the commanded state).
    pub const COIL_ON: u16 = 1 << 4;
    /// The board's watchdog has forced the coils to the safe state (commands stopped).
    pub const WATCHDOG: u16 = 1 << 5;
    /// Every bit defined by this protocol version; boards send the others as 0.
    pub const KNOWN: u16 =
        BASE_SATURATED | MASS_SATURATED | OVERRUN | SIMULATED | COIL_ON | WATCHDOG;
}

/// Why a [`FirmwareName`] was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum FirmwareNameError {
    /// Longer than [`FIRMWARE_NAME_LEN`] bytes.
    #[error("firmware name longer than {FIRMWARE_NAME_LEN} bytes")]
    TooLong,
    /// Contains a control character, `,` or `*` (they would break the ASCII format).
    #[error("firmware name contains a control character, ',' or '*'")]
    BadChar,
    /// Not UTF-8 (only when decoding bytes).
    #[error("firmware name is not UTF-8")]
    NotUtf8,
}

/// The board's firmware name: at most 32 bytes of UTF-8, without control characters, `,` or
/// `*`, stored inline so that messages stay `Copy`.
///
/// The restrictions make every name representable in both encodings; the bytes after `len`
/// are always zero, so derived equality compares names only.
#[derive(Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct FirmwareName {
    bytes: [u8; FIRMWARE_NAME_LEN],
    len: u8,
}

impl FirmwareName {
    /// The empty name.
    pub const EMPTY: FirmwareName = FirmwareName {
        bytes: [0; FIRMWARE_NAME_LEN],
        len: 0,
    };

    /// The name `text`, refused if it is too long or holds a forbidden character.
    pub fn new(text: &str) -> Result<Self, FirmwareNameError> {
        Self::from_bytes(text.as_bytes())
    }

    /// The longest valid prefix of `text` that fits, cut on a character boundary and at the
    /// first forbidden character. For names built from configuration, where failing is worse
    /// than shortening.
    pub fn truncated(text: &str) -> Self {
        let mut end = 0;
        for (i, c) in text.char_indices() {
            if !allowed(c) || i + c.len_utf8() > FIRMWARE_NAME_LEN {
                break;
            }
            end = i + c.len_utf8();
        }
        // The prefix is valid by construction.
        Self::from_bytes(&text.as_bytes()[..end]).unwrap_or(Self::EMPTY)
    }

    /// The name held in `bytes`, checked as on the wire.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, FirmwareNameError> {
        if bytes.len() > FIRMWARE_NAME_LEN {
            return Err(FirmwareNameError::TooLong);
        }
        let text = core::str::from_utf8(bytes).map_err(|_| FirmwareNameError::NotUtf8)?;
        if !text.chars().all(allowed) {
            return Err(FirmwareNameError::BadChar);
        }
        let mut name = Self::EMPTY;
        name.bytes[..bytes.len()].copy_from_slice(bytes);
        name.len = bytes.len() as u8;
        Ok(name)
    }

    /// The name.
    pub fn as_str(&self) -> &str {
        // Only validated UTF-8 is ever stored; the fallback keeps this free of panics.
        core::str::from_utf8(self.as_bytes()).unwrap_or("")
    }

    /// The name's bytes (without padding).
    pub fn as_bytes(&self) -> &[u8] {
        &self.bytes[..self.len as usize]
    }

    /// The 32 bytes as they go into a binary Hello: the name, then zeros.
    pub fn padded(&self) -> &[u8; FIRMWARE_NAME_LEN] {
        &self.bytes
    }

    /// Length in bytes.
    pub fn len(&self) -> usize {
        self.len as usize
    }

    /// True for the empty name.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

fn allowed(c: char) -> bool {
    !c.is_control() && c != ',' && c != '*'
}

impl fmt::Debug for FirmwareName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Debug::fmt(self.as_str(), f)
    }
}

impl fmt::Display for FirmwareName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Board → host: who the board is and how it samples. Sent at start and on [`Message::HelloRequest`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hello {
    /// Wire protocol version the board speaks; the host refuses anything but [`WIRE_VERSION`].
    pub version: u16,
    /// Firmware name and version, for logs.
    pub firmware: FirmwareName,
    /// Number of accelerometer channels; 2 (base, mass) for this rig.
    pub channels: u8,
    /// ADC resolution, bits (1..=32). Counts span `-2^(bits-1) ..= 2^(bits-1) - 1`.
    pub adc_bits: u8,
    /// ADC reference: the input voltage of count `2^(bits-1)` (full scale), volts. Finite.
    pub vref_volts: f32,
    /// Sample rate, Hz.
    pub rate_hz: u32,
    /// The board's watchdog time, ms: coils go to the safe state when no command or
    /// heartbeat arrived for this long.
    pub watchdog_ms: u16,
}

impl Hello {
    /// A hello of this protocol version with the default watchdog.
    pub fn new(firmware: FirmwareName, adc_bits: u8, vref_volts: f32, rate_hz: u32) -> Self {
        Hello {
            version: WIRE_VERSION,
            firmware,
            channels: 2,
            adc_bits,
            vref_volts,
            rate_hz,
            watchdog_ms: DEFAULT_WATCHDOG_MS,
        }
    }

    /// Volts at the ADC input per count: `vref / 2^(adc_bits-1)`.
    pub fn volts_per_count(&self) -> f64 {
        let bits = self.adc_bits.clamp(1, 32) as i32;
        self.vref_volts as f64 / 2f64.powi(bits - 1)
    }

    /// Sample period, µs (0 for a board that announces 0 Hz).
    pub fn period_us(&self) -> u64 {
        if self.rate_hz == 0 {
            0
        } else {
            (1_000_000 + self.rate_hz as u64 / 2) / self.rate_hz as u64
        }
    }

    /// The first field that the decoder would refuse, if any.
    pub(crate) fn invalid_field(&self) -> Option<&'static str> {
        if !self.vref_volts.is_finite() {
            Some("vref_volts")
        } else if !(1..=32).contains(&self.adc_bits) {
            Some("adc_bits")
        } else {
            None
        }
    }
}

/// Board → host: one pair of raw ADC readings.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Sample {
    /// Sample sequence number; +1 per sample period, also for samples the board lost. Wraps.
    pub seq: u32,
    /// Board time of acquisition, µs from a free-running counter. Wraps every ~71.6 min.
    pub t_us: u32,
    /// Base channel, ADC counts (two's complement).
    pub base: i32,
    /// Mass channel, ADC counts (two's complement).
    pub mass: i32,
    /// Bit set of [`status`].
    pub status: u16,
}

impl Sample {
    /// The status bits translated to [`crate::sample_flags`] (bits unknown to both dropped).
    pub fn sample_flags(&self) -> u32 {
        use crate::sample_flags as f;
        const MAP: [(u16, u32); 6] = [
            (status::BASE_SATURATED, f::BASE_SATURATED),
            (status::MASS_SATURATED, f::MASS_SATURATED),
            (status::OVERRUN, f::SOURCE_GAP),
            (status::SIMULATED, f::SIMULATED),
            (status::COIL_ON, f::COIL_ON),
            (status::WATCHDOG, f::WATCHDOG),
        ];
        MAP.iter()
            .filter(|(bit, _)| self.status & bit != 0)
            .fold(0, |acc, (_, flag)| acc | flag)
    }
}

/// Host → board: drive the coils. Also restarts the board's watchdog.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct CoilCommand {
    /// Command sequence number (low 32 bits of the controller's counter).
    pub seq: u32,
    /// Sequence number of the sample this command answers (low 32 bits).
    pub answers: u32,
    /// Coils energised. When false the coils are off whatever `level` says.
    pub on: bool,
    /// Drive level when on, 0..=65535 of the supply; on-off laws send 65535.
    pub level: u16,
}

impl CoilCommand {
    /// The wire level for a fraction of the supply (clamped to 0..=1, NaN → 0).
    pub fn level_from_fraction(fraction: f64) -> u16 {
        if fraction.is_nan() {
            0
        } else {
            (fraction.clamp(0.0, 1.0) * u16::MAX as f64).round() as u16
        }
    }

    /// The drive the board applies: `level` when on, 0 when off.
    pub fn effective_level(&self) -> u16 {
        if self.on { self.level } else { 0 }
    }
}

/// Host → board: "I am alive". Restarts the board's watchdog.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Heartbeat {
    /// Heartbeat sequence number (the host's counter). Wraps.
    pub seq: u32,
}

/// Which way a message travels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Direction {
    /// Sent by the board.
    BoardToHost,
    /// Sent by the host.
    HostToBoard,
}

/// Every message of the wire protocol, in either direction.
///
/// Decoders accept all of them whatever side they run on; a side ignores (and may count)
/// messages that travel the other way.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Message {
    /// Board → host.
    Hello(Hello),
    /// Board → host.
    Sample(Sample),
    /// Host → board.
    CoilCommand(CoilCommand),
    /// Host → board.
    Heartbeat(Heartbeat),
    /// Host → board: please send [`Message::Hello`].
    HelloRequest,
}

impl Message {
    /// The binary type code (first byte of the unstuffed frame).
    pub fn type_code(&self) -> u8 {
        match self {
            Message::Hello(_) => type_code::HELLO,
            Message::Sample(_) => type_code::SAMPLE,
            Message::CoilCommand(_) => type_code::COIL_COMMAND,
            Message::Heartbeat(_) => type_code::HEARTBEAT,
            Message::HelloRequest => type_code::HELLO_REQUEST,
        }
    }

    /// Who sends it.
    pub fn direction(&self) -> Direction {
        match self {
            Message::Hello(_) | Message::Sample(_) => Direction::BoardToHost,
            Message::CoilCommand(_) | Message::Heartbeat(_) | Message::HelloRequest => {
                Direction::HostToBoard
            }
        }
    }

    /// Short lower-case name for logs.
    pub fn name(&self) -> &'static str {
        match self {
            Message::Hello(_) => "hello",
            Message::Sample(_) => "sample",
            Message::CoilCommand(_) => "coil-command",
            Message::Heartbeat(_) => "heartbeat",
            Message::HelloRequest => "hello-request",
        }
    }

    /// The first field that the decoder would refuse, if any (only a Hello can hold one).
    pub(crate) fn invalid_field(&self) -> Option<&'static str> {
        match self {
            Message::Hello(h) => h.invalid_field(),
            _ => None,
        }
    }
}

impl From<Hello> for Message {
    fn from(m: Hello) -> Self {
        Message::Hello(m)
    }
}
impl From<Sample> for Message {
    fn from(m: Sample) -> Self {
        Message::Sample(m)
    }
}
impl From<CoilCommand> for Message {
    fn from(m: CoilCommand) -> Self {
        Message::CoilCommand(m)
    }
}
impl From<Heartbeat> for Message {
    fn from(m: Heartbeat) -> Self {
        Message::Heartbeat(m)
    }
}

/// Binary type codes: the first byte of every unstuffed frame.
pub mod type_code {
    /// [`super::Message::Hello`].
    pub const HELLO: u8 = 0x01;
    /// [`super::Message::Sample`].
    pub const SAMPLE: u8 = 0x02;
    /// [`super::Message::CoilCommand`].
    pub const COIL_COMMAND: u8 = 0x10;
    /// [`super::Message::Heartbeat`].
    pub const HEARTBEAT: u8 = 0x11;
    /// [`super::Message::HelloRequest`].
    pub const HELLO_REQUEST: u8 = 0x12;
}

/// Exact binary body lengths (between the type byte and the CRC), bytes.
pub mod body_len {
    /// [`super::Message::Hello`].
    pub const HELLO: usize = 47;
    /// [`super::Message::Sample`].
    pub const SAMPLE: usize = 18;
    /// [`super::Message::CoilCommand`].
    pub const COIL_COMMAND: usize = 11;
    /// [`super::Message::Heartbeat`].
    pub const HEARTBEAT: usize = 4;
    /// [`super::Message::HelloRequest`].
    pub const HELLO_REQUEST: usize = 0;
    /// The longest body.
    pub const MAX: usize = HELLO;

    /// The body length of a type code, `None` for an unknown code.
    pub fn of(code: u8) -> Option<usize> {
        use super::type_code as t;
        match code {
            t::HELLO => Some(HELLO),
            t::SAMPLE => Some(SAMPLE),
            t::COIL_COMMAND => Some(COIL_COMMAND),
            t::HEARTBEAT => Some(HEARTBEAT),
            t::HELLO_REQUEST => Some(HELLO_REQUEST),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn firmware_name_rules() {
        assert_eq!(
            FirmwareName::new("sisr-daq 1.2").unwrap().as_str(),
            "sisr-daq 1.2"
        );
        assert_eq!(FirmwareName::new("µ-board é").unwrap().len(), 11);
        assert_eq!(
            FirmwareName::new(&"x".repeat(33)),
            Err(FirmwareNameError::TooLong)
        );
        assert!(FirmwareName::new(&"x".repeat(32)).is_ok());
        assert_eq!(FirmwareName::new("a,b"), Err(FirmwareNameError::BadChar));
        assert_eq!(FirmwareName::new("a*b"), Err(FirmwareNameError::BadChar));
        assert_eq!(FirmwareName::new("a\nb"), Err(FirmwareNameError::BadChar));
        assert_eq!(
            FirmwareName::from_bytes(&[0xff]),
            Err(FirmwareNameError::NotUtf8)
        );
        // 31 ASCII bytes then a 2-byte character: the character does not fit.
        let long = format!("{}é", "a".repeat(31));
        assert_eq!(FirmwareName::truncated(&long).as_str(), "a".repeat(31));
        assert_eq!(FirmwareName::truncated("ok*rest").as_str(), "ok");
    }

    #[test]
    fn status_maps_to_sample_flags() {
        use crate::sample_flags as f;
        let s = Sample {
            status: status::KNOWN | 0x8000,
            ..Sample::default()
        };
        assert_eq!(
            s.sample_flags(),
            f::BASE_SATURATED
                | f::MASS_SATURATED
                | f::SOURCE_GAP
                | f::SIMULATED
                | f::COIL_ON
                | f::WATCHDOG
        );
        let s = Sample {
            status: status::COIL_ON,
            ..Sample::default()
        };
        assert_eq!(s.sample_flags(), f::COIL_ON);
    }

    #[test]
    fn levels_and_scaling() {
        assert_eq!(CoilCommand::level_from_fraction(1.0), 65535);
        assert_eq!(CoilCommand::level_from_fraction(2.0), 65535);
        assert_eq!(CoilCommand::level_from_fraction(-1.0), 0);
        assert_eq!(CoilCommand::level_from_fraction(f64::NAN), 0);
        let c = CoilCommand {
            on: false,
            level: 1000,
            ..CoilCommand::default()
        };
        assert_eq!(c.effective_level(), 0);
        let h = Hello::new(FirmwareName::EMPTY, 16, 2.5, 10_000);
        assert_eq!(h.volts_per_count(), 2.5 / 32768.0);
        assert_eq!(h.period_us(), 100);
        assert_eq!(h.watchdog_ms, DEFAULT_WATCHDOG_MS);
    }
}
