//! The serial wire format between a DAQ board and the host (encode/decode only, no I/O).
//!
//! The board streams [`Message::Hello`] and [`Message::Sample`]; the host answers with
//! [`Message::CoilCommand`], [`Message::Heartbeat`] and [`Message::HelloRequest`]. Two encodings
//! carry the same messages:
//!
//! - [`binary`]: `type | body | crc16` frames, COBS-stuffed, delimited by 0x00;
//! - [`ascii`]: one line per message, with an optional NMEA-style `*HH` checksum.
//!
//! Both sides use the same code: [`Format`] encodes, [`Decoder`] (or [`BinaryDecoder`],
//! [`AsciiDecoder`] directly, all [`StreamDecoder`]s) decodes a byte stream in any chunking,
//! never allocates after construction, never panics, resynchronises after damage and counts
//! what it dropped in [`DecodeStats`]. [`SampleUnwrapper`] extends the board's wrapping 32-bit
//! sequence numbers and µs timestamps to the u64 sequence numbers and ns used elsewhere.
//!
//! The board-side specification is `protocol/PROTOCOL.md (part 2)`.

pub mod ascii;
pub mod binary;
pub mod cobs;
mod crc;
mod framer;
mod message;
mod unwrap;

#[cfg(test)]
mod tests;

use core::fmt;
use core::str::FromStr;

pub use ascii::{AsciiDecoder, ChecksumPolicy};
pub use binary::BinaryDecoder;
pub use cobs::CobsError;
pub use crc::{CRC16_INIT, crc16, crc16_update};
pub use message::{
    CoilCommand, Direction, FIRMWARE_NAME_LEN, FirmwareName, FirmwareNameError, Heartbeat, Hello,
    Message, Sample, body_len, status, type_code,
};
pub use unwrap::{SampleUnwrapper, UnwrappedSample, Unwrapper};

/// Version of the wire protocol, sent in [`Hello::version`].
pub const WIRE_VERSION: u16 = 1;

/// The board's watchdog time when nothing else is configured, ms.
pub const DEFAULT_WATCHDOG_MS: u16 = 100;

/// The longest interval between two heartbeats the host may leave, ms.
pub const HEARTBEAT_INTERVAL_MS: u16 = 20;

/// The longest encoding of any message in either format, bytes (delimiter included).
pub const MAX_ENCODED_LEN: usize = if binary::MAX_ENCODED_LEN > ascii::MAX_ENCODED_LEN {
    binary::MAX_ENCODED_LEN
} else {
    ascii::MAX_ENCODED_LEN
};

/// Why a message could not be encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum EncodeError {
    /// The output buffer is too small ([`MAX_ENCODED_LEN`] always suffices).
    #[error("output buffer too small for the encoded message")]
    BufferTooSmall,
    /// A field holds a value the decoder would refuse (e.g. a non-finite reference voltage).
    #[error("field {0} holds a value that cannot be sent")]
    BadField(&'static str),
}

/// Why a frame or line was dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// Bad COBS stuffing (binary).
    #[error("bad COBS stuffing: {0}")]
    Cobs(CobsError),
    /// Longer than the longest valid frame or line; dropped up to the next delimiter.
    #[error("frame longer than {max} bytes")]
    Oversize {
        /// The limit, bytes.
        max: usize,
    },
    /// Too short to hold a type and a CRC (binary).
    #[error("frame of {len} bytes is too short")]
    TooShort {
        /// Unstuffed length, bytes.
        len: usize,
    },
    /// The CRC does not match (binary).
    #[error("CRC mismatch: frame says {received:#06x}, computed {computed:#06x}")]
    Crc {
        /// CRC carried by the frame.
        received: u16,
        /// CRC of the frame's bytes.
        computed: u16,
    },
    /// Intact frame of an unknown type, or a line with an unknown tag (first byte).
    #[error("unknown message type {0:#04x}")]
    UnknownType(u8),
    /// Intact frame whose body length is wrong for its type (binary).
    #[error("message type {type_code:#04x} with a {len}-byte body, expected {expected}")]
    BadLength {
        /// Type code.
        type_code: u8,
        /// Body length received.
        len: usize,
        /// Body length of the type.
        expected: usize,
    },
    /// A field holds a value outside its range.
    #[error("bad value in field {0}")]
    BadField(&'static str),
    /// The `*HH` checksum does not match (ASCII).
    #[error("checksum mismatch: line says {received:#04x}, computed {computed:#04x}")]
    Checksum {
        /// Checksum carried by the line.
        received: u8,
        /// XOR of the line's bytes.
        computed: u8,
    },
    /// A line without a checksum where [`ChecksumPolicy::Required`] (ASCII).
    #[error("line has no checksum")]
    MissingChecksum,
    /// A line that does not follow the grammar (ASCII); names the part that failed.
    #[error("malformed line: {0}")]
    Malformed(&'static str),
}

impl DecodeError {
    /// True for a CRC or checksum mismatch: the bytes were damaged in transit.
    pub fn is_integrity(&self) -> bool {
        matches!(self, DecodeError::Crc { .. } | DecodeError::Checksum { .. })
    }
}

/// What a decoder has seen since construction.
///
/// Every byte fed is counted in `bytes_received`; bytes of dropped frames or lines (their
/// delimiter excluded) and bytes skipped while hunting for a delimiter in `bytes_discarded`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash)]
pub struct DecodeStats {
    /// Intact frames (binary) or lines (ASCII) that decoded into a message.
    pub frames_ok: u64,
    /// Frames with a wrong CRC, lines with a wrong checksum.
    pub crc_errors: u64,
    /// Every other dropped frame or line: bad stuffing, too short, oversize, unknown type,
    /// wrong length, bad field, malformed or (when required) unchecked line.
    pub framing_errors: u64,
    /// Of `framing_errors`: frames or lines longer than the maximum.
    pub oversize: u64,
    /// Of `framing_errors`: intact frames of an unknown type, lines with an unknown tag
    /// (a hint that the two sides speak different protocol versions).
    pub unknown_type: u64,
    /// Bytes fed to the decoder.
    pub bytes_received: u64,
    /// Bytes dropped (see the type's documentation).
    pub bytes_discarded: u64,
}

impl DecodeStats {
    /// All dropped frames or lines.
    pub fn errors(&self) -> u64 {
        self.crc_errors + self.framing_errors
    }

    fn count(&mut self, result: &Result<Message, DecodeError>, frame_len: usize) {
        match result {
            Ok(_) => self.frames_ok += 1,
            Err(e) => {
                self.count_error(e);
                self.bytes_discarded += frame_len as u64;
            }
        }
    }

    fn count_error(&mut self, e: &DecodeError) {
        if e.is_integrity() {
            self.crc_errors += 1;
        } else {
            self.framing_errors += 1;
        }
        match e {
            DecodeError::Oversize { .. } => self.oversize += 1,
            DecodeError::UnknownType(_) => self.unknown_type += 1,
            _ => {}
        }
    }
}

/// A streaming decoder of either format.
///
/// Bytes go in one at a time ([`StreamDecoder::feed`]) or in slices of any size
/// ([`StreamDecoder::push`]); a frame split across calls is reassembled. Nothing allocates
/// and no input can make it panic.
pub trait StreamDecoder {
    /// Takes one byte; returns the outcome when it completes a frame or line (a message, or
    /// why the frame was dropped), `None` otherwise.
    fn feed(&mut self, byte: u8) -> Option<Result<Message, DecodeError>>;

    /// Counters since construction.
    fn stats(&self) -> &DecodeStats;

    /// Drops the partial frame and skips bytes up to the next delimiter without counting an
    /// error: call it after opening a port onto a board that is already streaming, whose
    /// first bytes are the tail of a frame.
    fn resync(&mut self);

    /// Bytes of the current partial frame or line.
    fn pending(&self) -> usize;

    /// Feeds `bytes`, handing every outcome to `on_result`.
    fn push_results<F>(&mut self, bytes: &[u8], mut on_result: F)
    where
        Self: Sized,
        F: FnMut(Result<Message, DecodeError>),
    {
        for &b in bytes {
            if let Some(r) = self.feed(b) {
                on_result(r);
            }
        }
    }

    /// Feeds `bytes`, handing every decoded message to `on_message` (drops are only counted).
    fn push<F>(&mut self, bytes: &[u8], mut on_message: F)
    where
        Self: Sized,
        F: FnMut(Message),
    {
        self.push_results(bytes, |r| {
            if let Ok(m) = r {
                on_message(m)
            }
        });
    }

    /// An iterator over the outcomes of feeding `bytes`.
    fn decode<'a>(&'a mut self, bytes: &'a [u8]) -> Decoded<'a, Self>
    where
        Self: Sized,
    {
        Decoded {
            decoder: self,
            bytes: bytes.iter(),
        }
    }
}

/// Iterator returned by [`StreamDecoder::decode`]. Bytes it did not reach stay unfed.
pub struct Decoded<'a, D> {
    decoder: &'a mut D,
    bytes: core::slice::Iter<'a, u8>,
}

impl<D: StreamDecoder> Iterator for Decoded<'_, D> {
    type Item = Result<Message, DecodeError>;

    fn next(&mut self) -> Option<Self::Item> {
        for &b in self.bytes.by_ref() {
            if let Some(r) = self.decoder.feed(b) {
                return Some(r);
            }
        }
        None
    }
}

/// The two encodings.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum Format {
    /// COBS-framed binary with CRC-16 ([`binary`]).
    #[default]
    Binary,
    /// Text lines ([`ascii`]).
    Ascii,
}

impl Format {
    /// Both formats.
    pub const ALL: [Format; 2] = [Format::Binary, Format::Ascii];

    /// Encodes `msg` (delimiter included) into `out`; returns the length.
    pub fn encode(self, msg: &Message, out: &mut [u8]) -> Result<usize, EncodeError> {
        match self {
            Format::Binary => binary::encode(msg, out),
            Format::Ascii => ascii::encode(msg, out),
        }
    }

    /// Appends the encoding of `msg` to `out`; returns the length appended.
    pub fn encode_to_vec(self, msg: &Message, out: &mut Vec<u8>) -> Result<usize, EncodeError> {
        let e = self.encoded(msg)?;
        out.extend_from_slice(&e);
        Ok(e.len())
    }

    /// The encoding of `msg` in a stack buffer (no allocation).
    pub fn encoded(self, msg: &Message) -> Result<Encoded, EncodeError> {
        let mut e = Encoded {
            bytes: [0; MAX_ENCODED_LEN],
            len: 0,
        };
        e.len = self.encode(msg, &mut e.bytes)?;
        Ok(e)
    }

    /// The longest encoding of a message in this format, bytes.
    pub const fn max_encoded_len(self) -> usize {
        match self {
            Format::Binary => binary::MAX_ENCODED_LEN,
            Format::Ascii => ascii::MAX_ENCODED_LEN,
        }
    }

    /// A fresh decoder of this format (default settings).
    pub fn decoder(self) -> Decoder {
        Decoder::new(self)
    }

    /// `"binary"` or `"ascii"`.
    pub const fn as_str(self) -> &'static str {
        match self {
            Format::Binary => "binary",
            Format::Ascii => "ascii",
        }
    }

    /// The number used in [`crate::DaqStatus::format`]: 0 binary, 1 ASCII.
    pub const fn as_u32(self) -> u32 {
        match self {
            Format::Binary => 0,
            Format::Ascii => 1,
        }
    }
}

impl fmt::Display for Format {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A name that is not a [`Format`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("unknown wire format (expected \"binary\" or \"ascii\")")]
pub struct UnknownFormat;

impl FromStr for Format {
    type Err = UnknownFormat;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.to_ascii_lowercase().as_str() {
            "binary" | "bin" => Ok(Format::Binary),
            "ascii" | "text" => Ok(Format::Ascii),
            _ => Err(UnknownFormat),
        }
    }
}

/// One encoded message in a stack buffer; dereferences to its bytes.
#[derive(Clone, Copy)]
pub struct Encoded {
    bytes: [u8; MAX_ENCODED_LEN],
    len: usize,
}

impl Encoded {
    /// The encoded bytes, delimiter included.
    pub fn as_bytes(&self) -> &[u8] {
        &self.bytes[..self.len]
    }
}

impl core::ops::Deref for Encoded {
    type Target = [u8];

    fn deref(&self) -> &[u8] {
        self.as_bytes()
    }
}

impl AsRef<[u8]> for Encoded {
    fn as_ref(&self) -> &[u8] {
        self.as_bytes()
    }
}

impl fmt::Debug for Encoded {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Encoded({:02x?})", self.as_bytes())
    }
}

/// A decoder of the format chosen at run time.
#[derive(Debug, Clone)]
pub enum Decoder {
    /// Binary frames.
    Binary(BinaryDecoder),
    /// ASCII lines.
    Ascii(AsciiDecoder),
}

impl Decoder {
    /// A fresh decoder of `format` with default settings.
    pub fn new(format: Format) -> Self {
        match format {
            Format::Binary => Decoder::Binary(BinaryDecoder::new()),
            Format::Ascii => Decoder::Ascii(AsciiDecoder::new()),
        }
    }

    /// The format decoded.
    pub fn format(&self) -> Format {
        match self {
            Decoder::Binary(_) => Format::Binary,
            Decoder::Ascii(_) => Format::Ascii,
        }
    }
}

impl StreamDecoder for Decoder {
    fn feed(&mut self, byte: u8) -> Option<Result<Message, DecodeError>> {
        match self {
            Decoder::Binary(d) => d.feed(byte),
            Decoder::Ascii(d) => d.feed(byte),
        }
    }

    fn stats(&self) -> &DecodeStats {
        match self {
            Decoder::Binary(d) => d.stats(),
            Decoder::Ascii(d) => d.stats(),
        }
    }

    fn resync(&mut self) {
        match self {
            Decoder::Binary(d) => d.resync(),
            Decoder::Ascii(d) => d.resync(),
        }
    }

    fn pending(&self) -> usize {
        match self {
            Decoder::Binary(d) => d.pending(),
            Decoder::Ascii(d) => d.pending(),
        }
    }
}
