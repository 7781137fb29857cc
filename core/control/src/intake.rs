//! The first step of conditioning: where a sample stands in the source's sequence. A
//! lock-step resend is a duplicate, a sequence that went back (or the source's flag) a new
//! session, a jump lost samples; samples stop and resume; and the first interval of a session
//! tells the rate the source really samples at (control timing is sample time).

use rig_protocol::sample_flags;

/// One sample as the controller receives it.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SampleIn {
    pub seq: u64,
    pub t_ns: u64,
    pub base_accel_mps2: f64,
    pub mass_accel_mps2: f64,
    pub flags: u32,
}

impl SampleIn {
    /// A sample as a simulated source gives it (flagged simulated, and with the coil
    /// read-back): what the in-process closed loops of the tests, the examples and the fuzz
    /// targets feed the pipeline.
    pub fn simulated(
        seq: u64,
        t_ns: u64,
        base_accel_mps2: f64,
        mass_accel_mps2: f64,
        coil_on: bool,
    ) -> Self {
        Self {
            seq,
            t_ns,
            base_accel_mps2,
            mass_accel_mps2,
            flags: sample_flags::SIMULATED | if coil_on { sample_flags::COIL_ON } else { 0 },
        }
    }
}

/// A sample this many sequence numbers behind the last one, with its own sample time, is a
/// duplicate (lock-step resend, late delivery); further back, or with another time, the
/// source started a new session.
const DUPLICATE_WINDOW: u64 = 1024;

/// Sequence-gap alarms are raised at most this often (sample time), ns.
const GAP_ALARM_INTERVAL_NS: u64 = 100_000_000;

/// How a sample relates to the ones before it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Arrival {
    /// It repeats a recent sample: answer it again, change nothing.
    Duplicate,
    /// The source started again (`last`: the last sample of the old session).
    NewSession { last: u64 },
    /// The next sample (or the first).
    Next,
}

/// Sequence accounting and the sample period.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Intake {
    period_ns: u64,
    period_checked: bool,
    last_seq: Option<u64>,
    last_t_ns: u64,
    last_gap_alarm_ns: Option<u64>,
    stopped: bool,
    samples: u64,
    lost: u64,
    /// Samples the caller skipped (too old to act on) since the last one taken: the next gap
    /// holds them, and they are no loss.
    pending_skipped: u64,
    skipped: u64,
    /// Of the last gap counted, the samples lost (the rest were skipped).
    gap_lost: u64,
}

impl Intake {
    /// A decoded state's sample counts are ones a run reaches (each sample adds to them).
    pub fn check(&self) -> Result<(), &'static str> {
        let c = [
            self.samples,
            self.lost,
            self.pending_skipped,
            self.skipped,
            self.gap_lost,
        ];
        if !crate::snapshot::counts(&c) {
            return Err("a sample count");
        }
        Ok(())
    }

    /// For the configured sample period.
    pub fn new(period_ns: u64) -> Self {
        Self {
            period_ns,
            period_checked: false,
            last_seq: None,
            last_t_ns: 0,
            last_gap_alarm_ns: None,
            stopped: false,
            samples: 0,
            lost: 0,
            pending_skipped: 0,
            skipped: 0,
            gap_lost: 0,
        }
    }

    /// Where `s` stands. A sequence number that went back with another time than its place
    /// implies is a source that started again (a new plant-sim, a board reset or
    /// power-cycled); rig-daq says so by a flag when it numbers a restarted board on.
    #[inline]
    pub fn classify(&self, s: &SampleIn) -> Arrival {
        let Some(last) = self.last_seq else {
            return Arrival::Next;
        };
        if s.seq <= last {
            let behind = last - s.seq;
            let expected_t = self
                .last_t_ns
                .saturating_sub(behind.saturating_mul(self.period_ns));
            if behind <= DUPLICATE_WINDOW && s.t_ns.abs_diff(expected_t) <= self.period_ns / 2 {
                return Arrival::Duplicate;
            }
            return Arrival::NewSession { last };
        }
        if s.flags & sample_flags::NEW_SESSION != 0 {
            return Arrival::NewSession { last };
        }
        Arrival::Next
    }

    /// A new session starts with the next sample: no last sample, the period checked again.
    pub fn new_session(&mut self) {
        self.last_seq = None;
        self.last_gap_alarm_ns = None;
        self.period_checked = false;
        self.stopped = false;
        self.pending_skipped = 0;
    }

    /// Samples missing before `seq`, `None` for the first sample of a session. Those the
    /// caller skipped ([`Intake::skip`]) are no loss; the rest are counted lost
    /// ([`Intake::gap_lost`]).
    #[inline]
    pub fn count_gap(&mut self, seq: u64) -> Option<u64> {
        let gap = seq - self.last_seq? - 1;
        let skipped = core::mem::take(&mut self.pending_skipped).min(gap);
        self.gap_lost = gap - skipped;
        // Sequence numbers the source jumped by twice near u64::MAX (found by fuzzing) must
        // not wrap the count: it saturates.
        self.lost = self.lost.saturating_add(self.gap_lost);
        Some(gap)
    }

    /// `count` samples after the last one taken were skipped by the caller: the next gap is
    /// theirs.
    pub fn skip(&mut self, count: u64) {
        self.pending_skipped = self.pending_skipped.saturating_add(count);
        self.skipped = self.skipped.saturating_add(count);
    }

    /// Of the last gap counted, the samples lost.
    #[inline]
    pub fn gap_lost(&self) -> u64 {
        self.gap_lost
    }

    /// Samples skipped by the caller in all.
    #[inline]
    pub fn skipped(&self) -> u64 {
        self.skipped
    }

    /// Whether a gap at `t_ns` is to be reported (at most one alarm per 100 ms).
    pub fn gap_alarm_due(&mut self, t_ns: u64) -> bool {
        let due = self
            .last_gap_alarm_ns
            .is_none_or(|a| t_ns.saturating_sub(a) > GAP_ALARM_INTERVAL_NS);
        if due {
            self.last_gap_alarm_ns = Some(t_ns);
        }
        due
    }

    /// The first interval of a session without a gap, ending at `t_ns`, checked once: the
    /// source's period when it differs from the one in use by more than 1 %, which then is
    /// the one in use. Time that did not advance measures nothing.
    #[inline]
    pub fn check_period(&mut self, t_ns: u64) -> Option<u64> {
        if self.period_checked {
            return None;
        }
        self.period_checked = true;
        // Time that stood still or went back is no interval (it wrapped to ~584 years).
        let interval = t_ns.checked_sub(self.last_t_ns).filter(|&i| i > 0)?;
        let ratio = interval as f64 / self.period_ns as f64;
        if (ratio - 1.0).abs() <= 0.01 {
            return None;
        }
        self.period_ns = interval;
        Some(interval)
    }

    /// `s` is taken: it is the last sample now. Returns whether samples had stopped before it.
    #[inline]
    pub fn take(&mut self, s: &SampleIn) -> bool {
        self.last_seq = Some(s.seq);
        self.last_t_ns = s.t_ns;
        self.samples += 1;
        core::mem::replace(&mut self.stopped, false)
    }

    /// Samples stopped (the caller's watchdog): true the first time, when there was a sample.
    pub fn stop(&mut self) -> bool {
        if self.stopped || self.last_seq.is_none() {
            return false;
        }
        self.stopped = true;
        true
    }

    #[inline]
    pub fn is_stopped(&self) -> bool {
        self.stopped
    }

    /// Samples arrive: one came, and they have not stopped since.
    #[inline]
    pub fn flowing(&self) -> bool {
        !self.stopped && self.last_seq.is_some()
    }

    #[inline]
    pub fn last_seq(&self) -> Option<u64> {
        self.last_seq
    }

    /// The sample events are stamped with: the last one taken, 0 at the start of a session.
    #[inline]
    pub fn sample_seq(&self) -> u64 {
        self.last_seq.unwrap_or(0)
    }

    #[inline]
    pub fn last_t_ns(&self) -> u64 {
        self.last_t_ns
    }

    #[inline]
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// The sample period in use, s.
    #[inline]
    pub fn period_s(&self) -> f64 {
        self.period_ns as f64 * 1e-9
    }

    #[inline]
    pub fn samples(&self) -> u64 {
        self.samples
    }

    #[inline]
    pub fn lost(&self) -> u64 {
        self.lost
    }
}

#[cfg(test)]
mod tests {

    #[test]
    fn lost_samples_saturate_instead_of_overflowing() {
        let mut i = Intake::new(100_000);
        for _ in 0..2 {
            i.last_seq = Some(0);
            assert_eq!(i.count_gap(u64::MAX - 1), Some(u64::MAX - 2));
        }
        assert_eq!(i.lost(), u64::MAX);
    }
    use super::*;

    const DT: u64 = 100_000;

    fn sample(seq: u64, t_ns: u64) -> SampleIn {
        SampleIn {
            seq,
            t_ns,
            ..Default::default()
        }
    }

    fn run(intake: &mut Intake, seqs: core::ops::Range<u64>) {
        for i in seqs {
            assert_eq!(intake.classify(&sample(i, i * DT)), Arrival::Next);
            intake.count_gap(i);
            intake.check_period(i * DT);
            intake.take(&sample(i, i * DT));
        }
    }

    /// Found by the fuzz target pipeline_samples: the next sample of a session stamped
    /// before the first one made `t_ns - last_t_ns` overflow (a panic with overflow checks,
    /// a period of ~584 years in use without).
    #[test]
    fn a_first_interval_going_back_in_time_keeps_the_period() {
        let mut intake = Intake::new(DT);
        assert_eq!(intake.classify(&sample(0, 5 * DT)), Arrival::Next);
        assert_eq!(intake.count_gap(0), None);
        intake.take(&sample(0, 5 * DT));
        assert_eq!(intake.classify(&sample(1, 2 * DT)), Arrival::Next);
        assert_eq!(intake.count_gap(1), Some(0));
        assert_eq!(intake.check_period(2 * DT), None);
        assert_eq!(intake.period_ns(), DT);
    }

    #[test]
    fn a_resend_is_a_duplicate_and_a_sequence_that_went_back_a_new_session() {
        let mut intake = Intake::new(DT);
        run(&mut intake, 0..2000);
        assert_eq!(
            intake.classify(&sample(1990, 1990 * DT)),
            Arrival::Duplicate
        );
        assert_eq!(
            intake.classify(&sample(1999, 1999 * DT)),
            Arrival::Duplicate
        );
        // Back to 0 at time 0: too far back for a resend.
        assert_eq!(
            intake.classify(&sample(0, 0)),
            Arrival::NewSession { last: 1999 }
        );
        // Close behind but at another time: a restarted source.
        assert_eq!(
            intake.classify(&sample(1998, 5 * DT)),
            Arrival::NewSession { last: 1999 }
        );
        let mut flagged = sample(2000, 2000 * DT);
        flagged.flags = sample_flags::NEW_SESSION;
        assert_eq!(
            intake.classify(&flagged),
            Arrival::NewSession { last: 1999 }
        );
        intake.new_session();
        assert_eq!(
            intake.count_gap(0),
            None,
            "no gap at a session's first sample"
        );
        assert_eq!(intake.sample_seq(), 0);
        assert_eq!(intake.samples(), 2000, "the counters go on");
    }

    #[test]
    fn skipped_samples_leave_a_gap_that_is_no_loss() {
        let mut intake = Intake::new(DT);
        intake.take(&sample(10, 10 * DT));
        // 5 skipped, then the source itself lost 2 more before seq 18.
        intake.skip(5);
        assert_eq!(intake.count_gap(18), Some(7));
        assert_eq!(intake.gap_lost(), 2);
        assert_eq!((intake.lost(), intake.skipped()), (2, 5));
        intake.take(&sample(18, 18 * DT));
        // What was skipped is spent: the next gap is a loss.
        assert_eq!(intake.count_gap(21), Some(2));
        assert_eq!((intake.lost(), intake.gap_lost()), (4, 2));
        // Skipped before a new session: nothing carries over.
        intake.skip(3);
        intake.new_session();
        intake.take(&sample(0, 0));
        assert_eq!(intake.count_gap(2), Some(1));
        assert_eq!(intake.gap_lost(), 1);
    }

    #[test]
    fn gaps_are_counted_and_reported_at_most_every_100_ms() {
        let mut intake = Intake::new(DT);
        run(&mut intake, 0..10);
        assert_eq!(intake.count_gap(15), Some(5));
        assert!(intake.gap_alarm_due(15 * DT));
        intake.take(&sample(15, 15 * DT));
        assert_eq!(intake.count_gap(17), Some(1));
        assert!(
            !intake.gap_alarm_due(17 * DT),
            "within 100 ms of the last alarm"
        );
        assert!(intake.gap_alarm_due(17 * DT + 100_000_001));
        assert_eq!(intake.lost(), 6);
    }

    #[test]
    fn the_sources_period_replaces_the_configured_one_once_per_session() {
        let mut intake = Intake::new(DT);
        intake.take(&sample(0, 0));
        assert_eq!(intake.count_gap(1), Some(0));
        assert_eq!(intake.check_period(2 * DT), Some(2 * DT), "5 kHz, not 10");
        assert_eq!(intake.period_ns(), 2 * DT);
        assert_eq!(intake.check_period(7 * DT), None, "checked once");
        // 0.5 % off is the configured rate.
        let mut intake = Intake::new(DT);
        intake.take(&sample(0, 0));
        assert_eq!(intake.check_period(DT + DT / 200), None);
        assert_eq!(intake.period_ns(), DT);
    }

    #[test]
    fn samples_stop_once_and_resume_with_the_next() {
        let mut intake = Intake::new(DT);
        assert!(!intake.stop(), "nothing to stop before the first sample");
        intake.take(&sample(0, 0));
        assert!(intake.flowing());
        assert!(intake.stop());
        assert!(!intake.stop(), "once");
        assert!(!intake.flowing());
        assert!(intake.take(&sample(1, DT)), "resumed");
        assert!(!intake.take(&sample(2, 2 * DT)));
    }
}
