//! Delimiter-based reassembly into a fixed buffer, shared by both formats.

use super::DecodeStats;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Mode {
    /// Collecting a frame into the buffer.
    Collect,
    /// Skipping to the next delimiter: the frame outgrew the buffer, or a resync was asked.
    Skip,
}

/// What one byte did.
pub(crate) enum Step<'a> {
    /// Nothing complete yet.
    Pending,
    /// A delimiter ended these bytes (possibly none).
    Frame(&'a [u8]),
    /// The current frame just outgrew the buffer; it is dropped up to the next delimiter.
    Overflow,
}

#[derive(Debug, Clone)]
pub(crate) struct Framer<const N: usize> {
    buf: [u8; N],
    len: usize,
    mode: Mode,
}

impl<const N: usize> Framer<N> {
    pub(crate) const fn new() -> Self {
        Framer {
            buf: [0; N],
            len: 0,
            mode: Mode::Collect,
        }
    }

    pub(crate) fn feed(&mut self, byte: u8, delimiter: u8, stats: &mut DecodeStats) -> Step<'_> {
        stats.bytes_received += 1;
        if byte == delimiter {
            let len = core::mem::take(&mut self.len);
            return match core::mem::replace(&mut self.mode, Mode::Collect) {
                Mode::Collect => Step::Frame(&self.buf[..len]),
                Mode::Skip => Step::Pending,
            };
        }
        match self.mode {
            Mode::Skip => {
                stats.bytes_discarded += 1;
                Step::Pending
            }
            Mode::Collect => match self.buf.get_mut(self.len) {
                Some(slot) => {
                    *slot = byte;
                    self.len += 1;
                    Step::Pending
                }
                None => {
                    stats.bytes_discarded += self.len as u64 + 1;
                    self.len = 0;
                    self.mode = Mode::Skip;
                    Step::Overflow
                }
            },
        }
    }

    pub(crate) fn resync(&mut self, stats: &mut DecodeStats) {
        stats.bytes_discarded += self.len as u64;
        self.len = 0;
        self.mode = Mode::Skip;
    }

    pub(crate) fn pending(&self) -> usize {
        self.len
    }
}
