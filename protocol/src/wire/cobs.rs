//! Consistent Overhead Byte Stuffing (Cheshire & Baker, 1999) with 0x00 as the delimiter.
//!
//! The encoding is the canonical one: a block of 254 non-zero bytes that ends the data is not
//! followed by an empty `0x01` block. The decoder also accepts that `0x01`, since some
//! published encoders emit it.

/// Why bytes could not be stuffed or unstuffed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum CobsError {
    /// The output buffer is too small.
    #[error("COBS output buffer too small")]
    Overflow,
    /// A 0x00 inside stuffed data (it can only be the delimiter).
    #[error("zero byte inside a COBS frame")]
    ZeroByte,
    /// A code byte announces more bytes than the frame holds.
    #[error("COBS block runs past the end of the frame")]
    Truncated,
}

/// An upper bound on the stuffed length of `n` bytes (without the delimiter).
pub const fn max_encoded_len(n: usize) -> usize {
    n + n / 254 + 1
}

/// Stuffs `src` into `dst` (no delimiter is written); returns the stuffed length.
pub fn encode(src: &[u8], dst: &mut [u8]) -> Result<usize, CobsError> {
    fn put(dst: &mut [u8], at: usize, b: u8) -> Result<(), CobsError> {
        *dst.get_mut(at).ok_or(CobsError::Overflow)? = b;
        Ok(())
    }
    let mut code_at = 0;
    let mut out = 1;
    let mut code: u8 = 1;
    let mut open = true;
    for (i, &b) in src.iter().enumerate() {
        if b != 0 {
            put(dst, out, b)?;
            out += 1;
            code += 1;
        }
        if b == 0 || code == 0xFF {
            put(dst, code_at, code)?;
            code = 1;
            // A full block at the very end needs no empty block after it.
            if b == 0 || i + 1 < src.len() {
                code_at = out;
                out += 1;
            } else {
                open = false;
            }
        }
    }
    if open {
        put(dst, code_at, code)?;
    }
    Ok(out)
}

/// Unstuffs `src` (one frame, without its delimiter) into `dst`; returns the data length.
pub fn decode(src: &[u8], dst: &mut [u8]) -> Result<usize, CobsError> {
    let mut i = 0;
    let mut out = 0;
    while let Some(&code) = src.get(i) {
        if code == 0 {
            return Err(CobsError::ZeroByte);
        }
        i += 1;
        let block = src
            .get(i..i + code as usize - 1)
            .ok_or(CobsError::Truncated)?;
        let room = dst
            .get_mut(out..out + block.len())
            .ok_or(CobsError::Overflow)?;
        if block.contains(&0) {
            return Err(CobsError::ZeroByte);
        }
        room.copy_from_slice(block);
        out += block.len();
        i += block.len();
        if code != 0xFF && i < src.len() {
            *dst.get_mut(out).ok_or(CobsError::Overflow)? = 0;
            out += 1;
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn round_trip(data: &[u8]) -> Vec<u8> {
        let mut stuffed = vec![0u8; max_encoded_len(data.len())];
        let n = encode(data, &mut stuffed).unwrap();
        stuffed.truncate(n);
        assert!(
            !stuffed.contains(&0),
            "stuffed data holds a zero: {stuffed:02x?}"
        );
        let mut back = vec![0u8; data.len()];
        let m = decode(&stuffed, &mut back).unwrap();
        assert_eq!(&back[..m], data);
        stuffed
    }

    #[test]
    fn known_vectors() {
        // The examples of the COBS literature (Wikipedia "Consistent Overhead Byte Stuffing").
        assert_eq!(round_trip(&[]), [0x01]);
        assert_eq!(round_trip(&[0x00]), [0x01, 0x01]);
        assert_eq!(round_trip(&[0x00, 0x00]), [0x01, 0x01, 0x01]);
        assert_eq!(round_trip(&[0x00, 0x11, 0x00]), [0x01, 0x02, 0x11, 0x01]);
        assert_eq!(
            round_trip(&[0x11, 0x22, 0x00, 0x33]),
            [0x03, 0x11, 0x22, 0x02, 0x33]
        );
        assert_eq!(
            round_trip(&[0x11, 0x00, 0x00, 0x00]),
            [0x02, 0x11, 0x01, 0x01, 0x01]
        );
    }

    #[test]
    fn long_runs() {
        let run254: Vec<u8> = (1..=254).collect();
        let s = round_trip(&run254);
        assert_eq!(s.len(), 255);
        assert_eq!(s[0], 0xFF);

        let run255: Vec<u8> = (1..=255).collect();
        let s = round_trip(&run255);
        assert_eq!(s.len(), 257);
        assert_eq!((s[0], s[255], s[256]), (0xFF, 0x02, 0xFF));

        let mut lead0 = vec![0u8];
        lead0.extend(1..=254u8);
        let s = round_trip(&lead0);
        assert_eq!((s[0], s[1], s.len()), (0x01, 0xFF, 256));

        let mut trail0: Vec<u8> = (1..=254).collect();
        trail0.push(0);
        let s = round_trip(&trail0);
        assert_eq!((s[0], s[255], s[256], s.len()), (0xFF, 0x01, 0x01, 257));

        for len in [253, 254, 255, 256, 508, 509, 510, 1000] {
            let ones = vec![0x55u8; len];
            let s = round_trip(&ones);
            assert!(s.len() <= max_encoded_len(len));
        }
    }

    #[test]
    fn many_zeros() {
        round_trip(&[0u8; 300]);
        let mixed: Vec<u8> = (0..600)
            .map(|i| if i % 3 == 0 { 0 } else { i as u8 | 1 })
            .collect();
        round_trip(&mixed);
    }

    #[test]
    fn accepts_trailing_empty_block() {
        let mut s = vec![0xFFu8];
        s.extend(1..=254u8);
        s.push(0x01);
        let mut back = [0u8; 300];
        assert_eq!(decode(&s, &mut back), Ok(254));
    }

    #[test]
    fn errors() {
        let mut out = [0u8; 8];
        assert_eq!(decode(&[0x03, 0x11], &mut out), Err(CobsError::Truncated));
        assert_eq!(
            decode(&[0x03, 0x11, 0x00], &mut out),
            Err(CobsError::ZeroByte)
        );
        assert_eq!(
            decode(&[0x02, 0x11, 0x00], &mut out),
            Err(CobsError::ZeroByte)
        );
        assert_eq!(
            decode(&[0x09, 1, 2, 3, 4, 5, 6, 7, 8], &mut out[..4]),
            Err(CobsError::Overflow)
        );
        assert_eq!(encode(&[1, 2, 3], &mut out[..3]), Err(CobsError::Overflow));
        assert_eq!(encode(&[1, 2, 3], &mut out[..4]), Ok(4));
    }
}
