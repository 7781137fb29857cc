//! The monitor's single-shot trigger, as on a scope: the last shock, from a little before its
//! onset to the end of its handling, kept after the live window has scrolled past it.
//!
//! It triggers on the telemetry row whose stage turns to `shock` (the controller's onset
//! detection, 3.3), keeps [`PRE_S`] of rows before it, and ends on the first row whose stage
//! is neither `shock` nor `residual` (settled, armed, idle, passive or a fault), or after
//! [`MAX_S`] from the onset, or when its buffer is full, whichever comes first. The buffers are
//! allocated once; a completed window swaps buffers with the capture (nothing is copied or
//! allocated per row), and the next shock replaces it.

use rig_protocol::{Stage, Telemetry};

/// Kept before the onset, s: the onset is detected a little after the pulse began.
pub const PRE_S: f64 = 0.1;
/// Longest window from the onset, s (rigd's default residual stage ends well within it).
pub const MAX_S: f64 = 5.0;
/// Rate the buffers are sized for, Hz: twice rigd's default 10 kHz. At a higher rate a
/// window ends when its buffer is full (reported as the maximum length).
pub const MAX_RATE_HZ: f64 = 20_000.0;

/// What the window keeps of one telemetry row.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Row {
    pub t_ns: u64,
    pub base_accel_mps2: f64,
    pub mass_accel_mps2: f64,
    /// Estimated relative displacement v − ξ, m.
    pub rel_disp_m: f64,
    /// [`Stage`] as u32.
    pub stage: u32,
}

impl Row {
    pub fn of(t: &Telemetry) -> Self {
        Self {
            t_ns: t.t_ns,
            base_accel_mps2: t.base_accel_mps2,
            mass_accel_mps2: t.mass_accel_mps2,
            rel_disp_m: t.rel_disp_m,
            stage: t.stage,
        }
    }

    fn busy(&self) -> bool {
        self.stage == Stage::Shock as u32 || self.stage == Stage::Residual as u32
    }
}

/// How a window ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum End {
    /// The stage the controller went to after the shock's handling (usually settled).
    Stage(u32),
    /// [`MAX_S`] after the onset (or the buffer was full) with the shock still handled.
    MaxLength,
}

impl End {
    pub fn as_str(&self) -> &'static str {
        match self {
            End::Stage(s) => Stage::from_u32(*s).map_or("?", |s| s.as_str()),
            End::MaxLength => "max-length",
        }
    }
}

/// A completed window's summary.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Shot {
    /// Sample time of the row that entered the shock stage, ns.
    pub onset_t_ns: u64,
    /// First row kept (up to [`PRE_S`] before the onset), ns.
    pub start_t_ns: u64,
    /// Last row kept, ns.
    pub end_t_ns: u64,
    pub end: End,
    /// Largest |value| over the window.
    pub peak_base_mps2: f64,
    pub peak_mass_mps2: f64,
    pub peak_disp_m: f64,
    pub rows: usize,
}

impl Shot {
    /// From the onset to the end, s.
    pub fn duration_s(&self) -> f64 {
        self.end_t_ns.saturating_sub(self.onset_t_ns) as f64 * 1e-9
    }

    fn of(rows: &[Row], onset_t_ns: u64, end: End) -> Self {
        let peak = |f: fn(&Row) -> f64| rows.iter().map(|r| f(r).abs()).fold(0.0, f64::max);
        Self {
            onset_t_ns,
            start_t_ns: rows.first().map_or(onset_t_ns, |r| r.t_ns),
            end_t_ns: rows.last().map_or(onset_t_ns, |r| r.t_ns),
            end,
            peak_base_mps2: peak(|r| r.base_accel_mps2),
            peak_mass_mps2: peak(|r| r.mass_accel_mps2),
            peak_disp_m: peak(|r| r.rel_disp_m),
            rows: rows.len(),
        }
    }
}

/// The single-shot trigger: feed it every telemetry row, read the last completed window.
pub struct Trigger {
    pre_ns: u64,
    max_ns: u64,
    /// The last rows, a ring (`pre_head` is the oldest once full).
    pre: Vec<Row>,
    pre_head: usize,
    /// The window being captured (its onset), and its rows.
    onset: Option<u64>,
    capture: Vec<Row>,
    frozen: Vec<Row>,
    shot: Option<Shot>,
    last_stage: Option<u32>,
}

impl Trigger {
    /// Buffers for `pre_s` before and `max_s` after an onset at up to `rate_hz`.
    pub fn new(rate_hz: f64, pre_s: f64, max_s: f64) -> Self {
        let rows = |s: f64| (s * rate_hz).ceil() as usize + 1;
        let window = rows(pre_s) + rows(max_s);
        Self {
            pre_ns: (pre_s * 1e9) as u64,
            max_ns: (max_s * 1e9) as u64,
            pre: Vec::with_capacity(rows(pre_s)),
            pre_head: 0,
            onset: None,
            capture: Vec::with_capacity(window),
            frozen: Vec::with_capacity(window),
            shot: None,
            last_stage: None,
        }
    }

    /// The monitor's: [`PRE_S`], [`MAX_S`], [`MAX_RATE_HZ`].
    pub fn monitor() -> Self {
        Self::new(MAX_RATE_HZ, PRE_S, MAX_S)
    }

    /// Takes one row; the summary when it completed a window.
    pub fn push(&mut self, r: Row) -> Option<Shot> {
        // An edge seen, as a scope triggers: a monitor started in the middle of a shock
        // waits for the next one (what it would show has no onset).
        let entered_shock = r.stage == Stage::Shock as u32
            && self.last_stage.is_some_and(|s| s != Stage::Shock as u32);
        self.last_stage = Some(r.stage);
        let done = match self.onset {
            // The source started again (a new session): that capture is void.
            Some(onset) if r.t_ns < onset => {
                self.onset = None;
                self.capture.clear();
                None
            }
            Some(onset) => self.extend(r, onset),
            None if entered_shock => {
                self.start(r);
                None
            }
            None => None,
        };
        self.remember(r);
        done
    }

    /// The last completed window and its rows (oldest first).
    pub fn last(&self) -> Option<(&Shot, &[Row])> {
        self.shot.as_ref().map(|s| (s, self.frozen.as_slice()))
    }

    /// Whether a window is being captured.
    pub fn capturing(&self) -> bool {
        self.onset.is_some()
    }

    fn remember(&mut self, r: Row) {
        if self.pre.len() < self.pre.capacity() {
            self.pre.push(r);
        } else if !self.pre.is_empty() {
            self.pre[self.pre_head] = r;
            self.pre_head = (self.pre_head + 1) % self.pre.len();
        }
    }

    fn start(&mut self, r: Row) {
        self.capture.clear();
        let from = r.t_ns.saturating_sub(self.pre_ns);
        let (newer, older) = self.pre.split_at(self.pre_head);
        for p in older.iter().chain(newer) {
            if p.t_ns >= from && p.t_ns < r.t_ns {
                self.capture.push(*p);
            }
        }
        self.capture.push(r);
        self.onset = Some(r.t_ns);
    }

    fn extend(&mut self, r: Row, onset: u64) -> Option<Shot> {
        if self.capture.len() < self.capture.capacity() {
            self.capture.push(r);
        }
        let end = if !r.busy() {
            End::Stage(r.stage)
        } else if r.t_ns - onset >= self.max_ns || self.capture.len() == self.capture.capacity() {
            End::MaxLength
        } else {
            return None;
        };
        std::mem::swap(&mut self.capture, &mut self.frozen);
        self.capture.clear();
        self.onset = None;
        let shot = Shot::of(&self.frozen, onset, end);
        self.shot = Some(shot);
        Some(shot)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Rows every 100 µs (10 kHz) from `t0_ms`, in `stage`, base acceleration `base`.
    fn rows(t0_ms: u64, ms: u64, stage: Stage, base: f64) -> Vec<Row> {
        (0..ms * 10)
            .map(|i| Row {
                t_ns: t0_ms * 1_000_000 + i * 100_000,
                base_accel_mps2: base,
                mass_accel_mps2: base / 2.0,
                rel_disp_m: base * 1e-4,
                stage: stage as u32,
            })
            .collect()
    }

    fn feed(t: &mut Trigger, rs: &[Row]) -> Vec<Shot> {
        rs.iter().filter_map(|r| t.push(*r)).collect()
    }

    #[test]
    fn one_shock_makes_one_window_from_the_margin_to_the_settle() {
        let mut t = Trigger::new(10_000.0, 0.05, 5.0);
        assert!(feed(&mut t, &rows(0, 500, Stage::Idle, 0.1)).is_empty());
        assert!(feed(&mut t, &rows(500, 500, Stage::Armed, 0.2)).is_empty());
        assert!(feed(&mut t, &rows(1000, 30, Stage::Shock, -15.0)).is_empty());
        assert!(t.capturing());
        assert!(feed(&mut t, &rows(1030, 800, Stage::Residual, 3.0)).is_empty());
        let shots = feed(&mut t, &rows(1830, 200, Stage::Settled, 0.0));
        assert_eq!(shots.len(), 1, "exactly one window");
        let s = shots[0];
        assert_eq!(s.onset_t_ns, 1_000_000_000);
        // From 50 ms before the onset (500 rows at 10 kHz) to the first settled row.
        assert_eq!(s.start_t_ns, 950_000_000);
        assert_eq!(s.end_t_ns, 1_830_000_000);
        assert_eq!(s.end, End::Stage(Stage::Settled as u32));
        assert_eq!(s.end.as_str(), "settled");
        assert!((s.duration_s() - 0.83).abs() < 1e-9);
        assert_eq!(s.peak_base_mps2, 15.0);
        assert_eq!(s.peak_mass_mps2, 7.5);
        let (shot, kept) = t.last().unwrap();
        assert_eq!(shot, &s);
        assert_eq!(kept.len(), 500 + 30 * 10 + 800 * 10 + 1);
        assert_eq!(s.rows, kept.len());
        assert!(kept.windows(2).all(|w| w[1].t_ns - w[0].t_ns == 100_000));
        assert_eq!(kept[0].stage, Stage::Armed as u32);
        assert!(!t.capturing());
        // Staying settled and re-arming triggers nothing more.
        assert!(feed(&mut t, &rows(1850, 500, Stage::Armed, 0.0)).is_empty());
    }

    #[test]
    fn a_second_shock_replaces_the_first() {
        let mut t = Trigger::new(10_000.0, 0.05, 5.0);
        feed(&mut t, &rows(0, 100, Stage::Armed, 0.0));
        feed(&mut t, &rows(100, 20, Stage::Shock, 10.0));
        assert_eq!(feed(&mut t, &rows(120, 10, Stage::Settled, 0.0)).len(), 1);
        feed(&mut t, &rows(130, 100, Stage::Armed, 0.0));
        feed(&mut t, &rows(230, 20, Stage::Shock, 20.0));
        feed(&mut t, &rows(250, 50, Stage::Residual, 1.0));
        let s = feed(&mut t, &rows(300, 10, Stage::Armed, 0.0));
        assert_eq!(s.len(), 1);
        let (shot, kept) = t.last().unwrap();
        assert_eq!(shot.onset_t_ns, 230_000_000);
        assert_eq!(shot.peak_base_mps2, 20.0);
        assert_eq!(shot.end.as_str(), "armed");
        // Its margin is the 50 ms before its own onset.
        assert_eq!(kept[0].t_ns, 180_000_000);
    }

    #[test]
    fn a_window_ends_at_its_maximum_length_and_memory_stays_bounded() {
        let mut t = Trigger::new(10_000.0, 0.05, 1.0);
        let (pre_cap, cap) = (t.pre.capacity(), t.capture.capacity());
        feed(&mut t, &rows(0, 100, Stage::Armed, 0.0));
        let s = feed(&mut t, &rows(100, 3000, Stage::Residual, 0.0));
        assert!(
            s.is_empty(),
            "residual without a shock onset triggers nothing"
        );
        let s = feed(&mut t, &rows(3100, 3000, Stage::Shock, 5.0));
        assert_eq!(s.len(), 1, "one window, ended by its length");
        assert_eq!(s[0].end, End::MaxLength);
        assert_eq!(s[0].end_t_ns - s[0].onset_t_ns, 1_000_000_000);
        // The shock goes on: no new trigger until the stage leaves and enters it again.
        assert!(!t.capturing());
        feed(&mut t, &rows(6100, 10, Stage::Settled, 0.0));
        feed(&mut t, &rows(6110, 2000, Stage::Shock, 7.0));
        assert_eq!(t.last().unwrap().0.peak_base_mps2, 7.0);
        assert_eq!((t.pre.capacity(), t.capture.capacity()), (pre_cap, cap));
        assert_eq!(t.frozen.capacity(), cap);
        // At a rate above the one sized for, the full buffer ends the window.
        let mut t = Trigger::new(1_000.0, 0.05, 1.0);
        feed(&mut t, &rows(0, 1, Stage::Armed, 0.0));
        let s = feed(&mut t, &rows(1, 2000, Stage::Shock, 1.0));
        assert_eq!(s.len(), 1);
        assert_eq!(s[0].end, End::MaxLength);
        assert_eq!(s[0].rows, t.capture.capacity());
        assert!(s[0].duration_s() < 1.0);
    }

    #[test]
    fn a_shock_under_way_when_the_monitor_starts_does_not_trigger() {
        let mut t = Trigger::new(10_000.0, 0.05, 5.0);
        feed(&mut t, &rows(0, 10, Stage::Shock, 5.0));
        assert!(!t.capturing());
        assert!(feed(&mut t, &rows(10, 10, Stage::Settled, 0.0)).is_empty());
        feed(&mut t, &rows(20, 10, Stage::Shock, 5.0));
        assert!(t.capturing(), "the next onset does");
    }

    #[test]
    fn a_restarted_source_voids_the_capture() {
        let mut t = Trigger::new(10_000.0, 0.05, 5.0);
        feed(&mut t, &rows(990, 10, Stage::Armed, 0.0));
        feed(&mut t, &rows(1000, 10, Stage::Shock, 5.0));
        assert!(t.capturing());
        feed(&mut t, &rows(0, 10, Stage::Armed, 0.0));
        assert!(!t.capturing());
        assert!(t.last().is_none());
    }
}
