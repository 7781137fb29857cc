//! ASCII format for simple boards: one message per `\n`-terminated line (`\r\n` accepted).
//!
//! ```text
//! sample       <seq>,<t_us>,<base>,<mass>[,<status>]     status decimal or 0x-hex
//! hello        H,<version>,<firmware>,<channels>,<adc_bits>,<vref_volts>,<rate_hz>[,<watchdog_ms>]
//! coil command C,<seq>,<answers>,<state 0|1>[,<level>]
//! heartbeat    B,<seq>
//! hello req.   ?
//! ```
//!
//! Any line may end in `*HH`: the XOR of every byte before the `*`, as two hex digits. Blank
//! lines are ignored. The grammar is strict (no spaces, no `+`), so a board that prints with
//! `printf("%lu,%lu,%ld,%ld\n", ...)` conforms and damage rarely yields a valid line.

use core::fmt::{self, Write as _};

use super::framer::{Framer, Step};
use super::{
    CoilCommand, DEFAULT_WATCHDOG_MS, DecodeError, DecodeStats, EncodeError, FirmwareName,
    Heartbeat, Hello, Message, Sample, StreamDecoder,
};

/// The longest line accepted, bytes before the `\n` (a `\r` included); longer ones are
/// dropped as oversize.
pub const MAX_LINE_LEN: usize = 128;

/// The longest line [`encode`] writes, `\n` included.
pub const MAX_ENCODED_LEN: usize = 96;

/// Whether lines must carry a `*HH` checksum.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum ChecksumPolicy {
    /// Lines with and without a checksum are accepted (a present checksum must match).
    #[default]
    Optional,
    /// Lines without a checksum are framing errors. Use it with a board known to send
    /// checksums: it turns a line cut short by a lost byte into an error instead of a sample.
    Required,
}

/// The NMEA-style checksum: XOR of all bytes.
pub fn checksum(bytes: &[u8]) -> u8 {
    bytes.iter().fold(0, |acc, b| acc ^ b)
}

/// Encodes `msg` as one line with a checksum and `\n`; returns the length.
pub fn encode(msg: &Message, out: &mut [u8]) -> Result<usize, EncodeError> {
    encode_line(msg, true, out)
}

/// Encodes `msg` as one line without checksum (what the simplest boards send).
pub fn encode_plain(msg: &Message, out: &mut [u8]) -> Result<usize, EncodeError> {
    encode_line(msg, false, out)
}

fn encode_line(msg: &Message, with_checksum: bool, out: &mut [u8]) -> Result<usize, EncodeError> {
    if let Some(field) = msg.invalid_field() {
        return Err(EncodeError::BadField(field));
    }
    let mut w = Cursor { buf: out, pos: 0 };
    write_body(msg, &mut w).map_err(|_| EncodeError::BufferTooSmall)?;
    let body_len = w.pos;
    if with_checksum {
        let sum = checksum(&w.buf[..body_len]);
        write!(w, "*{sum:02X}").map_err(|_| EncodeError::BufferTooSmall)?;
    }
    w.write_str("\n").map_err(|_| EncodeError::BufferTooSmall)?;
    Ok(w.pos)
}

fn write_body(msg: &Message, w: &mut Cursor<'_>) -> fmt::Result {
    match msg {
        Message::Sample(s) => write!(
            w,
            "{},{},{},{},0x{:04X}",
            s.seq, s.t_us, s.base, s.mass, s.status
        ),
        Message::Hello(h) => {
            write!(
                w,
                "H,{},{},{},{},",
                h.version, h.firmware, h.channels, h.adc_bits
            )?;
            write_f32(w, h.vref_volts)?;
            write!(w, ",{},{}", h.rate_hz, h.watchdog_ms)
        }
        Message::CoilCommand(c) => {
            write!(w, "C,{},{},{},{}", c.seq, c.answers, c.on as u8, c.level)
        }
        Message::Heartbeat(h) => write!(w, "B,{}", h.seq),
        Message::HelloRequest => w.write_str("?"),
    }
}

/// Writes the shortest text that parses back to `v`, in plain notation for the magnitudes a
/// reference voltage has and in exponent notation otherwise (Rust's plain notation never
/// switches to an exponent, so 1e-38 would take 47 characters).
fn write_f32(w: &mut Cursor<'_>, v: f32) -> fmt::Result {
    if v == 0.0 || (1e-5..1e9).contains(&v.abs()) {
        write!(w, "{v}")
    } else {
        write!(w, "{v:e}")
    }
}

struct Cursor<'a> {
    buf: &'a mut [u8],
    pos: usize,
}

impl fmt::Write for Cursor<'_> {
    fn write_str(&mut self, s: &str) -> fmt::Result {
        let end = self.pos + s.len();
        let dst = self.buf.get_mut(self.pos..end).ok_or(fmt::Error)?;
        dst.copy_from_slice(s.as_bytes());
        self.pos = end;
        Ok(())
    }
}

/// Decodes one line (without its `\n`; a trailing `\r` is allowed).
pub fn parse_line(line: &[u8], policy: ChecksumPolicy) -> Result<Message, DecodeError> {
    let line = line.strip_suffix(b"\r").unwrap_or(line);
    let body = match line.iter().position(|&b| b == b'*') {
        Some(star) => {
            let (body, tail) = line.split_at(star);
            let [b'*', hi, lo] = *tail else {
                return Err(DecodeError::Malformed("checksum"));
            };
            let received = hex_digit(hi)
                .zip(hex_digit(lo))
                .map(|(h, l)| (h << 4) | l)
                .ok_or(DecodeError::Malformed("checksum"))?;
            let computed = checksum(body);
            if received != computed {
                return Err(DecodeError::Checksum { received, computed });
            }
            body
        }
        None if policy == ChecksumPolicy::Required => return Err(DecodeError::MissingChecksum),
        None => line,
    };

    const MAX_FIELDS: usize = 8;
    let mut fields: [&[u8]; MAX_FIELDS] = [&[]; MAX_FIELDS];
    let mut n = 0;
    for field in body.split(|&b| b == b',') {
        let slot = fields
            .get_mut(n)
            .ok_or(DecodeError::Malformed("too many fields"))?;
        *slot = field;
        n += 1;
    }
    let Some((tag, rest)) = fields[..n].split_first() else {
        return Err(DecodeError::Malformed("empty line"));
    };
    match *tag {
        [] => Err(DecodeError::Malformed("missing tag")),
        [d, ..] if d.is_ascii_digit() => parse_sample(&fields[..n]),
        b"H" => parse_hello(rest),
        b"C" => parse_coil(rest),
        b"B" => match rest {
            [seq] => Ok(Message::Heartbeat(Heartbeat {
                seq: uint(seq, "seq")?,
            })),
            _ => Err(DecodeError::Malformed("field count")),
        },
        b"?" if rest.is_empty() => Ok(Message::HelloRequest),
        b"?" => Err(DecodeError::Malformed("field count")),
        [first, ..] => Err(DecodeError::UnknownType(*first)),
    }
}

fn parse_sample(f: &[&[u8]]) -> Result<Message, DecodeError> {
    let (seq, t_us, base, mass, status) = match *f {
        [seq, t, base, mass] => (seq, t, base, mass, None),
        [seq, t, base, mass, status] => (seq, t, base, mass, Some(status)),
        _ => return Err(DecodeError::Malformed("field count")),
    };
    Ok(Message::Sample(Sample {
        seq: uint(seq, "seq")?,
        t_us: uint(t_us, "t_us")?,
        base: int(base, "base")?,
        mass: int(mass, "mass")?,
        status: match status {
            Some(s) => dec_or_hex_u16(s).ok_or(DecodeError::Malformed("status"))?,
            None => 0,
        },
    }))
}

fn parse_hello(f: &[&[u8]]) -> Result<Message, DecodeError> {
    let (version, firmware, channels, adc_bits, vref, rate, watchdog) = match *f {
        [v, fw, ch, bits, vref, rate] => (v, fw, ch, bits, vref, rate, None),
        [v, fw, ch, bits, vref, rate, wd] => (v, fw, ch, bits, vref, rate, Some(wd)),
        _ => return Err(DecodeError::Malformed("field count")),
    };
    let hello = Hello {
        version: uint(version, "version")?,
        firmware: FirmwareName::from_bytes(firmware)
            .map_err(|_| DecodeError::BadField("firmware"))?,
        channels: uint(channels, "channels")?,
        adc_bits: uint(adc_bits, "adc_bits")?,
        vref_volts: core::str::from_utf8(vref)
            .ok()
            .and_then(|s| s.parse::<f32>().ok())
            .ok_or(DecodeError::Malformed("vref_volts"))?,
        rate_hz: uint(rate, "rate_hz")?,
        watchdog_ms: match watchdog {
            Some(wd) => uint(wd, "watchdog_ms")?,
            None => DEFAULT_WATCHDOG_MS,
        },
    };
    if let Some(field) = hello.invalid_field() {
        return Err(DecodeError::BadField(field));
    }
    Ok(Message::Hello(hello))
}

fn parse_coil(f: &[&[u8]]) -> Result<Message, DecodeError> {
    let (seq, answers, state, level) = match *f {
        [seq, answers, state] => (seq, answers, state, None),
        [seq, answers, state, level] => (seq, answers, state, Some(level)),
        _ => return Err(DecodeError::Malformed("field count")),
    };
    let on = match state {
        b"0" => false,
        b"1" => true,
        _ => return Err(DecodeError::Malformed("state")),
    };
    let level = match level {
        Some(l) => uint(l, "level")?,
        None if on => u16::MAX,
        None => 0,
    };
    Ok(Message::CoilCommand(CoilCommand {
        seq: uint(seq, "seq")?,
        answers: uint(answers, "answers")?,
        on,
        level,
    }))
}

fn hex_digit(b: u8) -> Option<u8> {
    (b as char).to_digit(16).map(|d| d as u8)
}

/// Plain decimal digits, at least one, no sign; `None` on overflow.
fn decimal(f: &[u8]) -> Option<u64> {
    if f.is_empty() {
        return None;
    }
    f.iter().try_fold(0u64, |acc, &b| {
        let d = (b as char).to_digit(10)?;
        acc.checked_mul(10)?.checked_add(d as u64)
    })
}

fn uint<T: TryFrom<u64>>(f: &[u8], name: &'static str) -> Result<T, DecodeError> {
    decimal(f)
        .and_then(|v| T::try_from(v).ok())
        .ok_or(DecodeError::Malformed(name))
}

fn int(f: &[u8], name: &'static str) -> Result<i32, DecodeError> {
    let value = match f.strip_prefix(b"-") {
        Some(digits) => decimal(digits)
            .and_then(|m| i64::try_from(m).ok())
            .map(|m| -m),
        None => decimal(f).and_then(|m| i64::try_from(m).ok()),
    };
    value
        .and_then(|v| i32::try_from(v).ok())
        .ok_or(DecodeError::Malformed(name))
}

fn dec_or_hex_u16(f: &[u8]) -> Option<u16> {
    match f.strip_prefix(b"0x").or_else(|| f.strip_prefix(b"0X")) {
        Some(hex) if (1..=4).contains(&hex.len()) => hex
            .iter()
            .try_fold(0u16, |acc, &b| Some((acc << 4) | hex_digit(b)? as u16)),
        Some(_) => None,
        None => decimal(f).and_then(|v| u16::try_from(v).ok()),
    }
}

/// Streaming decoder of ASCII lines.
#[derive(Debug, Clone)]
pub struct AsciiDecoder {
    framer: Framer<MAX_LINE_LEN>,
    policy: ChecksumPolicy,
    stats: DecodeStats,
}

impl AsciiDecoder {
    /// A decoder accepting lines with or without checksum.
    pub fn new() -> Self {
        Self::with_policy(ChecksumPolicy::Optional)
    }

    /// A decoder with the given checksum policy.
    pub fn with_policy(policy: ChecksumPolicy) -> Self {
        AsciiDecoder {
            framer: Framer::new(),
            policy,
            stats: DecodeStats::default(),
        }
    }

    /// The checksum policy.
    pub fn policy(&self) -> ChecksumPolicy {
        self.policy
    }

    /// Changes the checksum policy from the next line on (e.g. to `Required` once the
    /// board's first lines came with checksums).
    pub fn set_policy(&mut self, policy: ChecksumPolicy) {
        self.policy = policy;
    }
}

impl Default for AsciiDecoder {
    fn default() -> Self {
        Self::new()
    }
}

impl StreamDecoder for AsciiDecoder {
    fn feed(&mut self, byte: u8) -> Option<Result<Message, DecodeError>> {
        match self.framer.feed(byte, b'\n', &mut self.stats) {
            Step::Pending => None,
            Step::Frame(raw) => {
                if raw.is_empty() || raw == b"\r" {
                    return None;
                }
                let result = parse_line(raw, self.policy);
                self.stats.count(&result, raw.len());
                Some(result)
            }
            Step::Overflow => {
                let e = DecodeError::Oversize { max: MAX_LINE_LEN };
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
