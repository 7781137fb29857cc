//! Binary format: `type: u8 | body | crc16: u16 LE`, COBS-stuffed, each frame followed by 0x00.
//!
//! The CRC ([`crc16`]) covers the type byte and the body, before stuffing. All
//! fields are little-endian; body layouts are in `protocol/PROTOCOL.md (part 2)`.

use super::framer::{Framer, Step};
use super::message::{FIRMWARE_NAME_LEN, body_len, type_code};
use super::{
    CoilCommand, DecodeError, DecodeStats, EncodeError, FirmwareName, Heartbeat, Hello, Message,
    Sample, StreamDecoder, cobs, crc16,
};

/// The longest unstuffed frame (type, Hello body, CRC), bytes.
pub const MAX_FRAME_LEN: usize = 1 + body_len::MAX + 2;

/// The longest stuffed frame (without its delimiter), bytes; longer ones are oversize.
pub const MAX_STUFFED_LEN: usize = cobs::max_encoded_len(MAX_FRAME_LEN);

/// The longest encoded message (stuffed frame and delimiter), bytes.
pub const MAX_ENCODED_LEN: usize = MAX_STUFFED_LEN + 1;

/// Writes the unstuffed frame of `msg` (type, body, CRC) into `out`; returns its length.
pub fn unstuffed_frame(msg: &Message, out: &mut [u8; MAX_FRAME_LEN]) -> Result<usize, EncodeError> {
    if let Some(field) = msg.invalid_field() {
        return Err(EncodeError::BadField(field));
    }
    let mut w = Writer { buf: out, pos: 0 };
    w.u8(msg.type_code());
    match msg {
        Message::Hello(h) => {
            w.u16(h.version);
            w.u8(h.channels);
            w.u8(h.adc_bits);
            w.bytes(&h.vref_volts.to_le_bytes());
            w.u32(h.rate_hz);
            w.u16(h.watchdog_ms);
            w.u8(h.firmware.len() as u8);
            w.bytes(h.firmware.padded());
        }
        Message::Sample(s) => {
            w.u32(s.seq);
            w.u32(s.t_us);
            w.bytes(&s.base.to_le_bytes());
            w.bytes(&s.mass.to_le_bytes());
            w.u16(s.status);
        }
        Message::CoilCommand(c) => {
            w.u32(c.seq);
            w.u32(c.answers);
            w.u8(c.on as u8);
            w.u16(c.level);
        }
        Message::Heartbeat(h) => w.u32(h.seq),
        Message::HelloRequest => {}
    }
    let crc = crc16(&w.buf[..w.pos]);
    w.u16(crc);
    Ok(w.pos)
}

/// Encodes `msg` into `out`: stuffed frame, then the 0x00 delimiter. Returns the length.
pub fn encode(msg: &Message, out: &mut [u8]) -> Result<usize, EncodeError> {
    let mut frame = [0u8; MAX_FRAME_LEN];
    let n = unstuffed_frame(msg, &mut frame)?;
    let stuffed = cobs::encode(&frame[..n], out).map_err(|_| EncodeError::BufferTooSmall)?;
    *out.get_mut(stuffed).ok_or(EncodeError::BufferTooSmall)? = 0;
    Ok(stuffed + 1)
}

/// Appends the encoding of `msg` to `out`; returns the length appended.
pub fn encode_to_vec(msg: &Message, out: &mut Vec<u8>) -> Result<usize, EncodeError> {
    let mut buf = [0u8; MAX_ENCODED_LEN];
    let n = encode(msg, &mut buf)?;
    out.extend_from_slice(&buf[..n]);
    Ok(n)
}

/// Decodes one stuffed frame (the bytes between two delimiters).
pub fn decode_frame(stuffed: &[u8]) -> Result<Message, DecodeError> {
    if stuffed.len() > MAX_STUFFED_LEN {
        return Err(DecodeError::Oversize {
            max: MAX_STUFFED_LEN,
        });
    }
    let mut frame = [0u8; MAX_FRAME_LEN];
    let n = cobs::decode(stuffed, &mut frame).map_err(DecodeError::Cobs)?;
    parse_unstuffed(&frame[..n])
}

/// Decodes one unstuffed frame: checks the CRC, then the type and its body length, then the
/// fields. The CRC comes first so that line noise shows as CRC errors, and an unknown type
/// or a wrong length with an intact CRC points at a protocol mismatch instead.
pub fn parse_unstuffed(frame: &[u8]) -> Result<Message, DecodeError> {
    let Some((covered, crc_bytes)) = frame.split_last_chunk::<2>().filter(|(c, _)| !c.is_empty())
    else {
        return Err(DecodeError::TooShort { len: frame.len() });
    };
    let received = u16::from_le_bytes(*crc_bytes);
    let computed = crc16(covered);
    if received != computed {
        return Err(DecodeError::Crc { received, computed });
    }
    let (&code, body) = covered
        .split_first()
        .ok_or(DecodeError::TooShort { len: frame.len() })?;
    let expected = body_len::of(code).ok_or(DecodeError::UnknownType(code))?;
    if body.len() != expected {
        return Err(DecodeError::BadLength {
            type_code: code,
            len: body.len(),
            expected,
        });
    }
    let mut r = Reader { buf: body, pos: 0 };
    let msg = match code {
        type_code::HELLO => {
            let version = r.u16();
            let channels = r.u8();
            let adc_bits = r.u8();
            let vref_volts = f32::from_le_bytes(r.array());
            let rate_hz = r.u32();
            let watchdog_ms = r.u16();
            let name_len = r.u8() as usize;
            let name: [u8; FIRMWARE_NAME_LEN] = r.array();
            let firmware = name
                .get(..name_len)
                .and_then(|b| FirmwareName::from_bytes(b).ok())
                .ok_or(DecodeError::BadField("firmware"))?;
            let hello = Hello {
                version,
                firmware,
                channels,
                adc_bits,
                vref_volts,
                rate_hz,
                watchdog_ms,
            };
            if let Some(field) = hello.invalid_field() {
                return Err(DecodeError::BadField(field));
            }
            Message::Hello(hello)
        }
        type_code::SAMPLE => Message::Sample(Sample {
            seq: r.u32(),
            t_us: r.u32(),
            base: i32::from_le_bytes(r.array()),
            mass: i32::from_le_bytes(r.array()),
            status: r.u16(),
        }),
        type_code::COIL_COMMAND => {
            let seq = r.u32();
            let answers = r.u32();
            let on = match r.u8() {
                0 => false,
                1 => true,
                _ => return Err(DecodeError::BadField("state")),
            };
            Message::CoilCommand(CoilCommand {
                seq,
                answers,
                on,
                level: r.u16(),
            })
        }
        type_code::HEARTBEAT => Message::Heartbeat(Heartbeat { seq: r.u32() }),
        _ => Message::HelloRequest,
    };
    Ok(msg)
}

struct Writer<'a> {
    buf: &'a mut [u8; MAX_FRAME_LEN],
    pos: usize,
}

impl Writer<'_> {
    // Every message fits MAX_FRAME_LEN by construction (pinned by a test), so a write past
    // the end cannot happen; `get_mut` keeps that from ever being a panic.
    fn bytes(&mut self, b: &[u8]) {
        if let Some(dst) = self.buf.get_mut(self.pos..self.pos + b.len()) {
            dst.copy_from_slice(b);
        }
        self.pos += b.len();
    }
    fn u8(&mut self, v: u8) {
        self.bytes(&[v]);
    }
    fn u16(&mut self, v: u16) {
        self.bytes(&v.to_le_bytes());
    }
    fn u32(&mut self, v: u32) {
        self.bytes(&v.to_le_bytes());
    }
}

struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl Reader<'_> {
    // The body length was checked against the type before reading, so the zero fallback is
    // unreachable; it only keeps the decoder panic-free by construction.
    fn array<const N: usize>(&mut self) -> [u8; N] {
        let out = self
            .buf
            .get(self.pos..self.pos + N)
            .and_then(|s| <[u8; N]>::try_from(s).ok())
            .unwrap_or([0; N]);
        self.pos += N;
        out
    }
    fn u8(&mut self) -> u8 {
        self.array::<1>()[0]
    }
    fn u16(&mut self) -> u16 {
        u16::from_le_bytes(self.array())
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.array())
    }
}

/// Streaming decoder of binary frames.
///
/// Starts synchronised (the first byte is taken as the start of a frame); empty frames
/// (consecutive delimiters) are ignored, so a board may send a 0x00 at any time, e.g. at
/// start-up to terminate whatever the host saw before.
#[derive(Debug, Clone)]
pub struct BinaryDecoder {
    framer: Framer<MAX_STUFFED_LEN>,
    stats: DecodeStats,
}

impl BinaryDecoder {
    /// A decoder expecting a frame start.
    pub fn new() -> Self {
        BinaryDecoder {
            framer: Framer::new(),
            stats: DecodeStats::default(),
        }
    }
}

impl Default for BinaryDecoder {
    fn default() -> Self {
        Self::new()
    }
}

impl StreamDecoder for BinaryDecoder {
    fn feed(&mut self, byte: u8) -> Option<Result<Message, DecodeError>> {
        match self.framer.feed(byte, 0x00, &mut self.stats) {
            Step::Pending => None,
            Step::Frame([]) => None,
            Step::Frame(stuffed) => {
                let result = decode_frame(stuffed);
                self.stats.count(&result, stuffed.len());
                Some(result)
            }
            Step::Overflow => {
                let e = DecodeError::Oversize {
                    max: MAX_STUFFED_LEN,
                };
                self.stats.count_error(&e);
                Some(Err(e))
            }
        }
    }

    fn stats(&self) -> &DecodeStats {
        &self.stats
    }

    fn resync(&mut self) {
        self.framer.resync(&mut self.stats);
    }

    fn pending(&self) -> usize {
        self.framer.pending()
    }
}
