//! Arbitrary byte streams, cut at arbitrary points, through the ASCII line decoder. Input:
//! a seed byte (bit 7: checksum required; the rest: where to cut), then the stream.
#![no_main]

use libfuzzer_sys::fuzz_target;
use rig_fuzz::{Framing, check_stream};
use rig_protocol::wire::{
    AsciiDecoder, ChecksumPolicy, DecodeError, Format, Heartbeat, Message, ascii, binary,
};

/// Blank lines are skipped; everything else is one line's outcome.
fn model_with(line: &[u8], policy: ChecksumPolicy) -> Option<Result<Message, DecodeError>> {
    (!line.is_empty() && line != b"\r").then(|| ascii::parse_line(line, policy))
}

fn optional(line: &[u8]) -> Option<Result<Message, DecodeError>> {
    model_with(line, ChecksumPolicy::Optional)
}

fn required(line: &[u8]) -> Option<Result<Message, DecodeError>> {
    model_with(line, ChecksumPolicy::Required)
}

/// A present `*HH` matches the XOR of the bytes before it; the message's own encodings
/// (with and without checksum, and binary) decode back to it.
fn check_frame(line: &[u8], msg: &Message) {
    let line = line.strip_suffix(b"\r").unwrap_or(line);
    if let Some(star) = line.iter().position(|&b| b == b'*') {
        let hex = std::str::from_utf8(&line[star + 1..]).expect("a checksum is two hex digits");
        let sum = u8::from_str_radix(hex, 16).expect("a checksum is two hex digits");
        assert_eq!(ascii::checksum(&line[..star]), sum, "{line:02x?}");
    }
    let mut buf = [0u8; ascii::MAX_ENCODED_LEN];
    let n = ascii::encode(msg, &mut buf).expect("a decoded message encodes");
    assert_eq!(
        ascii::parse_line(&buf[..n - 1], ChecksumPolicy::Required).as_ref(),
        Ok(msg)
    );
    let n = ascii::encode_plain(msg, &mut buf).expect("a decoded message encodes");
    assert_eq!(
        ascii::parse_line(&buf[..n - 1], ChecksumPolicy::Optional).as_ref(),
        Ok(msg)
    );
    let b = Format::Binary
        .encoded(msg)
        .expect("a decoded message encodes in binary");
    assert_eq!(binary::decode_frame(&b[..b.len() - 1]).as_ref(), Ok(msg));
}

fn probe() -> Vec<u8> {
    Format::Ascii
        .encoded(&Heartbeat { seq: 42 }.into())
        .unwrap()
        .to_vec()
}

fn framing(policy: ChecksumPolicy) -> Framing<AsciiDecoder> {
    let (decoder, model): (fn() -> AsciiDecoder, _) = match policy {
        ChecksumPolicy::Optional => (AsciiDecoder::new as fn() -> _, optional as fn(&[u8]) -> _),
        ChecksumPolicy::Required => (
            || AsciiDecoder::with_policy(ChecksumPolicy::Required),
            required as fn(&[u8]) -> _,
        ),
    };
    Framing {
        decoder,
        delimiter: b'\n',
        max_len: ascii::MAX_LINE_LEN,
        model,
        check_frame,
        probe,
    }
}

fuzz_target!(|data: &[u8]| {
    if let Some((&seed, stream)) = data.split_first() {
        let policy = if seed & 0x80 != 0 {
            ChecksumPolicy::Required
        } else {
            ChecksumPolicy::Optional
        };
        check_stream(&framing(policy), seed & 0x7f, stream);
    }
});
