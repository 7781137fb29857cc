//! CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, xorout 0.
//!
//! Bitwise rather than table-driven: frames are at most 50 bytes and a board author can
//! check this against the C snippet in `PROTOCOL.md` line by line.

/// Initial register value.
pub const CRC16_INIT: u16 = 0xFFFF;

/// CRC of `data`.
pub fn crc16(data: &[u8]) -> u16 {
    crc16_update(CRC16_INIT, data)
}

/// Continues a CRC over more bytes (start from [`CRC16_INIT`]).
pub fn crc16_update(mut crc: u16, data: &[u8]) -> u16 {
    for &byte in data {
        crc ^= (byte as u16) << 8;
        for _ in 0..8 {
            crc = if crc & 0x8000 != 0 {
                (crc << 1) ^ 0x1021
            } else {
                crc << 1
            };
        }
    }
    crc
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn check_value() {
        assert_eq!(crc16(b"123456789"), 0x29B1);
    }

    #[test]
    fn empty_and_incremental() {
        assert_eq!(crc16(b""), 0xFFFF);
        let split = crc16_update(crc16(b"1234"), b"56789");
        assert_eq!(split, 0x29B1);
    }
}
