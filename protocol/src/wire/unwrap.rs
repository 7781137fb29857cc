//! Extension of the board's wrapping 32-bit counters to the 64-bit values used elsewhere.

use super::Sample;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
enum State {
    #[default]
    Fresh,
    /// The next raw value maps to this.
    Pinned(u64),
    Tracking {
        raw: u32,
        value: u64,
    },
}

/// Extends a wrapping u32 counter (sequence number, µs timer) to u64.
///
/// Each raw value is read as the u64 nearest to the previous result that has these low 32
/// bits, i.e. the step from the previous value is taken as a signed 32-bit difference. A
/// counter that advances by less than 2^31 between two calls is therefore followed across
/// any number of wraps, and a step backwards (a duplicate, or a board that restarted) shows
/// as a smaller result instead of a jump of four billion. The first value maps to itself.
/// A step backwards past zero cannot be represented and is read as a forward wrap.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Unwrapper {
    state: State,
}

impl Unwrapper {
    /// An unwrapper that maps the first value to itself.
    pub const fn new() -> Self {
        Unwrapper {
            state: State::Fresh,
        }
    }

    /// The u64 value `raw` stands for.
    pub fn extend(&mut self, raw: u32) -> u64 {
        let value = match self.state {
            State::Fresh => raw as u64,
            State::Pinned(v) => v,
            State::Tracking {
                raw: last_raw,
                value: last,
            } => {
                let forward = raw.wrapping_sub(last_raw);
                let signed = forward as i32 as i64;
                last.checked_add_signed(signed)
                    .unwrap_or(last.saturating_add(forward as u64))
            }
        };
        self.state = State::Tracking { raw, value };
        value
    }

    /// The last value returned, if any.
    pub fn last(&self) -> Option<u64> {
        match self.state {
            State::Tracking { value, .. } => Some(value),
            _ => None,
        }
    }

    /// Forgets the history: the next value maps to itself again.
    pub fn reset(&mut self) {
        self.state = State::Fresh;
    }

    /// Makes the next raw value, whatever it is, map to `next`; later values follow on
    /// from it. Keeps a count monotonic across a restart of the counter's source.
    pub fn continue_at(&mut self, next: u64) {
        self.state = State::Pinned(next);
    }
}

/// A board sample's counters extended to u64.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct UnwrappedSample {
    /// Sequence number.
    pub seq: u64,
    /// Board acquisition time, ns (µs × 1000).
    pub t_ns: u64,
    /// Samples missing between the previous one and this one (0 when consecutive, for the
    /// first sample, and after a restart).
    pub missed: u64,
    /// The board's counters started again (its sequence number stepped backwards, or
    /// [`SampleUnwrapper::board_restarted`] was called); this sample was numbered on from
    /// the previous one.
    pub restarted: bool,
}

/// Extends [`Sample::seq`] and [`Sample::t_us`], reports sequence gaps, and keeps both
/// monotonic across a restart of the board.
///
/// The board's sequence number can only step backwards when its counters restarted (the
/// serial link neither reorders nor repeats frames), so such a step is taken as a restart:
/// that sample gets the previous sequence number + 1 and the previous time + one sample
/// period, and later samples follow on from it. The controller downstream thus never sees
/// numbers or times go backwards.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SampleUnwrapper {
    seq: Unwrapper,
    t_us: Unwrapper,
    period_us: u64,
}

impl SampleUnwrapper {
    /// An unwrapper for a board sampling every `period_us` ([`super::Hello::period_us`]); its
    /// first sample keeps the board's own numbers.
    pub const fn new(period_us: u64) -> Self {
        SampleUnwrapper {
            seq: Unwrapper::new(),
            t_us: Unwrapper::new(),
            period_us,
        }
    }

    /// Changes the sample period used to continue the time after a restart.
    pub fn set_period_us(&mut self, period_us: u64) {
        self.period_us = period_us;
    }

    /// The u64 counters of `sample`, and how it follows the previous one.
    pub fn extend(&mut self, sample: &Sample) -> UnwrappedSample {
        let prev_seq = self.seq.last();
        let prev_t = self.t_us.last();
        let pinned = matches!(self.seq.state, State::Pinned(_));
        let mut seq = self.seq.extend(sample.seq);
        let mut t_us = self.t_us.extend(sample.t_us);
        let mut restarted = pinned;
        if let Some(p) = prev_seq.filter(|&p| seq <= p) {
            self.continue_after(p, prev_t);
            seq = self.seq.extend(sample.seq);
            t_us = self.t_us.extend(sample.t_us);
            restarted = true;
        }
        let missed = match prev_seq {
            Some(p) if !restarted => seq - p - 1,
            _ => 0,
        };
        UnwrappedSample {
            seq,
            t_ns: t_us.saturating_mul(1000),
            missed,
            restarted,
        }
    }

    /// The last sequence number returned, if any.
    pub fn last_seq(&self) -> Option<u64> {
        self.seq.last()
    }

    /// Forgets the history: the next sample keeps the board's own numbers.
    pub fn reset(&mut self) {
        self.seq.reset();
        self.t_us.reset();
    }

    /// Numbers the next sample on from the previous one whatever its counters say. For an
    /// unsolicited Hello (a board restart) seen while streaming: it also covers a restart
    /// after more than 2^31 samples, which would otherwise look like a jump forwards. Not
    /// for a Hello that answers a HelloRequest, since that would hide a gap.
    pub fn board_restarted(&mut self) {
        if let Some(seq) = self.seq.last() {
            let t = self.t_us.last();
            self.continue_after(seq, t);
        }
    }

    fn continue_after(&mut self, seq: u64, t_us: Option<u64>) {
        self.seq.continue_at(seq.saturating_add(1));
        if let Some(t) = t_us {
            // At least 1 µs, so that time strictly advances even without a known period.
            self.t_us
                .continue_at(t.saturating_add(self.period_us.max(1)));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(seq: u32, t_us: u32) -> Sample {
        Sample {
            seq,
            t_us,
            ..Sample::default()
        }
    }

    #[test]
    fn follows_wraps() {
        let mut u = Unwrapper::new();
        assert_eq!(u.last(), None);
        assert_eq!(u.extend(u32::MAX - 1), u32::MAX as u64 - 1);
        assert_eq!(u.extend(u32::MAX), u32::MAX as u64);
        assert_eq!(u.extend(0), 1 << 32);
        assert_eq!(u.extend(5), (1 << 32) + 5);
        // Several wraps in steps just under 2^31.
        let mut raw = 5u32;
        let mut expect = (1u64 << 32) + 5;
        for _ in 0..10 {
            raw = raw.wrapping_add(0x7FFF_FFFF);
            expect += 0x7FFF_FFFF;
            assert_eq!(u.extend(raw), expect);
        }
        assert_eq!(u.last(), Some(expect));
    }

    #[test]
    fn steps_backwards() {
        let mut u = Unwrapper::new();
        u.extend(10);
        assert_eq!(u.extend(3), 3);
        // Behind zero: read as a forward wrap rather than underflowing.
        assert_eq!(u.extend(u32::MAX), u32::MAX as u64);
        let mut u = Unwrapper::new();
        u.extend(2);
        u.extend(1 << 31);
        u.extend(0);
        assert_eq!(u.extend(u32::MAX), (1 << 32) - 1);
        assert_eq!(u.extend(1), (1 << 32) + 1);
    }

    #[test]
    fn continue_and_reset() {
        let mut u = Unwrapper::new();
        u.extend(1000);
        u.continue_at(1001);
        assert_eq!(u.extend(0), 1001);
        assert_eq!(u.extend(1), 1002);
        u.reset();
        assert_eq!(u.extend(7), 7);
    }

    #[test]
    fn sample_gaps_and_time() {
        let mut s = SampleUnwrapper::new(100);
        let period = 100u32;
        let first = u32::MAX - 1;
        let t0 = u32::MAX - 150;
        let a = s.extend(&sample(first, t0));
        assert_eq!((a.seq, a.missed, a.restarted), (first as u64, 0, false));
        assert_eq!(a.t_ns, t0 as u64 * 1000);
        let b = s.extend(&sample(first.wrapping_add(1), t0.wrapping_add(period)));
        assert_eq!((b.seq, b.missed), (first as u64 + 1, 0));
        // Three samples lost across the wrap of both counters.
        let c = s.extend(&sample(first.wrapping_add(5), t0.wrapping_add(5 * period)));
        assert_eq!(c.seq, first as u64 + 5);
        assert_eq!(c.missed, 3);
        assert_eq!(c.t_ns, (t0 as u64 + 500) * 1000);
        assert!(c.t_ns > b.t_ns);
        assert_eq!(s.last_seq(), Some(first as u64 + 5));
    }

    #[test]
    fn restart_by_step_backwards_stays_monotonic() {
        let mut s = SampleUnwrapper::new(100);
        s.extend(&sample(499, 49_900));
        s.extend(&sample(500, 50_000));
        let a = s.extend(&sample(0, 12));
        assert_eq!(
            (a.seq, a.t_ns, a.missed, a.restarted),
            (501, 50_100_000, 0, true)
        );
        let b = s.extend(&sample(1, 112));
        assert_eq!(
            (b.seq, b.t_ns, b.missed, b.restarted),
            (502, 50_200_000, 0, false)
        );
        let c = s.extend(&sample(3, 312));
        assert_eq!((c.seq, c.missed), (504, 1));
        // A repeated sample counts as a restart too (it cannot come from an intact link).
        let d = s.extend(&sample(3, 312));
        assert_eq!((d.seq, d.restarted), (505, true));
    }

    #[test]
    fn explicit_restart_and_reset() {
        let mut s = SampleUnwrapper::new(0);
        s.extend(&sample(0x9000_0000, 5));
        s.board_restarted();
        // Forwards by less than 2^31, yet a restart: the hello said so.
        let a = s.extend(&sample(0, 2));
        assert_eq!((a.seq, a.t_ns, a.restarted), (0x9000_0001, 6_000, true));
        s.set_period_us(100);
        s.reset();
        assert_eq!(s.extend(&sample(9, 9)).seq, 9);
    }
}
