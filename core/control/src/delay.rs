//! Delay handling (docs/architecture.md, *The pipeline*; App. D: switching late returns
//! energy): the coil states commanded over the last actuation delay, the stiffness acting
//! now, the state one delay ahead, and the delay measured from the source's read-back of
//! the coil (COIL_ON), adopted once stable.

use nalgebra::{Matrix2, Vector2};
use rig_model::RigParams;
use rig_model::propagator::Propagator;
use rig_protocol::sample_flags;

use crate::config::DelayConfig;

/// Capacity of the delay line: 0.1 s at 100 kHz.
pub const DELAY_LINE: usize = 16_384;

/// The coil states commanded over the last actuation delay, to know which stiffness acts
/// now and to predict the state one delay ahead.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct DelayLine {
    /// One bit per sample (a plain copy, no heap: the pipeline's state is copied whole into
    /// a snapshot slot on the control thread, docs/architecture.md).
    #[serde(with = "crate::snapshot::array")]
    states: [u64; DELAY_LINE / 64],
    head: usize,
    /// Delay in samples.
    d: usize,
}

impl DelayLine {
    /// Its indices are inside the line (a snapshot's, before adoption).
    fn check(&self) -> Result<(), &'static str> {
        if self.head >= DELAY_LINE || self.d >= DELAY_LINE {
            return Err("the delay line's position");
        }
        Ok(())
    }

    pub fn new(initial_on: bool, delay_samples: usize) -> Self {
        Self {
            states: [if initial_on { u64::MAX } else { 0 }; DELAY_LINE / 64],
            head: 0,
            d: delay_samples.min(DELAY_LINE - 1),
        }
    }

    pub fn set_delay(&mut self, delay_samples: usize) {
        self.d = delay_samples.min(DELAY_LINE - 1);
    }

    pub fn delay(&self) -> usize {
        self.d
    }

    /// Records the command of this sample.
    #[inline]
    pub fn push(&mut self, on: bool) {
        self.head = (self.head + 1) % DELAY_LINE;
        let (word, bit) = (self.head / 64, self.head % 64);
        self.states[word] = (self.states[word] & !(1 << bit)) | (u64::from(on) << bit);
    }

    /// The command issued `k` samples ago (0 = the last pushed).
    #[inline]
    pub fn ago(&self, k: usize) -> bool {
        let i = (self.head + DELAY_LINE - (k % DELAY_LINE)) % DELAY_LINE;
        self.states[i / 64] >> (i % 64) & 1 == 1
    }

    /// The stiffness acting now: the command issued one delay ago.
    #[inline]
    pub fn acting(&self) -> bool {
        self.ago(self.d)
    }

    /// Free vibration of `x = [z, ż]` over the next `d` samples with the stiffness that is
    /// already commanded for each of them (`phi_on`, `phi_off`: one-sample transitions).
    #[inline]
    pub fn predict(
        &self,
        x: Vector2<f64>,
        phi_on: &Matrix2<f64>,
        phi_off: &Matrix2<f64>,
    ) -> Vector2<f64> {
        let mut x = x;
        // Sample n+j is acted on by the command issued at n+j−d, i.e. d−j samples ago.
        for j in 1..=self.d {
            let on = self.ago(self.d - j);
            x = if on { phi_on * x } else { phi_off * x };
        }
        x
    }
}

/// Switches kept: the ring of measurements a snapshot carries.
const DELAY_SAMPLES: usize = 16;
/// The delay in use is the floor of this many recent switches (see [`recent_delay`]): four
/// of them spiked change nothing, and a real increase of the rig's delay is followed once
/// all five show it.
const DELAY_RECENT: usize = 5;

/// The delay to adopt from the measurements `delays` (a ring of `DELAY_SAMPLES`, `n` so far,
/// sample period `dt`): the floor of the last `DELAY_RECENT`; `None` while it is not
/// confirmed.
///
/// Why the floor and not a median. A measurement is the time from a switch command to the
/// first sample whose read-back shows it: the rig's actuation delay, rounded up to the next
/// sample, plus whatever latency the command and the sample met on the way (a process woken
/// late, a command that reached the plant late, docs/measurements.md *Loop latency*). That
/// latency only ever adds: nothing makes a command reach the coils before the rig's own
/// delay has passed (and a switch superseded before it showed, whose read-back would be the
/// older state, is not measured, [`Delay::switched`]). So the true delay is the floor of
/// the measurements and the spikes are all above it. A median of seven followed them as soon as
/// four agreed loosely, which a rigd started under sustained CPU load saw at once (0.8-3 ms
/// adopted for a 0.4 ms delay, kept for the next switches); the over-prediction damped taps
/// to ζ 0.09-0.12 instead of 0.14 (App. D: a switch at the wrong instant returns energy;
/// docs/measurements.md *Faults, crashes and restarts*).
///
/// The rule: sort the last five; the smallest is the delay, adopted when the next-smallest
/// agrees with it within two samples and 10 % (read-back quantisation, the command's phase
/// in its sample, the rig's own jitter); before five are in (a start), when all of them
/// agree. The confirmation is for the measurements that do come out short: a switch the
/// plant's own watchdog (or rig-daq's safe state while rigd was silent) had already made,
/// whose read-back shows at once (0.2 ms for 0.4 ms seen on the serial path under load).
/// What it rejects and how fast it follows:
///
/// - up to three spiked measurements of five always (the two smallest are clean), and four
///   unless the lowest spike is within the tolerance of the clean one (then the clean one
///   is still the value); only five spiked in a row that agree move it, and two clean
///   switches bring it back;
/// - one short measurement, unless it is within the tolerance (then that is the error);
/// - at a start, three agreeing switches adopt an unknown delay at the third, as the median
///   did; a start-up burst of agreeing spikes is adopted then too (nothing tells the two
///   apart), and two clean switches among the last five correct it;
/// - a real increase of the rig's delay is adopted at the fifth switch that shows it (the
///   floor rises only when all five did), a real decrease at the second (at the first when
///   the old delay is within the tolerance of the new).
///
/// A pure function of the measurements, which are in sample time: a replay of a recording
/// takes the same decisions (docs/architecture.md, *State that outlives a rigd*).
/// `core/control/tests/delay_study.rs` measures it against the median on spiked sequences
/// (docs/measurements.md, *The delay read-back under load*).
fn recent_delay(delays: &[f64; DELAY_SAMPLES], n: usize, dt: f64) -> Option<f64> {
    let k = n.min(DELAY_RECENT);
    if k < 3 {
        return None;
    }
    let mut recent = [0.0; DELAY_RECENT];
    for (i, r) in recent[..k].iter_mut().enumerate() {
        *r = delays[(n - 1 - i) % DELAY_SAMPLES];
    }
    let sorted = &mut recent[..k];
    sorted.sort_unstable_by(f64::total_cmp);
    let floor = sorted[0];
    // A full window: the next-smallest confirms; a start: every one does.
    let confirming = if k == DELAY_RECENT {
        sorted[1]
    } else {
        sorted[k - 1]
    };
    (confirming - floor <= 2.0 * dt + 0.1 * floor).then_some(floor)
}

/// The actuation delay: configured, measured, in use; the stiffness acting; prediction.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Delay {
    cfg: DelayConfig,
    line: DelayLine,
    /// One-sample transitions of the free vibration with the coils on and off.
    phi_on: Matrix2<f64>,
    phi_off: Matrix2<f64>,
    /// The source reports the coil state (it set COIL_ON at least once).
    readback_seen: bool,
    /// The last switch commanded and not yet seen in the read-back: (time, state).
    pending_switch: Option<(u64, bool)>,
    delays: [f64; DELAY_SAMPLES],
    n_delays: usize,
    measured_s: f64,
    /// The measured delay in use (adopted once stable), s; None while the configured one is.
    adopted_s: Option<f64>,
}

impl Delay {
    /// A decoded state's delay: a line inside its bounds, delays of at most the line's
    /// length at the fastest rate.
    pub fn check(&self) -> Result<(), &'static str> {
        self.line.check()?;
        // Each measurement adds one (the ring's index).
        if !crate::snapshot::counts(&[self.n_delays as u64]) {
            return Err("the measurement count");
        }
        let ok = |d: f64| d.is_finite() && (0.0..=1.0).contains(&d);
        if !self.delays.iter().all(|&d| ok(d)) || !ok(self.measured_s) {
            return Err("a measured delay");
        }
        if self.adopted_s.is_some_and(|d| !ok(d)) {
            return Err("the delay in use");
        }
        Ok(())
    }

    /// Before [`Self::configure`]: the coils were `initial_on` for as long as the line holds.
    pub fn new(cfg: &DelayConfig, initial_on: bool) -> Self {
        Self {
            cfg: cfg.clone(),
            line: DelayLine::new(initial_on, 0),
            phi_on: Matrix2::identity(),
            phi_off: Matrix2::identity(),
            readback_seen: false,
            pending_switch: None,
            delays: [0.0; DELAY_SAMPLES],
            n_delays: 0,
            measured_s: 0.0,
            adopted_s: None,
        }
    }

    /// For the configuration, the rig model and the sample period `dt` (s) in use.
    pub fn configure(&mut self, cfg: &DelayConfig, rig: &RigParams, dt: f64) {
        let phi = |on: bool| {
            let (k, c) = rig.k_c(on);
            Propagator::new(k, c, rig.mass_kg, dt).phi
        };
        self.phi_on = phi(true);
        self.phi_off = phi(false);
        self.cfg = cfg.clone();
        self.line.set_delay((self.in_use_s() / dt).round() as usize);
    }

    /// The actuation delay in use, s: the measured one once adopted (and
    /// `delay.use_measured`), else the configured one.
    #[inline]
    pub fn in_use_s(&self) -> f64 {
        self.adopted_s
            .filter(|_| self.cfg.use_measured)
            .unwrap_or(self.cfg.actuation_delay_s)
    }

    /// The delay measured from the coil read-back (the floor of the last switches, whether
    /// or not confirmed yet, see [`recent_delay`]), s; 0 until measured.
    pub fn measured_s(&self) -> f64 {
        self.measured_s
    }

    /// The stiffness acting on the rig now: the source's read-back when it has one (and
    /// `delay.use_readback`), else the command issued one actuation delay ago. An observer
    /// that models the commanded stiffness while the old one still acts reads the spring
    /// force with the wrong `k` and jumps its displacement by `1/(1 − σ)`; with any
    /// unconfigured delay that jump made the law chatter.
    #[inline]
    pub fn acting(&self, flags: u32) -> bool {
        if self.readback_seen && self.cfg.use_readback {
            flags & sample_flags::COIL_ON != 0
        } else {
            self.line.acting()
        }
    }

    /// The stiffness the commands made act now (no read-back: samples were lost).
    #[inline]
    pub fn commanded_acting(&self) -> bool {
        self.line.acting()
    }

    /// The coil state commanded for this sample.
    #[inline]
    pub fn commanded(&mut self, on: bool) {
        self.line.push(on);
    }

    /// A switch to `on` was commanded at `t_ns`: its delay is measured when the read-back
    /// shows it. One commanded while the last is still pending measures neither: the
    /// read-back shows the older state, and the time to that is no delay of the rig (it
    /// would be the one measurement shorter than the delay, [`recent_delay`]).
    #[inline]
    pub fn switched(&mut self, t_ns: u64, on: bool) {
        self.pending_switch = match self.pending_switch {
            Some(_) => None,
            None => Some((t_ns, on)),
        };
    }

    /// A new session of the source: a switch still pending is not its to show.
    pub fn forget_pending(&mut self) {
        self.pending_switch = None;
    }

    /// The state `(z, ż)` one delay ahead, under the commands already issued (App. D);
    /// `None` without a delay to predict over.
    #[inline]
    pub fn predict(&self, z: f64, zd: f64) -> Option<Vector2<f64>> {
        (self.line.delay() > 0).then(|| {
            self.line
                .predict(Vector2::new(z, zd), &self.phi_on, &self.phi_off)
        })
    }

    /// One sample's read-back (`flags`, at `t_ns`; sample period `dt`, s): the time from a
    /// switch command to the first sample that shows it is the actuation delay. Returns the
    /// delay when it is adopted for use (see [`Self::adopt`]).
    #[inline]
    pub fn observe(&mut self, t_ns: u64, flags: u32, dt: f64) -> Option<f64> {
        let on = flags & sample_flags::COIL_ON != 0;
        self.readback_seen |= on;
        let (t0, want) = self.pending_switch?;
        if !self.readback_seen || on != want {
            return None;
        }
        self.pending_switch = None;
        self.measured(t_ns.saturating_sub(t0) as f64 * 1e-9, dt)
    }

    /// A switch took `d` s to show: the smallest of the last ones is the delay measured
    /// (latency only adds to a measurement, [`recent_delay`]).
    fn measured(&mut self, d: f64, dt: f64) -> Option<f64> {
        self.delays[self.n_delays % DELAY_SAMPLES] = d;
        self.n_delays += 1;
        let k = self.n_delays.min(DELAY_RECENT);
        self.measured_s = (0..k)
            .map(|i| self.delays[(self.n_delays - 1 - i) % DELAY_SAMPLES])
            .fold(f64::INFINITY, f64::min);
        self.adopt(dt)
    }

    /// Adopts the measured delay for prediction (and, without a read-back, for the
    /// stiffness acting now) once it is stable: the confirmed floor of the recent switches,
    /// see [`recent_delay`]. Adopted at once, also in the middle of the residual law: an
    /// unknown delay is what makes the law unstable (App. D), and a prediction horizon
    /// that grows by a few samples is a small change of the switching instant.
    fn adopt(&mut self, dt: f64) -> Option<f64> {
        if !self.cfg.use_measured {
            return None;
        }
        let floor = recent_delay(&self.delays, self.n_delays, dt)?;
        if self.adopted_s.is_some_and(|a| (floor - a).abs() < 1.5 * dt) {
            return None;
        }
        self.adopted_s = Some(floor);
        self.line.set_delay((self.in_use_s() / dt).round() as usize);
        Some(floor)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rig_model::Preset;

    /// The delay in use after each measurement (`None`: the configured one still).
    fn in_use(values: &[f64]) -> Vec<Option<f64>> {
        let mut ring = [0.0; DELAY_SAMPLES];
        let mut using = None;
        let mut out = Vec::new();
        for (n, &v) in values.iter().enumerate() {
            ring[n % DELAY_SAMPLES] = v;
            if let Some(d) = recent_delay(&ring, n + 1, 1e-4) {
                using = Some(d);
            }
            out.push(using);
        }
        out
    }

    #[test]
    fn a_latency_spike_is_not_adopted_and_a_real_change_is() {
        let dt = 1e-4;
        let near = |d: Option<f64>, want: f64| d.is_some_and(|d| (d - want).abs() < 1e-9);
        // Three agreeing switches: adopted at once, the smallest of them.
        let r = in_use(&[1e-3, 1e-3 + dt, 1e-3]);
        assert_eq!(r[..2], [None, None]);
        assert!(near(r[2], 1e-3), "{r:?}");
        // A steady 1 ms, then a spike of four switches at 4.8 ms (CI load): 1 ms stays in
        // use throughout and after.
        let mut v = vec![1e-3; 7];
        v.extend([4.8e-3; 4]);
        v.extend([1e-3; 3]);
        for (i, d) in in_use(&v).iter().enumerate().skip(2) {
            assert!(near(*d, 1e-3), "switch {i}: {d:?}");
        }
        // Four spikes that agree with the clean switch left among the last five (a 0.3 ms
        // spike on 2 ms is within the tolerance): the clean one is the value.
        let mut v = vec![2e-3; 5];
        v.extend([2.3e-3; 4]);
        assert!(in_use(&v).iter().skip(2).all(|&d| near(d, 2e-3)));
        // Five agreeing spikes in a row are a real change to the rule; two clean switches
        // bring it back.
        let mut v = vec![1e-3; 5];
        v.extend([3e-3; 5]);
        v.extend([1e-3; 2]);
        let r = in_use(&v);
        assert!(near(r[8], 1e-3) && near(r[9], 3e-3) && near(r[10], 3e-3));
        assert!(near(r[11], 1e-3), "{:?}", r[11]);
        // The rig's delay really goes from 1 to 3 ms: followed from the fifth switch on.
        let mut v = vec![1e-3; 7];
        v.extend([3e-3; 6]);
        let r = in_use(&v);
        assert!(near(r[10], 1e-3));
        assert!(near(r[11], 3e-3), "{:?}", r[11]);
        assert!(near(r[12], 3e-3));
        // And from 3 back to 1 ms: from the second switch on.
        let mut v = vec![3e-3; 7];
        v.extend([1e-3; 3]);
        let r = in_use(&v);
        assert!(
            near(r[7], 3e-3) && near(r[8], 1e-3) && near(r[9], 1e-3),
            "{r:?}"
        );
        // One short measurement (a switch the plant's watchdog had already made): not
        // adopted, there is no second one to confirm it.
        let mut v = vec![1e-3; 7];
        v.push(2e-4);
        v.extend([1e-3; 3]);
        assert!(in_use(&v).iter().skip(2).all(|&d| near(d, 1e-3)));
        // A start under load, the first three spiked and scattered: nothing adopted until
        // two clean ones are among the last five.
        let r = in_use(&[2.1e-3, 1.4e-3, 3.0e-3, 4e-4, 4e-4 + dt]);
        assert!(r[..4].iter().all(Option::is_none), "{r:?}");
        assert!(near(r[4], 4e-4), "{r:?}");
        // The first three spiked and agreeing (sustained load): no rule tells them from a
        // real delay, so they are adopted at the third switch, and two clean ones correct
        // them.
        let r = in_use(&[2.0e-3, 2.1e-3, 2.05e-3, 4e-4, 4e-4]);
        assert!(
            near(r[2], 2.0e-3) && near(r[3], 2.0e-3) && near(r[4], 4e-4),
            "{r:?}"
        );
        // Scattered measurements: nothing adopted.
        let r = in_use(&[1e-3, 3e-3, 5e-3, 2e-3, 6e-3]);
        assert!(r.iter().all(Option::is_none), "{r:?}");
    }

    #[test]
    fn delay_line_reports_the_acting_state_and_predicts() {
        let mut dl = DelayLine::new(true, 3);
        for on in [false, false, true, true] {
            dl.push(on);
        }
        // pushed: F F T T (last); 3 samples ago = F
        assert!(!dl.acting());
        assert!(dl.ago(0));
        let phi_on = Matrix2::new(0.0, 1.0, 1.0, 0.0);
        let phi_off = Matrix2::identity();
        // next 3 samples acted on by commands 2, 1, 0 ago: F, T, T
        let x = dl.predict(Vector2::new(1.0, 2.0), &phi_on, &phi_off);
        assert_eq!(x, Vector2::new(1.0, 2.0)); // identity, swap, swap
    }

    const DT: f64 = 1e-4;
    const MS: u64 = 1_000_000;

    fn delay(cfg: DelayConfig) -> Delay {
        let mut d = Delay::new(&cfg, true);
        d.configure(&cfg, &Preset::Nylon12V.params(), DT);
        d
    }

    /// Switches at 0, 10, 20 ... ms, each seen in the read-back `lag` ms later.
    fn switches(d: &mut Delay, lags_ms: &[u64]) -> Vec<Option<f64>> {
        let mut adopted = Vec::new();
        for (i, &lag) in lags_ms.iter().enumerate() {
            let t0 = 10 * MS * i as u64;
            let on = i % 2 == 1;
            d.switched(t0, on);
            // The read-back shows the old state until the delay has passed.
            let old = if on { 0 } else { sample_flags::COIL_ON };
            assert_eq!(d.observe(t0 + MS / 10, old, DT), None);
            let new = if on { sample_flags::COIL_ON } else { 0 };
            adopted.push(d.observe(t0 + lag * MS, new, DT));
        }
        adopted
    }

    #[test]
    fn the_read_back_measures_the_delay_and_three_agreeing_switches_adopt_it() {
        let mut d = delay(DelayConfig {
            actuation_delay_s: 0.002,
            ..Default::default()
        });
        assert_eq!(d.in_use_s(), 0.002);
        let got = switches(&mut d, &[4, 4, 4, 4]);
        assert_eq!(got[..2], [None, None]);
        assert!((got[2].unwrap() - 0.004).abs() < 1e-12, "{got:?}");
        assert_eq!(got[3], None, "the same delay again: nothing new to adopt");
        assert!((d.measured_s() - 0.004).abs() < 1e-12);
        assert!((d.in_use_s() - 0.004).abs() < 1e-12);
        assert!(d.predict(1e-3, 0.0).is_some(), "40 samples to predict over");
        // Without `use_measured` it is measured, never used.
        let mut d = delay(DelayConfig {
            use_measured: false,
            ..Default::default()
        });
        assert_eq!(switches(&mut d, &[4, 4, 4]), [None, None, None]);
        assert!((d.measured_s() - 0.004).abs() < 1e-12);
        assert_eq!(d.in_use_s(), 0.0);
        assert!(
            d.predict(1e-3, 0.0).is_none(),
            "no delay: nothing to predict"
        );
    }

    #[test]
    fn a_switch_superseded_before_it_showed_is_not_measured() {
        let mut d = delay(DelayConfig::default());
        // Switches at 0, 10, 20 ms (off, on, off), 4 ms each: adopted.
        switches(&mut d, &[4, 4, 4]);
        assert!((d.in_use_s() - 0.004).abs() < 1e-12);
        // On at 30 ms and off again at 31 ms, before the read-back showed the first: it
        // still shows off, which is no delay of the rig (it would measure 0.1 ms).
        d.switched(30 * MS, true);
        d.switched(31 * MS, false);
        assert_eq!(d.observe(31 * MS + MS / 10, 0, DT), None);
        assert!((d.measured_s() - 0.004).abs() < 1e-12, "{}", d.measured_s());
        // The next switch is measured again.
        d.switched(40 * MS, true);
        assert_eq!(d.observe(43 * MS, 0, DT), None);
        assert_eq!(d.observe(44 * MS, sample_flags::COIL_ON, DT), None);
        assert!((d.in_use_s() - 0.004).abs() < 1e-12);
        assert_eq!(d.n_delays, 4);
    }

    #[test]
    fn the_acting_stiffness_is_the_read_back_once_seen_else_the_delay_line() {
        let mut d = delay(DelayConfig {
            actuation_delay_s: 3.0 * DT,
            ..Default::default()
        });
        for on in [false, true, true] {
            d.commanded(on);
        }
        // No read-back seen yet: the command three samples ago (the initial on state).
        assert!(d.acting(0));
        d.commanded(true);
        assert!(
            !d.acting(0) && !d.commanded_acting(),
            "the off command, 3 samples ago"
        );
        d.observe(0, sample_flags::COIL_ON, DT);
        assert!(d.acting(sample_flags::COIL_ON));
        assert!(!d.acting(0), "the read-back rules");
        let mut d = delay(DelayConfig {
            use_readback: false,
            ..Default::default()
        });
        d.observe(0, sample_flags::COIL_ON, DT);
        d.commanded(false);
        assert!(
            !d.acting(sample_flags::COIL_ON),
            "read-back not used: the command"
        );
    }
}
