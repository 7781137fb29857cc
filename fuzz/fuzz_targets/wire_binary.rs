//! Arbitrary byte streams, cut at arbitrary points, through the binary (COBS + CRC-16)
//! decoder. Input: a cut seed byte, then the stream.
#![no_main]

use libfuzzer_sys::fuzz_target;
use rig_fuzz::{Framing, check_stream};
use rig_protocol::wire::{BinaryDecoder, Format, Message, Sample, binary, cobs, crc16};

fn model(segment: &[u8]) -> Option<Result<Message, rig_protocol::wire::DecodeError>> {
    (!segment.is_empty()).then(|| binary::decode_frame(segment))
}

/// Offset of the firmware name in a Hello frame (type byte, then the body of PROTOCOL.md
/// part 2, 3.1).
const NAME_AT: usize = 1 + 15;

fn unstuffed(stuffed: &[u8]) -> Vec<u8> {
    let mut frame = [0u8; binary::MAX_FRAME_LEN];
    let n = cobs::decode(stuffed, &mut frame).expect("a decoded frame unstuffs");
    frame[..n].to_vec()
}

/// The frame passes its CRC (checked here again on the unstuffed bytes) and re-encodes to
/// the very bytes received, except where PROTOCOL.md lets them differ: "the receiver
/// ignores the padding bytes" after a Hello's firmware name (the CRC covers them).
fn check_frame(segment: &[u8], msg: &Message) {
    let mut frame = unstuffed(segment);
    let n = frame.len();
    let (covered, crc) = frame.split_at(n - 2);
    assert_eq!(crc16(covered).to_le_bytes(), crc, "CRC of {segment:02x?}");
    let again = Format::Binary
        .encoded(msg)
        .expect("a decoded message encodes");
    let again = &again[..again.len() - 1];
    if let Message::Hello(h) = msg {
        let mut expected = unstuffed(again);
        let m = expected.len();
        frame[NAME_AT + h.firmware.len()..].fill(0);
        expected[NAME_AT + h.firmware.len()..m].fill(0);
        assert_eq!(frame, expected, "re-encoding of {msg:?}");
    } else {
        assert_eq!(again, segment, "re-encoding of {msg:?}");
    }
}

fn probe() -> Vec<u8> {
    let s = Sample {
        seq: 7,
        t_us: 700,
        base: -3,
        mass: 5,
        status: 0,
    };
    Format::Binary.encoded(&s.into()).unwrap().to_vec()
}

const FRAMING: Framing<BinaryDecoder> = Framing {
    decoder: BinaryDecoder::new,
    delimiter: 0,
    max_len: binary::MAX_STUFFED_LEN,
    model,
    check_frame,
    probe,
};

fuzz_target!(|data: &[u8]| {
    if let Some((&seed, stream)) = data.split_first() {
        check_stream(&FRAMING, seed, stream);
    }
});
