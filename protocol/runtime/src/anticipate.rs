//! The anticipating wait's models, pure (no clock, no system call; `wait::Waiter` wires them
//! to the clock and the listener, docs/architecture.md, *Timing rules*): when the next
//! sample will arrive ([`Schedule`]), and how late a sleeper or an arrival comes
//! ([`Quantile`]).
//!
//! ## The source's schedule
//!
//! A source publishes sample `n` at `a_n = φ + n·P + j_n` on this PC's CLOCK_MONOTONIC: `P`
//! its period as this PC's clock sees it (its own period times its clock's drift against
//! ours: ±200 ppm for a board's crystal), `φ` its phase, `j_n ≥ 0` its own lateness (the
//! source's process woken late, a serial frame read in a chunk). Lateness only ever delays,
//! so the schedule the source keeps is the lower envelope of its arrivals, and that is what
//! [`Schedule`] predicts: `â_{n+1} = â_n + P̂`, jumping to an arrival that came before the
//! prediction (the envelope is below it) and creeping towards one that came after it. Jitter alone lifts the prediction a
//! little ([`CREEP`]), which the next early arrival takes back; a source slower than `P̂` by
//! `ΔP` leaves the prediction `256·ΔP` behind the envelope (5 µs for 200 ppm at 10 kHz)
//! until the period is refined.
//!
//! `P̂` starts as the sample-time step of two consecutive samples (exact up to the drift) and
//! is re-measured every [`BASELINE`] samples as the slope of the prediction over them, which
//! absorbs the drift. A source whose clock is off by more than about 1000 ppm (plant-sim at
//! another `--speed`) drifts out of the lock's tolerance before the first refinement: it
//! is not anticipated, and every wait for it is an event wait.
//!
//! The schedule anticipates only while it is *locked*: [`LOCK_AFTER`] arrivals in a row
//! within `[−P/4, +max(P/4, 20 µs)]` of their prediction; once locked, an arrival is late
//! only past `+max(P/2, 20 µs)`. It restarts, unlocked, on a sample
//! that is not the next one (a gap, a new session, a restarted source), on a sample-time
//! step that changed (a new rate), on an arrival more than `P/4` early (a phase jump) and
//! after [`UNLOCK_AFTER_LATE`] late arrivals in a row a period apart (a source re-anchored
//! later); each restart while locked is a lost lock, counted. Late arrivals closer together
//! than half a period are a source catching up on the schedule it keeps (after a stall of
//! its own): the lock holds through them, and the waits meanwhile poll their window and fall
//! back, one each.

/// Arrivals in a row on their prediction before the schedule is trusted.
pub const LOCK_AFTER: u32 = 16;
/// Late arrivals in a row that end the lock: one or two are jitter, three a stall.
pub const UNLOCK_AFTER_LATE: u32 = 3;
/// Samples between two re-measurements of the period.
pub const BASELINE: u64 = 256;
/// The creep towards late arrivals, per sample. Jitter uniform up to `J` lifts the
/// prediction to about `J·√(1/(2·256))` ≈ `J/23` above the envelope (each sample creeps it by
/// the mean excess over 256, an arrival below it resets it); a source slower than `P̂` by
/// `ΔP` leaves it `256·ΔP` behind until the period is refined, inside the lock's tolerance
/// for up to 1000 ppm.
const CREEP: f64 = 1.0 / 256.0;
/// The lateness still "on time" at the fastest rates, ns: a source's own timer lateness.
const MIN_LATE_TOLERANCE_NS: f64 = 20_000.0;

/// The source's schedule: where the next sample is due.
#[derive(Debug, Clone, Default)]
pub struct Schedule {
    /// Arrival period on CLOCK_MONOTONIC, ns (0: unknown).
    period_ns: f64,
    /// Sample-time step of the last two samples, ns.
    step_ns: u64,
    /// The next sample expected and its predicted arrival (the lower envelope), ns.
    next_seq: u64,
    next_ns: f64,
    last_t_ns: u64,
    /// The last arrival, ns.
    last_arrival_ns: f64,
    /// Arrivals in a row on their prediction, late ones in a row.
    on_time: u32,
    late: u32,
    /// The start of the period's baseline: (seq, predicted arrival).
    baseline: Option<(u64, f64)>,
    started: bool,
    /// Locks lost (a restart while locked).
    pub lost: u64,
}

impl Schedule {
    /// Sample `seq` (sample time `t_ns`) arrived at `arrival_ns` (CLOCK_MONOTONIC: its
    /// publish stamp, or when it was received).
    pub fn arrived(&mut self, seq: u64, t_ns: u64, arrival_ns: u64) {
        let a = arrival_ns as f64;
        let step = t_ns.wrapping_sub(self.last_t_ns);
        let consecutive = self.started && seq == self.next_seq && t_ns > self.last_t_ns;
        self.last_t_ns = t_ns;
        self.started = true;
        if !consecutive {
            self.restart(seq, a, 0);
            return;
        }
        if self.period_ns == 0.0 || step.abs_diff(self.step_ns) * 100 > self.step_ns {
            // The first step, or a new rate (1 % is far beyond any drift): measured anew.
            self.restart(seq, a, step);
            return;
        }
        let p = self.period_ns;
        let err = a - self.next_ns;
        // Closer to the last arrival than half a period: a source catching up on its own
        // schedule after it was held up, which it keeps (plant-sim bursts out what it owes,
        // a board's FIFO drains).
        let catching_up = a - self.last_arrival_ns < p / 2.0;
        self.last_arrival_ns = a;
        if err < -p / 4.0 {
            self.restart(seq, a, step);
            return;
        }
        // Strict to take the lock, looser to keep it: a noisy machine's source, late by a
        // third of a period now and then, is still this schedule.
        let tolerance = if self.locked() { p / 2.0 } else { p / 4.0 };
        if err > tolerance.max(MIN_LATE_TOLERANCE_NS) {
            // Late on the schedule still held: only late arrivals a period apart are a
            // source that moved to a later phase.
            if !catching_up {
                self.late += 1;
            }
            if self.late >= UNLOCK_AFTER_LATE {
                self.restart(seq, a, step);
                return;
            }
        } else {
            self.late = 0;
            self.on_time = self.on_time.saturating_add(1);
            self.next_ns = if err < 0.0 {
                a
            } else {
                self.next_ns + CREEP * err
            };
        }
        self.refine(seq);
        self.next_seq = seq + 1;
        self.next_ns += self.period_ns;
    }

    /// Every [`BASELINE`] samples while locked: the period is the slope of the prediction.
    fn refine(&mut self, seq: u64) {
        if !self.locked() {
            self.baseline = None;
            return;
        }
        match self.baseline {
            None => self.baseline = Some((seq, self.next_ns)),
            Some((s0, a0)) if seq - s0 >= BASELINE => {
                let p = (self.next_ns - a0) / (seq - s0) as f64;
                // A slope far from the period is a phase jump inside the baseline, not drift.
                if (p - self.period_ns).abs() < 0.01 * self.period_ns {
                    self.period_ns = p;
                }
                self.baseline = Some((seq, self.next_ns));
            }
            Some(_) => {}
        }
    }

    /// Starts over at sample `seq`, arrived at `a`; `step`: its sample-time step (0 unknown).
    fn restart(&mut self, seq: u64, a: f64, step: u64) {
        if self.locked() {
            self.lost += 1;
        }
        self.step_ns = step;
        // A new step gives the period; an unknown one leaves the last (a restarted source
        // keeps its rate more often than not, and the lock checks it anyway).
        if step > 0 {
            self.period_ns = step as f64;
        }
        self.on_time = 0;
        self.late = 0;
        self.baseline = None;
        self.next_seq = seq + 1;
        self.next_ns = a + self.period_ns;
        self.last_arrival_ns = a;
        if step == 0 {
            // Without a step the period is not known to hold: no prediction yet.
            self.period_ns = 0.0;
        }
    }

    /// Trusted: [`LOCK_AFTER`] arrivals in a row came on their prediction.
    pub fn locked(&self) -> bool {
        self.on_time >= LOCK_AFTER && self.period_ns > 0.0
    }

    /// When the next sample is due (CLOCK_MONOTONIC, ns) and the period, ns; `None` while
    /// not locked.
    pub fn due(&self) -> Option<(u64, u64)> {
        self.locked()
            .then(|| (self.next_ns.max(0.0) as u64, self.period_ns as u64))
    }
}

/// A high quantile of lateness over windows: the histogram of the window under way and the
/// quantile of the last complete one. 1 µs bins up to [`Quantile::BINS`] µs (later ones
/// count in the last bin); fixed storage, so adding allocates nothing.
#[derive(Debug, Clone)]
pub struct Quantile {
    bins: [u32; Self::BINS],
    n: u32,
    window_start_ns: u64,
    q: f64,
    /// The quantile of the last complete window, ns (`None` before one).
    last_ns: Option<u64>,
}

impl Quantile {
    pub const BINS: usize = 512;
    /// A window's length, ns, and the fewest values that make its quantile.
    pub const WINDOW_NS: u64 = 1_000_000_000;
    pub const MIN_COUNT: u32 = 50;

    /// The `q`-quantile (0 < q < 1).
    pub fn new(q: f64) -> Self {
        Self {
            bins: [0; Self::BINS],
            n: 0,
            window_start_ns: 0,
            q,
            last_ns: None,
        }
    }

    /// Adds `late_ns`, observed at `now_ns`; closes the window when it is over.
    #[inline]
    pub fn add(&mut self, late_ns: u64, now_ns: u64) {
        if self.n == 0 && self.window_start_ns == 0 {
            self.window_start_ns = now_ns;
        }
        let b = ((late_ns / 1000) as usize).min(Self::BINS - 1);
        self.bins[b] += 1;
        self.n += 1;
        if now_ns.saturating_sub(self.window_start_ns) >= Self::WINDOW_NS {
            self.roll(now_ns);
        }
    }

    fn roll(&mut self, now_ns: u64) {
        if self.n >= Self::MIN_COUNT {
            let target = (self.n as f64 * self.q).ceil() as u32;
            let mut acc = 0;
            for (i, c) in self.bins.iter().enumerate() {
                acc += c;
                if acc >= target {
                    // The bin's upper edge: a quantile never below the values it covers.
                    self.last_ns = Some((i as u64 + 1) * 1000);
                    break;
                }
            }
        }
        self.bins.fill(0);
        self.n = 0;
        self.window_start_ns = now_ns;
    }

    /// The quantile of the last complete window, ns.
    pub fn get(&self) -> Option<u64> {
        self.last_ns
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use rig_model::sensor::Rng;

    /// Arrivals of a source at `rate_hz` whose clock runs `ppm` fast against ours, with
    /// its own lateness uniform in [0, `jitter_us`): (seq, sample time, arrival).
    fn source(rate_hz: f64, ppm: f64, jitter_us: f64, n: u64, seed: u64) -> Vec<(u64, u64, u64)> {
        let step = (1e9 / rate_hz) as u64;
        let p = step as f64 / (1.0 + ppm * 1e-6);
        let mut rng = Rng::new(seed);
        (0..n)
            .map(|i| {
                let a = 1e9 + i as f64 * p + rng.uniform() * jitter_us * 1e3;
                (i, i * step, a as u64)
            })
            .collect()
    }

    /// Feeds `arrivals`; for each one after the first, the prediction made before it came
    /// (None: not locked) and the arrival.
    fn predictions(s: &mut Schedule, arrivals: &[(u64, u64, u64)]) -> Vec<(Option<u64>, u64)> {
        let mut out = Vec::new();
        for &(seq, t, a) in arrivals {
            out.push((s.due().map(|d| d.0), a));
            s.arrived(seq, t, a);
        }
        out
    }

    #[test]
    fn a_drifting_jittery_source_is_locked_and_predicted_at_its_envelope() {
        let mut bad = Vec::new();
        for rate in [1_000.0, 10_000.0, 100_000.0] {
            for ppm in [-200.0, 0.0, 200.0] {
                // The source's own lateness: none, and up to a tenth and a fifth of the
                // period (arrivals stay in order).
                for jitter_us in [0.0, 1e5 / rate, 2e5 / rate] {
                    let n = (rate * 3.0) as u64;
                    let arrivals = source(rate, ppm, jitter_us, n, 7);
                    let mut s = Schedule::default();
                    let pred = predictions(&mut s, &arrivals);
                    let first = pred.iter().position(|p| p.0.is_some()).unwrap();
                    assert!(
                        first <= LOCK_AFTER as usize + 2,
                        "{rate} {ppm} {jitter_us}: {first}"
                    );
                    // After the first second (and two refinements of the period), every
                    // prediction is within 2 µs below the source's schedule (the envelope
                    // of its arrivals) and a quarter of the jitter above it.
                    let p = 1e9 / rate / (1.0 + ppm * 1e-6);
                    let mut worst = (0.0f64, 0.0f64);
                    for (i, &(d, _)) in pred.iter().enumerate().skip(rate as usize + 600) {
                        let d = d
                            .unwrap_or_else(|| panic!("{rate} {ppm} {jitter_us}: lock lost at {i}"))
                            as f64;
                        let scheduled = 1e9 + i as f64 * p;
                        worst.0 = worst.0.max(scheduled - d);
                        worst.1 = worst.1.max(d - scheduled);
                    }
                    eprintln!(
                        "{rate} Hz {ppm} ppm jitter {jitter_us:.1} µs: prediction {:.2} µs before to {:.2} µs after the schedule",
                        worst.0 / 1e3,
                        worst.1 / 1e3
                    );
                    assert!(worst.0 <= 2000.0, "{rate} {ppm} {jitter_us}: {worst:?}");
                    // About J/23 above the envelope (CREEP), J/6 at the worst of thousands
                    // of samples (measured: 0.157-0.173 J); the drift is gone (0.0 µs).
                    if worst.1 > 2000.0 + jitter_us * 1e3 / 4.0 {
                        bad.push((rate, ppm, jitter_us, worst));
                    }
                    assert_eq!(s.lost, 0, "{rate} {ppm} {jitter_us}");
                }
            }
        }
        assert!(bad.is_empty(), "{bad:?}");
    }

    #[test]
    fn a_stall_a_restart_a_gap_and_a_new_rate_end_the_lock_and_it_comes_back() {
        let mut s = Schedule::default();
        let a = source(10_000.0, 50.0, 5.0, 2000, 3);
        for &(q, t, x) in &a {
            s.arrived(q, t, x);
        }
        assert!(s.locked());
        // A stall of 1 ms, then a burst catching up on the schedule: the lock holds.
        let (q0, t0, x0) = a[a.len() - 1];
        for k in 1..=10 {
            s.arrived(q0 + k, t0 + k * 100_000, x0 + 1_000_000 + k * 1_000);
            assert!(s.locked(), "{k}");
        }
        s.arrived(q0 + 11, t0 + 11 * 100_000, x0 + 11 * 100_000 + 2_000);
        assert!(s.locked());
        assert_eq!(s.lost, 0);
        let (q0, t0, x0) = (q0 + 11, t0 + 11 * 100_000, x0 + 11 * 100_000);
        // A stall of 5 ms after which the source re-anchors its schedule there (arrivals a
        // period apart, all late): lock lost at the third.
        for k in 1..=3 {
            s.arrived(q0 + k, t0 + k * 100_000, x0 + 5_000_000 + k * 100_000);
        }
        assert!(!s.locked());
        assert_eq!(s.lost, 1);
        // The source carries on on its new phase: locked again after LOCK_AFTER + 1.
        let base = x0 + 5_000_000 + 3 * 100_000;
        for k in 4..(4 + LOCK_AFTER as u64) {
            assert!(!s.locked(), "{k}");
            s.arrived(q0 + k, t0 + k * 100_000, base + (k - 3) * 100_000);
        }
        assert!(s.locked());
        // A restarted source: its seq starts again at 0.
        s.arrived(0, 0, base + 3_000_000);
        assert!(!s.locked());
        assert_eq!(s.lost, 2);
        // A gap (a lost sample) and a new rate are restarts too.
        let mut s = Schedule::default();
        for &(q, t, x) in &a[..100] {
            s.arrived(q, t, x);
        }
        assert!(s.locked());
        let (q, t, x) = a[101];
        s.arrived(q, t, x);
        assert!(!s.locked());
        let mut s = Schedule::default();
        for &(q, t, x) in &a[..100] {
            s.arrived(q, t, x);
        }
        let (q, t, x) = a[99];
        s.arrived(q + 1, t + 50_000, x + 50_000);
        assert!(!s.locked(), "a step of 50 µs after 100 µs ones");
        // An irregular source (arrivals anywhere in 0.9 of the period) is seldom locked.
        let mut s = Schedule::default();
        let mut rng = Rng::new(11);
        let mut locked = 0;
        for i in 0..10_000u64 {
            s.arrived(
                i,
                i * 100_000,
                1_000_000_000 + i * 100_000 + (rng.uniform() * 90_000.0) as u64,
            );
            locked += s.locked() as u32;
        }
        // Sixteen arrivals in a row inside a quarter period happen now and then (4 % of the
        // samples here); each such lock ends within a few samples.
        assert!(locked < 500, "locked {locked} times of 10000");
    }

    #[test]
    fn a_clock_800_ppm_off_is_learnt_and_one_at_another_speed_is_not_anticipated() {
        // Sample time 100 µs a step, arriving every 100.08 µs (a clock far off, four times
        // what a crystal drifts): the refinement takes it.
        let mut s = Schedule::default();
        let mut worst = 0.0f64;
        for i in 0..20_000u64 {
            let a = 1e9 + i as f64 * 100_080.0;
            if i > 2_000 {
                let d = s.due().expect("locked").0 as f64;
                worst = worst.max((d - a).abs());
            }
            s.arrived(i, i * 100_000, a as u64);
        }
        assert!(worst < 1_000.0, "{worst} ns");
        // Every 102 µs (2 %, plant-sim at --speed 0.98): locked now and then at most, never
        // for long, and each lock ends in a lost lock (its waits fall back).
        let mut s = Schedule::default();
        let mut locked = 0;
        for i in 0..20_000u64 {
            s.arrived(i, i * 100_000, 1_000_000_000 + i * 102_000);
            locked += s.locked() as u32;
        }
        assert!(locked < 20_000 / 2, "locked for {locked} of 20000 samples");
    }

    #[test]
    fn the_quantile_is_of_the_last_complete_window() {
        let mut q = Quantile::new(0.99);
        assert_eq!(q.get(), None);
        // 1000 values over one second: 990 at 3 µs, 10 at 40 µs: p99 is the 3 µs bin.
        for i in 0..1000u64 {
            let v = if i % 100 == 0 { 40_500 } else { 3_200 };
            q.add(v, 1 + i * 1_000_000);
        }
        q.add(3_200, 1 + 1_000_000_000);
        assert_eq!(q.get(), Some(4_000));
        // A window with 2 % at 40 µs: the p99 is theirs.
        for i in 0..1000u64 {
            let v = if i % 50 == 0 { 40_500 } else { 3_200 };
            q.add(v, 1_000_000_002 + i * 1_000_000);
        }
        q.add(0, 2_100_000_000);
        assert_eq!(q.get(), Some(41_000));
        // Too few values to judge: the last quantile stays.
        for i in 0..10u64 {
            q.add(400_000, 2_100_000_001 + i);
        }
        q.add(0, 3_200_000_000);
        assert_eq!(q.get(), Some(41_000));
        // Beyond the bins: the last bin.
        for i in 0..100u64 {
            q.add(10_000_000, 3_200_000_001 + i);
        }
        q.add(10_000_000, 4_300_000_000);
        assert_eq!(q.get(), Some(Quantile::BINS as u64 * 1000));
    }
}
