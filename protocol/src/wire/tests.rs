//! Tests of both formats through the public API: examples of the specification, round trips,
//! error counting, and property tests of streaming, garbage and corruption.

use super::*;
use proptest::collection::vec;
use proptest::prelude::*;
use proptest::test_runner::Config as ProptestConfig;

const SPEC: &str = include_str!("../../PROTOCOL.md");

fn hex(bytes: &[u8]) -> String {
    bytes
        .iter()
        .map(|b| format!("{b:02X}"))
        .collect::<Vec<_>>()
        .join(" ")
}

fn example_sample() -> Message {
    Message::Sample(Sample {
        seq: 1234,
        t_us: 123_456,
        base: -1000,
        mass: 2047,
        status: status::COIL_ON,
    })
}

fn example_command() -> Message {
    Message::CoilCommand(CoilCommand {
        seq: 57,
        answers: 1234,
        on: true,
        level: 65535,
    })
}

fn example_hello() -> Message {
    Message::Hello(Hello::new(
        FirmwareName::new("sisr-daq 1.0").unwrap(),
        16,
        2.5,
        10_000,
    ))
}

fn all_examples() -> [Message; 5] {
    [
        example_hello(),
        example_sample(),
        example_command(),
        Message::Heartbeat(Heartbeat { seq: 9 }),
        Message::HelloRequest,
    ]
}

fn unstuffed(msg: &Message) -> Vec<u8> {
    let mut f = [0u8; binary::MAX_FRAME_LEN];
    let n = binary::unstuffed_frame(msg, &mut f).unwrap();
    f[..n].to_vec()
}

fn decode_all<D: StreamDecoder>(d: &mut D, bytes: &[u8]) -> Vec<Message> {
    let mut out = Vec::new();
    d.push(bytes, |m| out.push(m));
    out
}

// ---------------------------------------------------------------------------------------
// The examples printed in PROTOCOL.md: exact bytes, and present in the document.

#[test]
fn spec_sample_example() {
    let m = example_sample();
    let raw = unstuffed(&m);
    assert_eq!(
        raw,
        [
            0x02, 0xD2, 0x04, 0x00, 0x00, 0x40, 0xE2, 0x01, 0x00, 0x18, 0xFC, 0xFF, 0xFF, 0xFF,
            0x07, 0x00, 0x00, 0x10, 0x00, 0x5C, 0x5C
        ]
    );
    let enc = Format::Binary.encoded(&m).unwrap();
    assert_eq!(
        &*enc,
        [
            0x04, 0x02, 0xD2, 0x04, 0x01, 0x04, 0x40, 0xE2, 0x01, 0x07, 0x18, 0xFC, 0xFF, 0xFF,
            0xFF, 0x07, 0x01, 0x02, 0x10, 0x03, 0x5C, 0x5C, 0x00
        ]
    );
    assert!(SPEC.contains(&hex(&raw)), "spec lacks the unstuffed Sample");
    assert!(SPEC.contains(&hex(&enc)), "spec lacks the encoded Sample");
}

#[test]
fn spec_command_example() {
    let m = example_command();
    let raw = unstuffed(&m);
    assert_eq!(
        raw,
        [
            0x10, 0x39, 0x00, 0x00, 0x00, 0xD2, 0x04, 0x00, 0x00, 0x01, 0xFF, 0xFF, 0x3A, 0x3B
        ]
    );
    let enc = Format::Binary.encoded(&m).unwrap();
    assert_eq!(
        &*enc,
        [
            0x03, 0x10, 0x39, 0x01, 0x01, 0x03, 0xD2, 0x04, 0x01, 0x06, 0x01, 0xFF, 0xFF, 0x3A,
            0x3B, 0x00
        ]
    );
    assert!(
        SPEC.contains(&hex(&raw)),
        "spec lacks the unstuffed CoilCommand"
    );
    assert!(
        SPEC.contains(&hex(&enc)),
        "spec lacks the encoded CoilCommand"
    );
}

#[test]
fn spec_other_binary_examples() {
    for m in [
        example_hello(),
        Message::Heartbeat(Heartbeat { seq: 9 }),
        Message::HelloRequest,
    ] {
        let enc = Format::Binary.encoded(&m).unwrap();
        assert!(
            SPEC.contains(&hex(&enc)),
            "spec lacks the encoded {}",
            m.name()
        );
    }
}

#[test]
fn spec_ascii_examples() {
    for m in all_examples() {
        let line = Format::Ascii.encoded(&m).unwrap();
        let text = core::str::from_utf8(&line).unwrap().trim_end();
        assert!(SPEC.contains(text), "spec lacks the line {text:?}");
    }
    assert_eq!(
        &*Format::Ascii.encoded(&example_sample()).unwrap(),
        b"1234,123456,-1000,2047,0x0010*67\n"
    );
    assert_eq!(
        &*Format::Ascii.encoded(&example_command()).unwrap(),
        b"C,57,1234,1,65535*44\n"
    );
    // The spec's examples of other accepted spellings decode as it says.
    let lines: &[(&[u8], Message)] = &[
        (
            b"1234,123456,-1000,2047\r\n",
            Message::Sample(Sample {
                status: 0,
                ..sample_of(example_sample())
            }),
        ),
        (b"1234,123456,-1000,2047,16\n", example_sample()),
        (b"C,57,1234,1\n", example_command()),
        (b"H,1,sisr-daq 1.0,2,16,2.5,10000\n", example_hello()),
    ];
    for (line, want) in lines {
        let text = core::str::from_utf8(line).unwrap().trim_end();
        assert!(SPEC.contains(text), "spec lacks the line {text:?}");
        let mut d = AsciiDecoder::new();
        assert_eq!(decode_all(&mut d, line), [*want], "{text}");
    }
}

fn sample_of(m: Message) -> Sample {
    match m {
        Message::Sample(s) => s,
        _ => unreachable!("not a sample"),
    }
}

#[test]
fn spec_constants() {
    assert!(SPEC.contains(&format!("WIRE_VERSION = {WIRE_VERSION}")));
    assert!(SPEC.contains(&format!("{MAX}", MAX = binary::MAX_ENCODED_LEN)));
    assert!(SPEC.contains(&format!("{} bytes", ascii::MAX_LINE_LEN)));
    let types = [
        (type_code::HELLO, body_len::HELLO),
        (type_code::SAMPLE, body_len::SAMPLE),
        (type_code::COIL_COMMAND, body_len::COIL_COMMAND),
        (type_code::HEARTBEAT, body_len::HEARTBEAT),
        (type_code::HELLO_REQUEST, body_len::HELLO_REQUEST),
    ];
    for (code, len) in types {
        let row = format!("| `0x{code:02X}` |");
        let line = SPEC
            .lines()
            .find(|l| l.contains(&row))
            .unwrap_or_else(|| panic!("spec lacks type 0x{code:02X}"));
        assert!(
            line.contains(&format!("| {len} |")),
            "spec: wrong length for 0x{code:02X}"
        );
    }
}

// ---------------------------------------------------------------------------------------
// Round trips and limits.

#[test]
fn every_message_round_trips_in_both_formats() {
    let extremes = [
        Message::Sample(Sample {
            seq: u32::MAX,
            t_us: u32::MAX,
            base: i32::MIN,
            mass: i32::MAX,
            status: u16::MAX,
        }),
        Message::Sample(Sample::default()),
        Message::CoilCommand(CoilCommand {
            seq: u32::MAX,
            answers: 0,
            on: false,
            level: 12345,
        }),
        Message::Hello(Hello {
            version: u16::MAX,
            firmware: FirmwareName::new(&"é".repeat(16)).unwrap(),
            channels: 255,
            adc_bits: 32,
            vref_volts: -1.175_494_4e-38,
            rate_hz: u32::MAX,
            watchdog_ms: u16::MAX,
        }),
        Message::Hello(Hello {
            firmware: FirmwareName::EMPTY,
            vref_volts: 1.0e-45,
            ..Hello::new(FirmwareName::EMPTY, 1, 0.0, 0)
        }),
        Message::Hello(Hello::new(FirmwareName::EMPTY, 24, f32::MAX, 1)),
    ];
    for m in all_examples().iter().chain(&extremes) {
        for format in Format::ALL {
            let enc = format.encoded(m).unwrap();
            assert!(enc.len() <= format.max_encoded_len(), "{format} {m:?}");
            let mut d = Decoder::new(format);
            assert_eq!(decode_all(&mut d, &enc), [*m], "{format}");
            assert_eq!(d.stats().frames_ok, 1);
            assert_eq!(d.stats().errors(), 0);
            let mut v = vec![0xAA];
            assert_eq!(format.encode_to_vec(m, &mut v), Ok(enc.len()));
            assert_eq!(&v[1..], &*enc);
        }
        let mut buf = [0u8; ascii::MAX_ENCODED_LEN];
        let n = ascii::encode_plain(m, &mut buf).unwrap();
        assert!(!buf[..n].contains(&b'*'));
        assert_eq!(
            ascii::parse_line(&buf[..n - 1], ChecksumPolicy::Optional),
            Ok(*m)
        );
    }
}

#[test]
fn longest_messages_fit_the_limits() {
    let worst_hello = Message::Hello(Hello {
        version: u16::MAX,
        firmware: FirmwareName::new(&"x".repeat(32)).unwrap(),
        channels: 255,
        adc_bits: 32,
        vref_volts: -0.000_011_754_944,
        rate_hz: u32::MAX,
        watchdog_ms: u16::MAX,
    });
    let enc = Format::Binary.encoded(&worst_hello).unwrap();
    assert_eq!(enc.len(), binary::MAX_ENCODED_LEN);
    let line = Format::Ascii.encoded(&worst_hello).unwrap();
    assert!(line.len() <= ascii::MAX_ENCODED_LEN, "{} bytes", line.len());
    assert!(line.len() - 1 <= ascii::MAX_LINE_LEN);
}

#[test]
fn small_buffers_and_bad_fields_are_errors() {
    for m in all_examples() {
        for format in Format::ALL {
            let need = format.encoded(&m).unwrap().len();
            let mut buf = vec![0u8; need];
            for short in 0..need {
                assert_eq!(
                    format.encode(&m, &mut buf[..short]),
                    Err(EncodeError::BufferTooSmall)
                );
            }
            assert_eq!(format.encode(&m, &mut buf), Ok(need));
        }
    }
    let bad = Message::Hello(Hello::new(FirmwareName::EMPTY, 16, f32::NAN, 1));
    let bits = Message::Hello(Hello::new(FirmwareName::EMPTY, 0, 1.0, 1));
    for format in Format::ALL {
        assert_eq!(
            format.encoded(&bad).err(),
            Some(EncodeError::BadField("vref_volts"))
        );
        assert_eq!(
            format.encoded(&bits).err(),
            Some(EncodeError::BadField("adc_bits"))
        );
    }
}

#[test]
fn formats_parse_and_print() {
    for f in Format::ALL {
        assert_eq!(f.as_str().parse::<Format>(), Ok(f));
        assert_eq!(f.decoder().format(), f);
    }
    assert_eq!("ASCII".parse::<Format>(), Ok(Format::Ascii));
    assert!("cbor".parse::<Format>().is_err());
    assert_eq!(Format::Ascii.as_u32(), 1);
}

// ---------------------------------------------------------------------------------------
// Binary decoder: errors are counted and the stream recovers.

/// Stuffs `unstuffed` and appends the delimiter.
fn frame_of(unstuffed: &[u8]) -> Vec<u8> {
    let mut out = vec![0u8; cobs::max_encoded_len(unstuffed.len()) + 1];
    let n = cobs::encode(unstuffed, &mut out).unwrap();
    out.truncate(n);
    out.push(0);
    out
}

/// `code | body | valid crc`.
fn with_crc(code: u8, body: &[u8]) -> Vec<u8> {
    let mut f = vec![code];
    f.extend_from_slice(body);
    let crc = crc16(&f);
    f.extend_from_slice(&crc.to_le_bytes());
    f
}

fn binary_case(bad_frame: &[u8]) -> (Vec<Result<Message, DecodeError>>, DecodeStats) {
    let mut stream = bad_frame.to_vec();
    stream.extend_from_slice(&Format::Binary.encoded(&example_sample()).unwrap());
    let mut d = BinaryDecoder::new();
    let mut out = Vec::new();
    d.push_results(&stream, |r| out.push(r));
    assert_eq!(
        out.last(),
        Some(&Ok(example_sample())),
        "the next frame is lost"
    );
    assert_eq!(d.stats().frames_ok, 1);
    (out, *d.stats())
}

#[test]
fn wrong_crc_is_counted() {
    let mut raw = unstuffed(&example_command());
    let last = raw.len() - 1;
    raw[last] ^= 0x01;
    let (out, stats) = binary_case(&frame_of(&raw));
    assert!(matches!(out[0], Err(DecodeError::Crc { .. })));
    assert_eq!((stats.crc_errors, stats.framing_errors), (1, 0));
    assert_eq!(stats.bytes_discarded, frame_of(&raw).len() as u64 - 1);

    // A flipped body bit, too.
    let mut raw = unstuffed(&example_command());
    raw[3] ^= 0x40;
    let (_, stats) = binary_case(&frame_of(&raw));
    assert_eq!(stats.crc_errors, 1);
}

#[test]
fn unknown_type_is_counted() {
    let (out, stats) = binary_case(&frame_of(&with_crc(0x7F, &[1, 2, 3])));
    assert_eq!(out[0], Err(DecodeError::UnknownType(0x7F)));
    assert_eq!(
        (stats.framing_errors, stats.unknown_type, stats.crc_errors),
        (1, 1, 0)
    );
}

#[test]
fn wrong_body_length_is_counted() {
    for (code, len) in [
        (type_code::SAMPLE, body_len::SAMPLE - 1),
        (type_code::SAMPLE, body_len::SAMPLE + 1),
        (type_code::HELLO_REQUEST, 1),
        (type_code::HELLO, 0),
        (type_code::HEARTBEAT, 8),
    ] {
        let (out, stats) = binary_case(&frame_of(&with_crc(code, &vec![0x11; len])));
        assert!(
            matches!(out[0], Err(DecodeError::BadLength { type_code, len: l, .. }) if type_code == code && l == len),
            "{:?}",
            out[0]
        );
        assert_eq!(stats.framing_errors, 1);
    }
}

#[test]
fn bad_fields_are_counted() {
    let mut body = unstuffed(&example_command())[1..12].to_vec();
    body[8] = 2; // state
    let (out, _) = binary_case(&frame_of(&with_crc(type_code::COIL_COMMAND, &body)));
    assert_eq!(out[0], Err(DecodeError::BadField("state")));

    let hello = unstuffed(&example_hello());
    let body = &hello[1..hello.len() - 2];
    let mut long_name = body.to_vec();
    long_name[14] = 33;
    let mut bad_utf8 = body.to_vec();
    bad_utf8[15] = 0xFF;
    let mut nan = body.to_vec();
    nan[4..8].copy_from_slice(&f32::NAN.to_le_bytes());
    let mut comma = body.to_vec();
    comma[15] = b',';
    for (b, field) in [
        (long_name, "firmware"),
        (bad_utf8, "firmware"),
        (comma, "firmware"),
        (nan, "vref_volts"),
    ] {
        let (out, stats) = binary_case(&frame_of(&with_crc(type_code::HELLO, &b)));
        assert_eq!(out[0], Err(DecodeError::BadField(field)));
        assert_eq!(stats.framing_errors, 1);
    }
}

#[test]
fn bad_stuffing_and_runts_are_counted() {
    let cases: &[&[u8]] = &[
        &[0x05, 0x01, 0x02, 0x00], // block runs past the frame
        &[0x02, 0x12, 0x00],       // one byte: no room for a CRC
        &[0x01, 0x00],             // a lone zero byte
        &[0x03, 0x12, 0x83, 0x00], // two bytes
    ];
    for bad in cases {
        let (out, stats) = binary_case(bad);
        assert!(
            matches!(
                out[0],
                Err(DecodeError::Cobs(_) | DecodeError::TooShort { .. })
            ),
            "{bad:02X?}: {:?}",
            out[0]
        );
        assert_eq!((stats.framing_errors, stats.crc_errors), (1, 0));
    }
}

#[test]
fn oversize_frame_is_counted_and_skipped() {
    let mut stream = vec![0x42u8; 300];
    stream.push(0);
    stream.extend_from_slice(&Format::Binary.encoded(&example_sample()).unwrap());
    let mut d = BinaryDecoder::new();
    let mut out = Vec::new();
    d.push_results(&stream, |r| out.push(r));
    assert_eq!(
        out,
        [
            Err(DecodeError::Oversize {
                max: binary::MAX_STUFFED_LEN
            }),
            Ok(example_sample())
        ]
    );
    let s = d.stats();
    assert_eq!((s.oversize, s.framing_errors, s.frames_ok), (1, 1, 1));
    assert_eq!(s.bytes_discarded, 300);
    assert_eq!(s.bytes_received, stream.len() as u64);

    // A frame of exactly the maximum stuffed length is still taken in (and judged by CRC).
    let mut d = BinaryDecoder::new();
    let mut exact = vec![0x42u8; binary::MAX_STUFFED_LEN];
    exact.push(0);
    d.push(&exact, |_| {});
    assert_eq!((d.stats().oversize, d.stats().errors()), (0, 1));
}

#[test]
fn resync_and_empty_frames() {
    let enc = Format::Binary.encoded(&example_sample()).unwrap();
    let mut d = BinaryDecoder::new();
    // Connected mid-frame: the tail of a frame, then a whole one.
    d.resync();
    let mut stream = enc[7..].to_vec();
    stream.extend_from_slice(&[0, 0, 0]);
    stream.extend_from_slice(&enc);
    assert_eq!(decode_all(&mut d, &stream), [example_sample()]);
    assert_eq!(d.stats().errors(), 0);
    assert_eq!(d.stats().bytes_discarded, enc.len() as u64 - 8);
    // Without resync the tail is one counted error.
    let mut d = BinaryDecoder::new();
    assert_eq!(decode_all(&mut d, &stream), [example_sample()]);
    assert_eq!(d.stats().errors(), 1);
    // A partial frame is visible as pending.
    let mut d = BinaryDecoder::new();
    d.push(&enc[..5], |_| {});
    assert_eq!(d.pending(), 5);
}

#[test]
fn one_byte_at_a_time_and_iterator() {
    let mut stream = Vec::new();
    for m in all_examples() {
        Format::Binary.encode_to_vec(&m, &mut stream).unwrap();
    }
    let mut d = BinaryDecoder::new();
    let mut got = Vec::new();
    for &b in &stream {
        if let Some(r) = d.feed(b) {
            got.push(r.unwrap());
        }
    }
    assert_eq!(got, all_examples());
    let mut d = Decoder::new(Format::Binary);
    let got: Vec<_> = d.decode(&stream).map(Result::unwrap).collect();
    assert_eq!(got, all_examples());
}

// ---------------------------------------------------------------------------------------
// ASCII decoder.

fn ascii_results(
    policy: ChecksumPolicy,
    text: &[u8],
) -> (Vec<Result<Message, DecodeError>>, DecodeStats) {
    let mut d = AsciiDecoder::with_policy(policy);
    let mut out = Vec::new();
    d.push_results(text, |r| out.push(r));
    (out, *d.stats())
}

fn ascii_one(line: &str) -> Result<Message, DecodeError> {
    ascii::parse_line(line.as_bytes(), ChecksumPolicy::Optional)
}

#[test]
fn ascii_accepts_the_grammar() {
    let s = |seq, t_us, base, mass, status| {
        Ok(Message::Sample(Sample {
            seq,
            t_us,
            base,
            mass,
            status,
        }))
    };
    assert_eq!(ascii_one("1,2,3,4"), s(1, 2, 3, 4, 0));
    assert_eq!(ascii_one("1,2,-3,4,0x1F"), s(1, 2, -3, 4, 0x1F));
    assert_eq!(ascii_one("1,2,-3,4,0XffFF"), s(1, 2, -3, 4, 0xFFFF));
    assert_eq!(ascii_one("1,2,-3,4,65535"), s(1, 2, -3, 4, 0xFFFF));
    assert_eq!(ascii_one("007,2,-0,4\r"), s(7, 2, 0, 4, 0));
    assert_eq!(
        ascii_one("4294967295,4294967295,-2147483648,2147483647,0"),
        s(u32::MAX, u32::MAX, i32::MIN, i32::MAX, 0)
    );
    assert_eq!(ascii_one("1,2,3,4*28"), s(1, 2, 3, 4, 0));
    assert_eq!(ascii_one("1,2,3,4*28\r"), s(1, 2, 3, 4, 0));
    assert_eq!(ascii_one("?"), Ok(Message::HelloRequest));
    assert_eq!(
        ascii_one("B,0"),
        Ok(Message::Heartbeat(Heartbeat { seq: 0 }))
    );
    let c = |on, level| {
        Ok(Message::CoilCommand(CoilCommand {
            seq: 5,
            answers: 6,
            on,
            level,
        }))
    };
    assert_eq!(ascii_one("C,5,6,0"), c(false, 0));
    assert_eq!(ascii_one("C,5,6,1"), c(true, 65535));
    assert_eq!(ascii_one("C,5,6,1,300"), c(true, 300));
    assert_eq!(ascii_one("C,5,6,0,300"), c(false, 300));
    let Ok(Message::Hello(h)) = ascii_one("H,1,,2,24,3.3,5000,250") else {
        panic!("hello")
    };
    assert_eq!(
        (
            h.firmware.as_str(),
            h.adc_bits,
            h.vref_volts,
            h.rate_hz,
            h.watchdog_ms
        ),
        ("", 24, 3.3, 5000, 250)
    );
    let Ok(Message::Hello(h)) = ascii_one("H,1,µ board,2,24,3.3e0,5000") else {
        panic!("hello")
    };
    assert_eq!(
        (h.firmware.as_str(), h.watchdog_ms),
        ("µ board", DEFAULT_WATCHDOG_MS)
    );
}

#[test]
fn ascii_rejects_what_is_not_the_grammar() {
    use DecodeError::*;
    let cases: &[(&str, DecodeError)] = &[
        ("1,2,3", Malformed("field count")),
        ("1,2,3,4,5,6", Malformed("field count")),
        ("1,2,3,4,5,6,7,8,9", Malformed("too many fields")),
        ("1,2,3,", Malformed("mass")),
        ("1,2,+3,4", Malformed("base")),
        ("1,2,3 ,4", Malformed("base")),
        ("1,2,2147483648,4", Malformed("base")),
        ("1,2,-2147483649,4", Malformed("base")),
        ("1,2,--3,4", Malformed("base")),
        ("4294967296,2,3,4", Malformed("seq")),
        ("1,2,3,4,65536", Malformed("status")),
        ("1,2,3,4,0x12345", Malformed("status")),
        ("1,2,3,4,0x", Malformed("status")),
        ("1,2,3,4,0xG", Malformed("status")),
        ("1,2,3,4*7", Malformed("checksum")),
        ("1,2,3,4*280", Malformed("checksum")),
        ("1,2,3,4*0G", Malformed("checksum")),
        ("1,2,3,4**28", Malformed("checksum")),
        (
            "1,2,3,4*08",
            Checksum {
                received: 8,
                computed: 0x28,
            },
        ),
        ("C,1,2,2", Malformed("state")),
        ("C,1,2,1,65536", Malformed("level")),
        ("C,1,2", Malformed("field count")),
        ("B", Malformed("field count")),
        ("B,1,2", Malformed("field count")),
        ("?,1", Malformed("field count")),
        ("H,1,fw,2,16,nan,100", BadField("vref_volts")),
        ("H,1,fw,2,16,inf,100", BadField("vref_volts")),
        ("H,1,fw,2,16,volts,100", Malformed("vref_volts")),
        ("H,1,fw,2,0,2.5,100", BadField("adc_bits")),
        ("H,1,fw,2,33,2.5,100", BadField("adc_bits")),
        ("H,1,fw,2,16,2.5", Malformed("field count")),
        ("H,70000,fw,2,16,2.5,100", Malformed("version")),
        ("H,1,fw\u{7},2,16,2.5,100", BadField("firmware")),
        ("X,1", UnknownType(b'X')),
        ("h,1", UnknownType(b'h')),
        (",1,2,3", Malformed("missing tag")),
        ("1,2\r,3,4", Malformed("t_us")),
    ];
    for (line, want) in cases {
        assert_eq!(ascii_one(line), Err(*want), "{line:?}");
    }
    assert_eq!(
        ascii::parse_line(b"1,2,3,4", ChecksumPolicy::Required),
        Err(MissingChecksum)
    );
    assert!(ascii::parse_line(b"1,2,3,4*28", ChecksumPolicy::Required).is_ok());
    assert_eq!(
        ascii::parse_line(b"1,2,\xFF,4", ChecksumPolicy::Optional),
        Err(Malformed("base"))
    );
}

#[test]
fn ascii_counts_and_recovers() {
    let text = b"1,2,3,4*08\n\
                 1,2,3\n\
                 \n\r\n\
                 Z\n\
                 5,6,7,8\n";
    let (out, stats) = ascii_results(ChecksumPolicy::Optional, text);
    assert_eq!(out.len(), 4);
    assert_eq!(
        out.last(),
        Some(&Ok(Message::Sample(Sample {
            seq: 5,
            t_us: 6,
            base: 7,
            mass: 8,
            status: 0
        })))
    );
    assert_eq!(stats.frames_ok, 1);
    assert_eq!(stats.crc_errors, 1);
    assert_eq!((stats.framing_errors, stats.unknown_type), (2, 1));
    assert_eq!(stats.bytes_discarded, 10 + 5 + 1);
    assert_eq!(stats.bytes_received, text.len() as u64);

    let (_, stats) = ascii_results(ChecksumPolicy::Required, b"5,6,7,8\n");
    assert_eq!((stats.frames_ok, stats.framing_errors), (0, 1));
}

#[test]
fn ascii_overlong_line_is_counted_and_skipped() {
    let mut text = vec![b'1'; 1000];
    text.extend_from_slice(b"\n5,6,7,8\n");
    let (out, stats) = ascii_results(ChecksumPolicy::Optional, &text);
    assert_eq!(out.len(), 2);
    assert_eq!(
        out[0],
        Err(DecodeError::Oversize {
            max: ascii::MAX_LINE_LEN
        })
    );
    assert!(out[1].is_ok());
    assert_eq!(
        (stats.oversize, stats.framing_errors, stats.frames_ok),
        (1, 1, 1)
    );
    assert_eq!(stats.bytes_discarded, 1000);

    // The limit is inclusive: a line of exactly MAX_LINE_LEN bytes is parsed (and here
    // rejected as malformed, not as oversize).
    let mut text = vec![b'1'; ascii::MAX_LINE_LEN];
    text.push(b'\n');
    let (_, stats) = ascii_results(ChecksumPolicy::Optional, &text);
    assert_eq!((stats.oversize, stats.framing_errors), (0, 1));
}

#[test]
fn ascii_resync() {
    let mut d = AsciiDecoder::new();
    d.resync();
    let got = decode_all(&mut d, b"23,4,5\n1,2,3,4\n");
    assert_eq!(got.len(), 1);
    assert_eq!(d.stats().errors(), 0);
    assert_eq!(d.stats().bytes_discarded, 6);
    d.set_policy(ChecksumPolicy::Required);
    assert_eq!(d.policy(), ChecksumPolicy::Required);
}

// ---------------------------------------------------------------------------------------
// Property tests.

fn config() -> ProptestConfig {
    ProptestConfig {
        // PROPTEST_CASES=100000 turns the suite into a soak test.
        cases: std::env::var("PROPTEST_CASES")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(256),
        // Keeps the suite from writing regression files into the source tree; a failure
        // prints its minimal input, which belongs in a unit test.
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

fn arb_f32() -> impl Strategy<Value = f32> {
    use proptest::num::f32 as f;
    f::POSITIVE | f::NEGATIVE | f::NORMAL | f::SUBNORMAL | f::ZERO
}

fn arb_message() -> impl Strategy<Value = Message> {
    let hello = (
        any::<u16>(),
        "[ -)+\\--~µé€]{0,40}",
        any::<u8>(),
        1u8..=32,
        arb_f32(),
        any::<u32>(),
        any::<u16>(),
    )
        .prop_map(
            |(version, name, channels, adc_bits, vref_volts, rate_hz, watchdog_ms)| {
                Message::Hello(Hello {
                    version,
                    firmware: FirmwareName::truncated(&name),
                    channels,
                    adc_bits,
                    vref_volts,
                    rate_hz,
                    watchdog_ms,
                })
            },
        );
    let sample = (
        any::<u32>(),
        any::<u32>(),
        any::<i32>(),
        any::<i32>(),
        any::<u16>(),
    )
        .prop_map(|(seq, t_us, base, mass, status)| {
            Message::Sample(Sample {
                seq,
                t_us,
                base,
                mass,
                status,
            })
        });
    let coil = (any::<u32>(), any::<u32>(), any::<bool>(), any::<u16>()).prop_map(
        |(seq, answers, on, level)| {
            Message::CoilCommand(CoilCommand {
                seq,
                answers,
                on,
                level,
            })
        },
    );
    let heartbeat = any::<u32>().prop_map(|seq| Message::Heartbeat(Heartbeat { seq }));
    prop_oneof![
        1 => hello,
        6 => sample,
        3 => coil,
        1 => heartbeat,
        1 => Just(Message::HelloRequest),
    ]
}

/// Chunk sizes, used in turn: single bytes, small reads, and reads larger than the stream.
fn arb_chunks() -> impl Strategy<Value = Vec<usize>> {
    vec(prop_oneof![1usize..=3, 1usize..=64, 1usize..=4096], 1..16)
}

fn feed_chunked<D: StreamDecoder>(
    d: &mut D,
    bytes: &[u8],
    chunks: &[usize],
) -> (Vec<Message>, u64) {
    let mut msgs = Vec::new();
    let mut errs = 0;
    let mut rest = bytes;
    for &size in chunks.iter().cycle() {
        if rest.is_empty() {
            break;
        }
        let (now, later) = rest.split_at(size.min(rest.len()));
        d.push_results(now, |r| match r {
            Ok(m) => msgs.push(m),
            Err(_) => errs += 1,
        });
        rest = later;
    }
    (msgs, errs)
}

fn encode_stream(format: Format, msgs: &[Message]) -> (Vec<u8>, Vec<(usize, usize)>) {
    let mut stream = Vec::new();
    let mut spans = Vec::new();
    for m in msgs {
        let start = stream.len();
        format.encode_to_vec(m, &mut stream).unwrap();
        spans.push((start, stream.len()));
    }
    (stream, spans)
}

fn new_decoder(format: Format, policy: ChecksumPolicy) -> Decoder {
    match format {
        Format::Binary => Decoder::Binary(BinaryDecoder::new()),
        Format::Ascii => Decoder::Ascii(AsciiDecoder::with_policy(policy)),
    }
}

/// How many delimited units of `stream` pass an integrity check written independently of
/// the decoder: a CRC over the unstuffed bytes (binary), a matching or, where allowed, absent
/// checksum (ASCII). No decoder may yield more messages than this.
fn intact_units(format: Format, policy: ChecksumPolicy, stream: &[u8]) -> usize {
    let delimiter = match format {
        Format::Binary => 0x00,
        Format::Ascii => b'\n',
    };
    let units = stream.split(|&b| b == delimiter);
    // The last piece has no delimiter yet: it is not a unit.
    let complete = units.clone().count().saturating_sub(1);
    units
        .take(complete)
        .filter(|u| match format {
            Format::Binary => {
                let mut buf = vec![0u8; u.len()];
                match cobs::decode(u, &mut buf) {
                    Ok(n) if n >= 3 => {
                        crc16(&buf[..n - 2]) == u16::from_le_bytes([buf[n - 2], buf[n - 1]])
                    }
                    _ => false,
                }
            }
            Format::Ascii => {
                let line = u.strip_suffix(b"\r").unwrap_or(u);
                match line.iter().position(|&b| b == b'*') {
                    _ if line.is_empty() => false,
                    Some(p) => {
                        line.len() == p + 3
                            && core::str::from_utf8(&line[p + 1..])
                                .ok()
                                .and_then(|h| u8::from_str_radix(h, 16).ok())
                                == Some(line[..p].iter().fold(0, |a, b| a ^ b))
                    }
                    None => policy == ChecksumPolicy::Optional,
                }
            }
        })
        .count()
}

#[derive(Debug, Clone)]
enum Damage {
    Flip { at: usize, mask: u8 },
    Insert { at: usize, byte: u8 },
    Delete { at: usize },
}

fn arb_damage(delimiter: u8) -> impl Strategy<Value = Damage> {
    // Delimiters are inserted and flipped in often, since they are what splits frames.
    let byte = prop_oneof![3 => any::<u8>(), 1 => Just(delimiter)];
    prop_oneof![
        (any::<usize>(), 1u8..=255).prop_map(|(at, mask)| Damage::Flip { at, mask }),
        (any::<usize>(), byte).prop_map(|(at, byte)| Damage::Insert { at, byte }),
        any::<usize>().prop_map(|at| Damage::Delete { at }),
    ]
}

fn apply(region: &mut Vec<u8>, damage: &[Damage]) {
    for d in damage {
        match *d {
            Damage::Flip { at, mask } if !region.is_empty() => {
                let i = at % region.len();
                region[i] ^= mask;
            }
            Damage::Insert { at, byte } => {
                let i = at % (region.len() + 1);
                region.insert(i, byte);
            }
            Damage::Delete { at } if !region.is_empty() => {
                let i = at % region.len();
                region.remove(i);
            }
            _ => {}
        }
    }
}

fn check_round_trip(format: Format, plain: bool, msgs: &[Message], chunks: &[usize]) {
    let mut stream = Vec::new();
    for m in msgs {
        let mut buf = [0u8; MAX_ENCODED_LEN];
        let n = if plain {
            ascii::encode_plain(m, &mut buf).unwrap()
        } else {
            format.encode(m, &mut buf).unwrap()
        };
        stream.extend_from_slice(&buf[..n]);
    }
    let mut d = Decoder::new(format);
    let (got, errs) = feed_chunked(&mut d, &stream, chunks);
    assert_eq!(got, msgs);
    assert_eq!(errs, 0);
    let s = d.stats();
    assert_eq!(
        (s.frames_ok, s.errors(), s.bytes_discarded),
        (msgs.len() as u64, 0, 0)
    );
    assert_eq!(s.bytes_received, stream.len() as u64);
    assert_eq!(d.pending(), 0);
}

fn check_garbage(format: Format, policy: ChecksumPolicy, garbage: &[u8], chunks: &[usize]) {
    let mut d = new_decoder(format, policy);
    let (got, errs) = feed_chunked(&mut d, garbage, chunks);
    let s = *d.stats();
    assert!(got.len() <= intact_units(format, policy, garbage));
    assert_eq!(s.frames_ok, got.len() as u64);
    assert_eq!(s.errors(), errs);
    assert!(s.oversize + s.unknown_type <= s.framing_errors);
    assert_eq!(s.bytes_received, garbage.len() as u64);
    assert!(s.bytes_discarded + d.pending() as u64 <= garbage.len() as u64);

    // Whatever the garbage, a delimiter then a valid stream is decoded completely.
    let msgs = all_examples();
    let (valid, _) = encode_stream(format, &msgs);
    let mut tail = vec![match format {
        Format::Binary => 0x00,
        Format::Ascii => b'\n',
    }];
    tail.extend_from_slice(&valid);
    let (got, _) = feed_chunked(&mut d, &tail, chunks);
    // The garbage's last piece, now terminated, may itself be a valid message.
    assert!(
        got.ends_with(&msgs) && got.len() <= msgs.len() + 1,
        "{got:?}"
    );
}

fn check_corruption(
    format: Format,
    policy: ChecksumPolicy,
    msgs: &[Message],
    region: (usize, usize),
    damage: &[Damage],
    chunks: &[usize],
) {
    let (stream, spans) = encode_stream(format, msgs);
    let a = region.0 % (stream.len() + 1);
    let b = (a + region.1).min(stream.len());
    let mut damaged = stream[a..b].to_vec();
    apply(&mut damaged, damage);
    let delimiter = match format {
        Format::Binary => 0x00,
        Format::Ascii => b'\n',
    };
    // The closing delimiter stands for the next frame's: without it a frame whose own
    // delimiter was damaged would stay pending, neither received nor counted.
    let corrupted = [&stream[..a], &damaged[..], &stream[b..], &[delimiter]].concat();

    let mut d = new_decoder(format, policy);
    let (got, errs) = feed_chunked(&mut d, &corrupted, chunks);
    let stats = *d.stats();
    assert_eq!(stats.frames_ok, got.len() as u64);
    assert_eq!(stats.errors(), errs);

    // Frames wholly before the damage, and frames whose preceding delimiter lies after it.
    let before: Vec<Message> = spans
        .iter()
        .zip(msgs)
        .filter(|((_, end), _)| *end <= a)
        .map(|(_, m)| *m)
        .collect();
    let after: Vec<Message> = spans
        .iter()
        .zip(msgs)
        .filter(|((start, _), _)| *start > b)
        .map(|(_, m)| *m)
        .collect();
    let hit = &msgs[before.len()..msgs.len() - after.len()];

    assert!(
        got.len() >= before.len() + after.len(),
        "intact frames lost"
    );
    assert_eq!(
        &got[..before.len()],
        &before[..],
        "frames before the damage"
    );
    assert_eq!(
        &got[got.len() - after.len()..],
        &after[..],
        "frames after the damage"
    );

    // Frames in the damaged region come out unchanged, in order, or not at all; anything
    // else must have been a unit that really passes the integrity check (a collision the
    // CRC or checksum cannot see, not a decoder fault).
    let middle = &got[before.len()..got.len() - after.len()];
    let mut next = 0;
    let mut foreign = 0;
    for m in middle {
        match hit[next..].iter().position(|h| h == m) {
            Some(k) => next += k + 1,
            None => foreign += 1,
        }
    }
    let matched = middle.len() - foreign;
    let intact = intact_units(format, policy, &corrupted);
    assert!(
        got.len() <= intact,
        "{} messages from {intact} intact units",
        got.len()
    );
    let lost = hit.len() - matched;
    if lost > 0 {
        assert!(
            stats.errors() > 0 || foreign > 0,
            "a damaged frame vanished silently"
        );
    }
    if corrupted[..corrupted.len() - 1] == stream[..] {
        assert_eq!(got, msgs);
        assert_eq!(stats.errors(), 0);
    }
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn prop_binary_round_trip(msgs in vec(arb_message(), 0..40), chunks in arb_chunks()) {
        check_round_trip(Format::Binary, false, &msgs, &chunks);
    }

    #[test]
    fn prop_ascii_round_trip(
        msgs in vec(arb_message(), 0..40),
        chunks in arb_chunks(),
        plain in any::<bool>(),
    ) {
        check_round_trip(Format::Ascii, plain, &msgs, &chunks);
    }

    #[test]
    fn prop_binary_garbage(garbage in vec(any::<u8>(), 0..2000), chunks in arb_chunks()) {
        check_garbage(Format::Binary, ChecksumPolicy::Optional, &garbage, &chunks);
    }

    #[test]
    fn prop_binary_garbage_without_delimiter(
        garbage in vec(1u8..=255, 0..2000),
        chunks in arb_chunks(),
    ) {
        let mut d = BinaryDecoder::new();
        let (got, _) = feed_chunked(&mut d, &garbage, &chunks);
        prop_assert!(got.is_empty());
        let s = d.stats();
        prop_assert_eq!(s.errors(), s.oversize);
        prop_assert_eq!(s.oversize, u64::from(garbage.len() > binary::MAX_STUFFED_LEN));
        prop_assert_eq!(s.bytes_discarded + d.pending() as u64, garbage.len() as u64);
    }

    #[test]
    fn prop_ascii_garbage(
        garbage in vec(any::<u8>(), 0..2000),
        // Text-like garbage reaches the parser far more often than random bytes.
        text in "[0-9,xX*CBH?\\-\r\n]{0,400}",
        chunks in arb_chunks(),
        required in any::<bool>(),
    ) {
        let policy = if required { ChecksumPolicy::Required } else { ChecksumPolicy::Optional };
        check_garbage(Format::Ascii, policy, &garbage, &chunks);
        check_garbage(Format::Ascii, policy, text.as_bytes(), &chunks);
    }

    #[test]
    fn prop_ascii_garbage_without_newline(
        garbage in vec(any::<u8>(), 0..2000).prop_map(|mut v| {
            v.retain(|&b| b != b'\n');
            v
        }),
        chunks in arb_chunks(),
    ) {
        let mut d = AsciiDecoder::new();
        let (got, _) = feed_chunked(&mut d, &garbage, &chunks);
        prop_assert!(got.is_empty());
        prop_assert_eq!(d.stats().errors(), u64::from(garbage.len() > ascii::MAX_LINE_LEN));
    }

    #[test]
    fn prop_binary_corruption(
        msgs in vec(arb_message(), 1..30),
        region in (any::<usize>(), 0usize..40),
        damage in vec(arb_damage(0x00), 1..=3),
        chunks in arb_chunks(),
    ) {
        check_corruption(Format::Binary, ChecksumPolicy::Optional, &msgs, region, &damage, &chunks);
    }

    #[test]
    fn prop_ascii_corruption(
        msgs in vec(arb_message(), 1..30),
        region in (any::<usize>(), 0usize..40),
        damage in vec(arb_damage(b'\n'), 1..=3),
        chunks in arb_chunks(),
        required in any::<bool>(),
    ) {
        let policy = if required { ChecksumPolicy::Required } else { ChecksumPolicy::Optional };
        check_corruption(Format::Ascii, policy, &msgs, region, &damage, &chunks);
    }
}
