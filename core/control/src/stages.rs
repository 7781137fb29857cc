//! The stage machine (docs/architecture.md, *The pipeline*): Idle → Armed → Shock →
//! Residual → Settled, plus Passive and Fault. It decides the coil state each sample (the
//! shock-stage schedule 3.3, the residual law 4.3 / 6.3, or what the stage holds), takes
//! the operator's commands, and records every change of stage.

use rig_model::RigParams;
use rig_model::laws::shock_stage_law;
use rig_protocol::{CoilState, CommandReason, EventKind, FaultCode, Mode, Stage};

use crate::condition::Thresholds;
use crate::config::{Config, SafetyConfig, ShockConfig, ShockDetect};
use crate::delay::Delay;
use crate::estimator::{Estimate, Motion};
use crate::forcing::{BaseWatch, SUSTAINED_LOBES, StrongLobes};
use crate::law::{Decision, Law};
use crate::minima::{Found, MinimaDetector};
use crate::monitor::{Monitor, Trip};
use crate::outcome::{At, Recorder, coil_state};
use crate::residual::LiveDecay;

/// An operator command, applied between samples.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Operator {
    Arm,
    Disarm,
    SetMode(Mode),
    ResetFault,
}

/// Why an operator command was refused.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Refusal {
    /// A shock is being handled (Shock or Residual stage).
    Busy(Stage),
    /// A fault is latched: reset it first.
    Faulted(FaultCode),
    /// Not possible now (the reason is for people).
    NotAllowed(&'static str),
    /// The thermal fault cannot be reset while the coils are above the warning, °C.
    Hot { temperature_c: f64, warn_c: f64 },
}

impl core::fmt::Display for Refusal {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Refusal::Busy(s) => write!(
                f,
                "refused: a shock is being handled (stage {s}, or the base keeps vibrating); try again when it has settled, or disarm first"
            ),
            Refusal::Faulted(c) => write!(f, "refused: fault {c} is latched; `rigctl reset` first"),
            Refusal::NotAllowed(why) => write!(f, "refused: {why}"),
            Refusal::Hot {
                temperature_c,
                warn_c,
            } => write!(
                f,
                "refused: coils at {temperature_c:.0} °C, above the warning {warn_c:.0} °C: wait until they cool"
            ),
        }
    }
}

/// The shortest pulse: its end is not looked for earlier, ns.
const MIN_SHOCK_NS: u64 = 1_000_000;

/// Half cycles of a base forcing with no steady frequency after which it is taken for random
/// vibration ([`StageMachine::forced_hold`]): twice the half periods the frequency is
/// measured over, so that a ringing table's first, uneven lobes have passed.
const IRREGULAR_LOBES: u32 = 12;

/// Below this many stop amplitudes, chatter is the noise's and the law settles; above it,
/// it is the monitor's switch-rate fault.
const NOISE_SETTLE_AMPLITUDES: f64 = 4.0;

fn is_passive(mode: Mode) -> bool {
    matches!(mode, Mode::PassiveOn | Mode::PassiveOff)
}

/// The base's pulse in the shock stage: its onset, its end and the maxima the end is
/// judged by.
#[derive(Debug, Clone, Copy, Default, serde::Serialize, serde::Deserialize)]
struct Pulse {
    onset_ns: u64,
    end_ns: Option<u64>,
    max_xid: f64,
    max_xidd: f64,
    lobes: StrongLobes,
    /// `shock.detect = "minima"`: the circuit's detector, and when it found the first
    /// minimum (the coils went off).
    #[serde(default)]
    minima: MinimaDetector,
    #[serde(default)]
    first_minimum_ns: Option<u64>,
}

/// How the shock stage's pulse ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
enum End {
    /// The base came back to rest.
    AtRest,
    /// `shock.max_duration_s` passed.
    TooLong,
    /// `shock.detect = "minima"`: the second minimum of the base acceleration.
    SecondMinimum,
    /// The base keeps vibrating: a sustained forcing, not a shock.
    Sustained,
}

impl Pulse {
    /// A pulse from its onset; `lobe_level` is the onset threshold in use (the height the
    /// minima detector's lobe between its minima must reach).
    fn start(
        t_ns: u64,
        base_accel: f64,
        base: &BaseWatch,
        c: &ShockConfig,
        lobe_level: f64,
    ) -> Self {
        Self {
            onset_ns: t_ns,
            end_ns: None,
            max_xid: 0.0,
            max_xidd: base_accel.abs(),
            lobes: StrongLobes::start(base),
            minima: MinimaDetector::new(c.minima_hysteresis_mps2, lobe_level),
            first_minimum_ns: None,
        }
    }

    /// One sample of the shock stage; `Some(how)` when the pulse ended now.
    ///
    /// The base is back at rest when its velocity and acceleration are both small against
    /// their maxima in this shock. (The displacement is not used: integrated across the
    /// acceleration jumps of a pulse it carries an error of the order of the threshold;
    /// velocity and acceleration together already tell the end from the pulse's own zero
    /// crossings, where one of them is at its largest.) A base that keeps swinging with
    /// undiminished lobes is a vibration: lowering the stiffness for it (3.3) would hold
    /// the soft rig under a forcing, so the stage hands over to the residual stage, which
    /// knows what to do under forcing.
    fn track(&mut self, x: &Sample<'_>, c: &ShockConfig) -> Option<End> {
        let (t_ns, est) = (x.t_ns, x.est);
        self.max_xid = self.max_xid.max(est.xid.abs());
        self.max_xidd = self.max_xidd.max(est.base_accel.abs());
        let strong = self.lobes.update(x.base);
        if self.end_ns.is_some() {
            return None;
        }
        let minima = c.detect == ShockDetect::Minima;
        if minima {
            match self.minima.update(est.base_accel) {
                Some(Found::First) => self.first_minimum_ns = Some(t_ns),
                Some(Found::Second) => {
                    self.end_ns = Some(t_ns);
                    return Some(End::SecondMinimum);
                }
                None => {}
            }
        }
        // Sample time that went back (a source's clock stepping) counts as no time passed.
        let since = t_ns.saturating_sub(self.onset_ns);
        let f = c.end_fraction;
        let at_rest = est.xid.abs() < f * self.max_xid && est.base_accel.abs() < f * self.max_xidd;
        let end = if since as f64 * 1e-9 > c.max_duration_s {
            End::TooLong
        } else if strong >= SUSTAINED_LOBES {
            End::Sustained
        } else if !minima && since >= MIN_SHOCK_NS && at_rest {
            End::AtRest
        } else {
            return None;
        };
        self.end_ns = Some(t_ns);
        Some(end)
    }

    /// `shock.detect = "minima"`: the coils are on until the first minimum, off until the
    /// second, and on again `end_delay_s` after it (App. F); on throughout if the stage ended
    /// (too long, a forcing) before a first minimum.
    fn minima_law(&self, t_ns: u64, end_delay_s: f64) -> bool {
        self.first_minimum_ns.is_none() || self.over(t_ns, end_delay_s)
    }

    /// The pulse's duration τ so far as the schedule sees it: infinite until it ended, s.
    fn tau_s(&self) -> f64 {
        self.end_ns.map_or(f64::INFINITY, |e| {
            (e.saturating_sub(self.onset_ns)) as f64 * 1e-9
        })
    }

    /// The pulse ended at least `end_delay_s` (Δt2) ago.
    fn over(&self, t_ns: u64, end_delay_s: f64) -> bool {
        self.end_ns
            .is_some_and(|end| (t_ns.saturating_sub(end)) as f64 * 1e-9 >= end_delay_s)
    }
}

/// What one valid sample gives the stage machine.
#[derive(Debug, Clone, Copy)]
pub struct Sample<'a> {
    pub t_ns: u64,
    pub est: &'a Estimate,
    pub motion: Motion,
    /// The stiffness acting (coils on).
    pub acting: bool,
    /// The auto-zero is over: the estimates can be trusted.
    pub zeroed: bool,
    /// What the base is doing.
    pub base: &'a BaseWatch,
    /// The sample period, s.
    pub dt_s: f64,
    /// The estimate rests on a measured mass channel (not on the model through a clip and
    /// the recovery after it): the residual law decides only then. Meanwhile the coils are
    /// off, the soft spring: a switch from stiff to soft only ever removes energy
    /// (`½ Δk z²` of the spring's), one from soft to stiff adds it unless made at `z = 0`,
    /// which the law cannot see; and the soft spring lowers the mass's acceleration that
    /// clipped. (The law's own ideal switch to soft is at the extremum of `z`, where the
    /// mass's acceleration, and so its clip, is largest: the soft state costs it little.)
    pub measured: bool,
}

/// The parts the stage machine drives, and what it decides by.
pub struct Parts<'a> {
    pub cfg: &'a Config,
    pub rig: &'a RigParams,
    pub thresholds: &'a Thresholds,
    pub law: &'a mut Law,
    pub delay: &'a Delay,
    pub monitor: &'a mut Monitor,
    /// The live decay estimate (the vibration's period once it measured one).
    pub decay: &'a LiveDecay,
    /// The rig's mean period `T_m` (4.6), s.
    pub mean_period_s: f64,
    /// The steady forcing frequencies where switching helps, Hz: from the crossover
    /// ([`rig_model::studies::switching_crossover_hz`]) with the margin to where the
    /// benefit fades ([`rig_model::studies::switching_upper_hz`]).
    pub forced_band_hz: (f64, f64),
    /// The period the switch rate is counted over (the vibration's, or a steady forcing's
    /// when shorter), ns.
    pub period_ns: u64,
}

/// What a sample made of the stages.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Step {
    pub reason: CommandReason,
    /// A shock began (the estimator's integrators and the live decay start over).
    pub onset: bool,
    /// The law decided on the state predicted one delay ahead.
    pub predicted: bool,
    /// The shock's pulse ended: what the base does from now on is no longer the shock's.
    pub pulse_ended: bool,
}

impl Step {
    fn of(reason: CommandReason) -> Self {
        Self {
            reason,
            onset: false,
            predicted: false,
            pulse_ended: false,
        }
    }
}

/// The stage, the mode, armed or not, the latched fault and the coil state commanded.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct StageMachine {
    stage: Stage,
    mode: Mode,
    armed: bool,
    fault: FaultCode,
    since_ns: u64,
    coil: CoilState,
    /// `safety.idle_coil` and `safety.safe_coil`.
    idle: CoilState,
    safe: CoilState,
    pulse: Pulse,
    /// The residual amplitude is below the stop amplitude since.
    quiet_since: Option<u64>,
    /// The residual law is held off by a base forcing below the crossover (coils on).
    held: bool,
}

impl StageMachine {
    /// A decoded state's stage machine: the shock's lobe counts ([`StrongLobes::check`]).
    pub fn check(&self) -> Result<(), &'static str> {
        self.pulse.lobes.check()
    }

    /// At start: passive in a passive mode, else armed if `control.start_armed`.
    pub fn new(cfg: &Config) -> Self {
        let mode = cfg.control.mode;
        let mut s = Self {
            stage: Stage::Idle,
            mode,
            armed: cfg.control.start_armed && !is_passive(mode),
            fault: FaultCode::None,
            since_ns: 0,
            coil: cfg.safety.idle_coil,
            idle: cfg.safety.idle_coil,
            safe: cfg.safety.safe_coil,
            pulse: Pulse::default(),
            quiet_since: None,
            held: false,
        };
        if is_passive(mode) {
            s.stage = Stage::Passive;
            s.coil = s.passive_coil();
        } else {
            s.stage = s.rest_stage();
        }
        s
    }

    pub fn configure(&mut self, c: &SafetyConfig) {
        self.idle = c.idle_coil;
        self.safe = c.safe_coil;
    }

    #[inline]
    pub fn stage(&self) -> Stage {
        self.stage
    }

    #[inline]
    pub fn mode(&self) -> Mode {
        self.mode
    }

    #[inline]
    pub fn armed(&self) -> bool {
        self.armed
    }

    #[inline]
    pub fn fault(&self) -> FaultCode {
        self.fault
    }

    /// The coil state commanded.
    #[inline]
    pub fn coil(&self) -> CoilState {
        self.coil
    }

    /// A shock is being handled.
    #[inline]
    pub fn busy(&self) -> bool {
        matches!(self.stage, Stage::Shock | Stage::Residual)
    }

    /// Where the controller waits for the next shock: Armed if armed, else Idle.
    pub fn rest_stage(&self) -> Stage {
        if self.armed {
            Stage::Armed
        } else {
            Stage::Idle
        }
    }

    fn passive_coil(&self) -> CoilState {
        if self.mode == Mode::PassiveOff {
            CoilState::Off
        } else {
            CoilState::On
        }
    }

    /// What an event is stamped with now.
    #[inline]
    pub fn at(&self) -> At {
        At {
            from: self.stage,
            to: self.stage,
            coil: self.coil,
        }
    }

    /// Moves to `to` and records the change (nothing when already there).
    pub fn set_stage(&mut self, rec: &mut Recorder<'_>, to: Stage, t_ns: u64, why: &str) {
        self.transition(rec, to, t_ns, 0.0, why);
    }

    /// The same, with the number that goes with the change (the base acceleration at an
    /// onset).
    fn transition(&mut self, rec: &mut Recorder<'_>, to: Stage, t_ns: u64, value: f64, why: &str) {
        if to == self.stage {
            return;
        }
        let from = self.stage;
        let at = At { to, ..self.at() };
        rec.event(at, EventKind::StageChange, t_ns)
            .values(value, 0.0)
            .record(format_args!("{from} -> {to}: {why}"));
        self.stage = to;
        self.since_ns = t_ns;
    }

    /// The stage is over: coils as when idle, Settled.
    fn settle(&mut self, rec: &mut Recorder<'_>, t_ns: u64, why: &str) {
        self.coil = self.idle;
        self.set_stage(rec, Stage::Settled, t_ns, why);
    }

    /// Latches a fault: the safe coil state until an operator resets it.
    pub fn latch_fault(&mut self, rec: &mut Recorder<'_>, t_ns: u64, trip: Trip) {
        self.fault = trip.code;
        let safe = self.safe_coil();
        self.coil = safe;
        rec.event(self.at(), EventKind::Fault, t_ns)
            .code(trip.code)
            .values(trip.value, trip.limit)
            .record(format_args!(
                "{}: {}: {:.3} vs limit {:.3}; coils {safe}",
                trip.code,
                trip.why(),
                trip.value,
                trip.limit
            ));
        self.set_stage(rec, Stage::Fault, t_ns, "fault latched");
    }

    /// A shock or residual stage in progress is abandoned (its estimates are gone).
    pub fn abandon(&mut self, rec: &mut Recorder<'_>, t_ns: u64, why: &str) {
        // The last shock is no longer this one's (and its times may be another session's).
        self.pulse = Pulse::default();
        if self.busy() {
            let to = self.rest_stage();
            self.set_stage(rec, to, t_ns, why);
        }
    }

    /// The coils as the stage holds them when estimation starts again (a fault keeps the
    /// safe state).
    pub fn hold(&mut self) {
        match self.stage {
            Stage::Fault => {}
            Stage::Passive => self.coil = self.passive_coil(),
            _ => self.coil = self.idle,
        }
    }

    /// The safe coil state, stage unchanged (samples stopped).
    pub fn make_safe(&mut self) {
        self.coil = self.safe_coil();
    }

    /// The configured safe state; de-energised under a thermal fault whatever it is (hot
    /// coils must not be powered).
    pub fn safe_coil(&self) -> CoilState {
        if self.fault == FaultCode::Thermal {
            CoilState::Off
        } else {
            self.safe
        }
    }

    /// One valid sample: sets the coil state, says why.
    pub fn step(&mut self, rec: &mut Recorder<'_>, x: &Sample<'_>, p: &mut Parts<'_>) -> Step {
        if self.busy()
            && let Some(trip) = p.monitor.check_displacement(x.est.z_travel)
        {
            self.latch_fault(rec, x.t_ns, trip);
        }
        match self.stage {
            Stage::Fault => {
                self.coil = self.safe_coil();
                Step::of(CommandReason::Fault)
            }
            Stage::Passive => {
                self.coil = self.passive_coil();
                Step::of(CommandReason::Hold)
            }
            Stage::Idle => {
                self.coil = self.idle;
                Step::of(CommandReason::Hold)
            }
            Stage::Armed => self.armed_step(rec, x, p),
            Stage::Shock => self.shock_step(rec, x, p),
            Stage::Residual => self.residual_step(rec, x, p),
            Stage::Settled => {
                self.settled_step(rec, x, p);
                Step::of(CommandReason::Hold)
            }
        }
    }

    /// Waiting: a base acceleration past the onset threshold starts the shock stage (shock
    /// modes); any vibration above the start amplitude engages the law (residual and
    /// combined: a tap on the mass, a knock through the frame, no base shock needed).
    fn armed_step(&mut self, rec: &mut Recorder<'_>, x: &Sample<'_>, p: &mut Parts<'_>) -> Step {
        self.coil = self.idle;
        let th = p.thresholds;
        let base = x.est.base_accel;
        if matches!(self.mode, Mode::Combined | Mode::Shock)
            && x.zeroed
            && base.abs() > th.onset_threshold_mps2
        {
            let c = &p.cfg.shock;
            self.pulse = Pulse::start(x.t_ns, base, x.base, c, th.onset_threshold_mps2);
            self.transition(rec, Stage::Shock, x.t_ns, base, "onset");
            return Step {
                onset: true,
                ..self.shock_step(rec, x, p)
            };
        }
        if matches!(self.mode, Mode::Residual | Mode::Combined)
            && x.zeroed
            && x.motion.amp > th.start_amplitude_m
        {
            self.enter_residual(rec, x, p, "vibration above the start amplitude");
            return self.residual_step(rec, x, p);
        }
        Step::of(CommandReason::Hold)
    }

    /// The shock-stage schedule (3.3): off `Δt1` after the onset, on `Δt2` after the pulse;
    /// then the residual law (combined) or settled.
    fn shock_step(&mut self, rec: &mut Recorder<'_>, x: &Sample<'_>, p: &mut Parts<'_>) -> Step {
        let c = &p.cfg.shock;
        let ended = self.pulse.track(x, c);
        if let Some(end) = ended {
            let tau = self.pulse.tau_s();
            rec.event(self.at(), EventKind::StageChange, x.t_ns)
                .values(tau, 0.0)
                .record(format_args!(
                    "pulse ended after {:.2} ms{}",
                    tau * 1e3,
                    match end {
                        End::AtRest => "",
                        End::TooLong => " (shock.max_duration_s reached)",
                        End::SecondMinimum => " (the second minimum of the base acceleration)",
                        End::Sustained => " (the base keeps vibrating: a forcing, not a shock)",
                    }
                ));
        }
        let since_s = (x.t_ns.saturating_sub(self.pulse.onset_ns)) as f64 * 1e-9;
        let on = match c.detect {
            ShockDetect::Threshold => {
                shock_stage_law(since_s, self.pulse.tau_s(), c.onset_delay_s, c.end_delay_s)
            }
            ShockDetect::Minima => self.pulse.minima_law(x.t_ns, c.end_delay_s),
        };
        self.coil = coil_state(on);
        let mut step = Step::of(CommandReason::ShockStage);
        if self.pulse.over(x.t_ns, c.end_delay_s) {
            if self.mode == Mode::Combined {
                self.enter_residual(rec, x, p, "pulse over: residual law");
                step = self.residual_step(rec, x, p);
            } else {
                self.settle(rec, x.t_ns, "pulse over");
            }
        }
        step.pulse_ended = ended.is_some();
        step
    }

    fn enter_residual(
        &mut self,
        rec: &mut Recorder<'_>,
        x: &Sample<'_>,
        p: &mut Parts<'_>,
        why: &str,
    ) {
        p.monitor.reset();
        self.quiet_since = None;
        self.held = false;
        p.law.start(x.t_ns, x.est);
        self.set_stage(rec, Stage::Residual, x.t_ns, why);
    }

    /// Whether a base forcing holds the residual law off (coils on, the stiff rig), and why.
    ///
    /// Under a sine base acceleration the switched rig responds less than the stiff one
    /// only above the crossover `f_x` (between the mean resonance of 4.6 and `f_on`); below
    /// it, switching raises the response towards the soft rig's resonance (up to 1.8× the
    /// stiff rig's for the presets), and far below it, where the rig follows the base
    /// quasi-statically, every switch moves the equilibrium and the law chatters. So once
    /// the base has been moving for a period of the soft rig (longer than any shock pulse
    /// the thesis studies), and that long after a shock's pulse ended, the law is held off
    /// - when the forcing's frequency is steady and outside the band where switching helps:
    ///   below `f_x (1 + residual.forcing_margin)`, or above where the model's benefit has
    ///   fallen to three times the margin or the minimum dwell makes the switches late (far
    ///   above the resonances switching gains little, and the real law, with its dwell,
    ///   hysteresis and delay, loses that),
    /// - or not known yet, the last half period's frequency (a first guess) is outside that
    ///   band too and the forcing dominates the motion,
    /// - or not steady after [`IRREGULAR_LOBES`] half cycles (random vibration: what
    ///   switching does to a broadband response is not known, so the rig is held stiff).
    ///
    /// The forcing dominates when the stiff rig's forced response at that frequency and base
    /// amplitude (`m A / |k − m ω² + i c ω|`) is at least half the motion: while the rig
    /// still rings from a shock much more than the base drives it, the motion is mostly free
    /// and the law takes its energy out. Once held, that test no longer applies.
    ///
    /// `None`: the law acts; `Some(f)`: held, at forcing frequency `f` (NaN: no steady one).
    fn forced_hold(&self, x: &Sample<'_>, p: &Parts<'_>) -> Option<f64> {
        let r = &p.cfg.residual;
        let (t, base) = (x.t_ns, x.base);
        if !r.forced_hold || base.loud_for_s(t) < p.rig.period_off() {
            return None;
        }
        // A pulse that ended "later" is another session's clock: it does not count.
        let end = self.pulse.end_ns.filter(|&e| e <= t).unwrap_or(0);
        if (t - end) as f64 * 1e-9 < p.rig.period_off() {
            return None;
        }
        let (lo, hi) = p.forced_band_hz;
        let helps = |f: f64| (lo..=hi).contains(&f);
        let steady = base.frequency_hz(t);
        if self.held {
            // Released only well inside the band (the margin again: hysteresis against the
            // frequency measurement's scatter near an edge).
            let m = 1.0 + r.forcing_margin;
            return match steady {
                Some(f) if f >= lo * m && f <= hi / m => None,
                _ => Some(steady.unwrap_or(f64::NAN)),
            };
        }
        if steady.is_some_and(helps) {
            return None;
        }
        let now = base.current(t)?;
        if now.at_most && now.freq_hz >= lo {
            // Not known yet, and it may lie in the band.
            return None;
        }
        let (rough, amp) = (now.freq_hz, now.amp_mps2);
        // Fail closed: a forced response that cannot be computed counts as dominating.
        let dominates = |f: f64| {
            let forced = rig_model::studies::passive_amplitude(p.rig, true, f, amp);
            forced.is_nan() || forced >= 0.5 * x.motion.amp
        };
        match steady {
            Some(f) => dominates(f).then_some(f),
            None if base.lobes() >= IRREGULAR_LOBES => Some(f64::NAN),
            None if helps(rough) => None,
            None => dominates(rough).then_some(f64::NAN),
        }
    }

    /// The residual law held off or released by a base forcing ([`Self::forced_hold`]),
    /// with an alarm at each change. Returns whether it is held.
    fn update_hold(&mut self, rec: &mut Recorder<'_>, x: &Sample<'_>, p: &mut Parts<'_>) -> bool {
        let hold = self.forced_hold(x, p);
        if hold.is_some() == self.held {
            return self.held;
        }
        self.held = hold.is_some();
        let (lo, hi) = p.forced_band_hz;
        match hold {
            Some(f) if f.is_nan() => rec
                .event(self.at(), EventKind::Alarm, x.t_ns)
                .values(f64::NAN, lo)
                .record(format_args!(
                    "the base vibrates with no steady frequency: coils held on (stiff), residual law off"
                )),
            Some(f) => rec
                .event(self.at(), EventKind::Alarm, x.t_ns)
                .values(f, lo)
                .record(format_args!(
                    "the base vibrates at {f:.2} Hz, outside {lo:.2}-{hi:.2} Hz where switching helps: coils held on (stiff), residual law off"
                )),
            None => {
                p.law.start(x.t_ns, x.est);
                let f = x.base.frequency_hz(x.t_ns).unwrap_or(f64::NAN);
                rec.event(self.at(), EventKind::Alarm, x.t_ns)
                    .values(f, lo)
                    .record(format_args!(
                        "base forcing over or within {lo:.2}-{hi:.2} Hz: residual law on"
                    ));
            }
        }
        self.held
    }

    /// The residual law, watched by the monitor (energy per half cycle, App. D), until the
    /// amplitude stays below the stop amplitude or the stage lasted too long.
    fn residual_step(&mut self, rec: &mut Recorder<'_>, x: &Sample<'_>, p: &mut Parts<'_>) -> Step {
        let r = &p.cfg.residual;
        let held = self.update_hold(rec, x, p);
        let d = if held {
            Decision {
                on: true,
                switched: self.coil != CoilState::On,
                predicted: false,
            }
        } else if !x.measured {
            Decision {
                on: false,
                switched: self.coil != CoilState::Off,
                predicted: false,
            }
        } else {
            p.law
                .decide(x.t_ns, x.est, x.acting, &x.motion, p.delay, p.rig)
        };
        let step = |reason| Step {
            reason,
            onset: false,
            predicted: d.predicted,
            pulse_ended: false,
        };
        let (t, amp) = (x.t_ns, x.motion.amp);
        let stop = p.thresholds.stop_amplitude_m;
        if !held && d.switched && amp < NOISE_SETTLE_AMPLITUDES * stop {
            // Switching faster than the law does, down near the noise: the law stops here
            // (settles) instead of letting the monitor call it a fault.
            let recent = p.monitor.recent_switches(t, p.period_ns);
            if recent + 2 >= p.cfg.monitor.max_switches_per_period {
                self.settle(
                    rec,
                    t,
                    "switching on noise near the stop amplitude: settled",
                );
                return step(CommandReason::Hold);
            }
        }
        self.coil = coil_state(d.on);
        p.monitor
            .base_work(p.rig.mass_kg * x.est.base_accel * x.est.zd * x.dt_s);
        let band = (0.1 * amp).max(0.5 * stop);
        // Energy growth counts only where the motion is well above the estimate's noise:
        // near the stop amplitude noise alone makes half cycles "grow".
        let significant = amp > 2.0 * stop;
        if let Some(trip) = p
            .monitor
            .half_cycle(x.est.z, x.motion.energy, band, significant)
        {
            self.latch_fault(rec, t, trip);
            return step(CommandReason::Fault);
        }
        if amp < stop {
            let since = *self.quiet_since.get_or_insert(t);
            // Saturating: a source whose time went back (found by fuzzing control_request).
            if t.saturating_sub(since) as f64 * 1e-9 >= r.stop_hold_s {
                self.settle(rec, t, "amplitude below residual.stop_amplitude_m");
                return step(CommandReason::Hold);
            }
        } else {
            self.quiet_since = None;
        }
        // Under a forcing the stage goes on as long as the base does (the timer counts from
        // when the base became quiet).
        if !x.base.quiet(t) {
            self.since_ns = t;
        }
        if (t.saturating_sub(self.since_ns)) as f64 * 1e-9 > r.max_duration_s {
            self.settle(rec, t, "residual.max_duration_s reached");
            return step(CommandReason::Hold);
        }
        step(if held {
            CommandReason::Hold
        } else {
            CommandReason::Law
        })
    }

    /// Settled: armed again once the rig has been quiet for `control.rearm_after_s`.
    fn settled_step(&mut self, rec: &mut Recorder<'_>, x: &Sample<'_>, p: &Parts<'_>) {
        self.coil = self.idle;
        let quiet = x.motion.amp < p.thresholds.start_amplitude_m;
        let waited =
            x.t_ns.saturating_sub(self.since_ns) as f64 * 1e-9 >= p.cfg.control.rearm_after_s;
        if self.armed && quiet && waited {
            self.set_stage(rec, Stage::Armed, x.t_ns, "re-armed after a quiet settle");
        }
    }

    /// An operator command at sample time `t_ns` (of the last sample).
    pub fn operator(
        &mut self,
        rec: &mut Recorder<'_>,
        op: Operator,
        t_ns: u64,
    ) -> Result<(), Refusal> {
        match op {
            Operator::Arm => self.arm(rec, t_ns),
            Operator::Disarm => {
                self.disarm(rec, t_ns);
                Ok(())
            }
            Operator::SetMode(mode) => self.set_mode(rec, mode, t_ns),
            Operator::ResetFault => self.reset_fault(rec, t_ns),
        }
    }

    /// Armed: the next shock (or vibration) is handled; refused in a fault or a passive mode.
    fn arm(&mut self, rec: &mut Recorder<'_>, t_ns: u64) -> Result<(), Refusal> {
        if self.stage == Stage::Fault {
            return Err(Refusal::Faulted(self.fault));
        }
        if is_passive(self.mode) {
            return Err(Refusal::NotAllowed(
                "the mode is passive; choose combined, shock or residual first",
            ));
        }
        self.armed = true;
        rec.event(self.at(), EventKind::Operator, t_ns)
            .record(format_args!("armed"));
        if matches!(self.stage, Stage::Idle | Stage::Settled) {
            self.set_stage(rec, Stage::Armed, t_ns, "armed by the operator");
        }
        Ok(())
    }

    /// Disarmed: a shock in progress is let go, the coils held as when idle.
    fn disarm(&mut self, rec: &mut Recorder<'_>, t_ns: u64) {
        self.armed = false;
        rec.event(self.at(), EventKind::Operator, t_ns)
            .record(format_args!("disarmed"));
        if matches!(self.stage, Stage::Armed | Stage::Settled) || self.busy() {
            self.coil = self.idle;
            self.set_stage(rec, Stage::Idle, t_ns, "disarmed by the operator");
        }
    }

    /// Another mode, between shocks and without a fault.
    fn set_mode(&mut self, rec: &mut Recorder<'_>, mode: Mode, t_ns: u64) -> Result<(), Refusal> {
        if self.stage == Stage::Fault {
            return Err(Refusal::Faulted(self.fault));
        }
        if self.busy() {
            return Err(Refusal::Busy(self.stage));
        }
        self.mode = mode;
        rec.event(self.at(), EventKind::Config, t_ns)
            .values(mode as u32 as f64, 0.0)
            .record(format_args!("mode {mode}"));
        if is_passive(mode) {
            self.coil = self.passive_coil();
            self.set_stage(rec, Stage::Passive, t_ns, "passive mode");
        } else {
            let to = self.rest_stage();
            self.coil = self.idle;
            self.set_stage(rec, to, t_ns, "active mode");
        }
        Ok(())
    }

    /// The operator's explicit reset of a latched fault: unarmed, passive or idle.
    fn reset_fault(&mut self, rec: &mut Recorder<'_>, t_ns: u64) -> Result<(), Refusal> {
        if self.stage != Stage::Fault {
            return Err(Refusal::NotAllowed("no fault is latched"));
        }
        let f = self.fault;
        self.fault = FaultCode::None;
        self.armed = false;
        rec.event(self.at(), EventKind::Operator, t_ns)
            .record(format_args!("fault {f} reset by the operator"));
        self.coil = self.idle;
        let passive = is_passive(self.mode);
        let to = if passive {
            Stage::Passive
        } else {
            self.rest_stage()
        };
        self.set_stage(rec, to, t_ns, "fault reset");
        if passive {
            self.coil = self.passive_coil();
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Found by the fuzz targets pipeline_samples and control_request: a sample stamped
    /// before the shock's onset made `t_ns - onset_ns` overflow (a panic with overflow
    /// checks; without, ~584 years: the shock ended at once as "too long").
    #[test]
    fn a_shock_sample_before_the_onset_is_not_too_long() {
        let base = BaseWatch::new(1e-4, 50.0, 0.03, 0.08);
        let mut p = Pulse::start(5_000_000, 20.0, &base, &ShockConfig::default(), 2.0);
        let est = Estimate {
            base_accel: 20.0,
            ..Estimate::ZERO
        };
        let x = Sample {
            t_ns: 1_000_000,
            est: &est,
            motion: Motion {
                omega: 100.0,
                amp: 0.0,
                energy: 0.0,
            },
            acting: true,
            zeroed: true,
            base: &base,
            dt_s: 1e-4,
            measured: true,
        };
        assert_eq!(p.track(&x, &ShockConfig::default()), None);
    }
    use crate::estimator::Springs;
    use crate::outcome::{Journal, Outcome};
    use rig_model::Preset;

    /// The stage machine with its parts, driven by hand-made estimates.
    struct Bench {
        sm: StageMachine,
        cfg: Config,
        rig: RigParams,
        th: Thresholds,
        law: Law,
        delay: Delay,
        monitor: Monitor,
        base: BaseWatch,
        journal: Journal,
        out: Outcome,
    }

    impl Bench {
        fn new(cfg: Config) -> Self {
            let rig = Preset::Nylon12V.params();
            let mut delay = Delay::new(&cfg.delay, true);
            delay.configure(&cfg.delay, &rig, 1e-4);
            Self {
                sm: StageMachine::new(&cfg),
                th: Thresholds::configured(&cfg),
                law: Law::new(&cfg, 0.0),
                monitor: Monitor::for_config(&cfg.monitor),
                base: BaseWatch::new(1e-4, 53.0, 0.03, 0.078),
                journal: Journal::default(),
                out: Outcome::default(),
                cfg,
                rig,
                delay,
            }
        }

        fn op(&mut self, op: Operator) -> Result<(), Refusal> {
            self.out.begin();
            let mut rec = Recorder::new(&mut self.journal, &mut self.out, 0);
            self.sm.operator(&mut rec, op, 0)
        }

        fn step(&mut self, t_ns: u64, est: Estimate) -> Step {
            self.out.begin();
            let mut rec = Recorder::new(&mut self.journal, &mut self.out, 0);
            let x = Sample {
                t_ns,
                est: &est,
                motion: Springs::new(&self.rig).motion(&est, true),
                acting: true,
                zeroed: true,
                base: &self.base,
                dt_s: 1e-4,
                measured: true,
            };
            let mut p = Parts {
                cfg: &self.cfg,
                rig: &self.rig,
                thresholds: &self.th,
                law: &mut self.law,
                delay: &self.delay,
                monitor: &mut self.monitor,
                decay: &LiveDecay::default(),
                mean_period_s: 0.056,
                forced_band_hz: (16.6, 31.4),
                period_ns: 56_000_000,
            };
            self.sm.step(&mut rec, &x, &mut p)
        }

        fn texts(&self) -> Vec<String> {
            self.out
                .events()
                .iter()
                .map(|e| e.text().to_owned())
                .collect()
        }
    }

    fn base(accel: f64) -> Estimate {
        Estimate {
            base_accel: accel,
            ..Default::default()
        }
    }

    fn vibration(amp: f64, phase: f64) -> Estimate {
        let w = Preset::Nylon12V.params().omega_on();
        Estimate {
            z: amp * phase.cos(),
            z_travel: amp * phase.cos(),
            zd: -amp * w * phase.sin(),
            ..Default::default()
        }
    }

    #[test]
    fn the_start_is_passive_armed_or_idle_as_configured() {
        let mut cfg = Config::default();
        assert_eq!(StageMachine::new(&cfg).stage(), Stage::Idle);
        cfg.control.start_armed = true;
        assert_eq!(StageMachine::new(&cfg).stage(), Stage::Armed);
        cfg.control.mode = Mode::PassiveOff;
        let sm = StageMachine::new(&cfg);
        assert_eq!(
            (sm.stage(), sm.coil(), sm.armed()),
            (Stage::Passive, CoilState::Off, false)
        );
    }

    #[test]
    fn a_shock_runs_the_schedule_then_the_residual_law_then_settles_and_rearms() {
        let mut b = Bench::new(Config::default());
        b.op(Operator::Arm).unwrap();
        assert_eq!(b.texts(), ["armed", "idle -> armed: armed by the operator"]);
        assert_eq!(b.step(0, base(0.5)).reason, CommandReason::Hold);
        let pulse = Estimate {
            xid: -0.1,
            ..base(-30.0)
        };
        let s = b.step(1_000_000, pulse);
        assert!(s.onset && s.reason == CommandReason::ShockStage, "{s:?}");
        let onset = &b.out.events()[0];
        assert_eq!(
            (onset.stage_from, onset.stage_to),
            (Stage::Armed, Stage::Shock)
        );
        assert_eq!(
            onset.values,
            (-30.0, 0.0),
            "the base acceleration at the onset"
        );
        assert_eq!(b.sm.coil(), CoilState::Off, "Δt1 = 0: off at once");
        // The base back at rest after 10 ms: the pulse ended, Δt2 = 0, the law takes over.
        let s = b.step(11_000_000, vibration(1e-3, -0.5));
        assert_eq!(b.texts()[0], "pulse ended after 10.00 ms");
        assert_eq!(b.texts()[1], "shock -> residual: pulse over: residual law");
        assert_eq!(s.reason, CommandReason::Law);
        assert_eq!(b.sm.stage(), Stage::Residual);
        // Quiet below the stop amplitude for stop_hold_s: settled, coils held on.
        let t0 = 20_000_000;
        for i in 0..=600u64 {
            b.step(t0 + i * 100_000, vibration(1e-6, 0.0));
        }
        assert_eq!(b.sm.stage(), Stage::Settled);
        assert_eq!(b.sm.coil(), CoilState::On);
        // Quiet for rearm_after_s: armed again.
        let t1 = t0 + 601 * 100_000 + 500_000_000;
        b.step(t1, vibration(1e-6, 0.0));
        assert_eq!(b.sm.stage(), Stage::Armed);
    }

    #[test]
    fn residual_mode_engages_on_a_vibration_and_the_rattle_space_faults() {
        let mut cfg = Config::default();
        cfg.control.mode = Mode::Residual;
        cfg.monitor.max_displacement_m = 2e-4;
        let mut b = Bench::new(cfg);
        b.op(Operator::Arm).unwrap();
        assert_eq!(
            b.step(0, base(50.0)).reason,
            CommandReason::Hold,
            "no shock stage"
        );
        b.step(100_000, vibration(1e-4, -0.3));
        assert_eq!(b.sm.stage(), Stage::Residual);
        b.step(200_000, vibration(3e-4, 0.0));
        assert_eq!(b.sm.stage(), Stage::Fault);
        assert_eq!(b.sm.coil(), CoilState::Off, "the safe state");
        assert!(b.texts()[0].starts_with("amplitude: displacement left the rattle space"));
        assert_eq!(b.step(300_000, base(0.0)).reason, CommandReason::Fault);
    }

    #[test]
    fn operators_are_refused_while_busy_or_faulted_and_a_reset_rests_unarmed() {
        let mut cfg = Config::default();
        cfg.control.mode = Mode::Residual;
        let mut b = Bench::new(cfg);
        b.op(Operator::Arm).unwrap();
        b.step(0, vibration(1e-4, -0.3));
        assert_eq!(
            b.op(Operator::SetMode(Mode::Shock)),
            Err(Refusal::Busy(Stage::Residual))
        );
        assert_eq!(
            b.op(Operator::ResetFault),
            Err(Refusal::NotAllowed("no fault is latched"))
        );
        let mut rec = Recorder::new(&mut b.journal, &mut b.out, 0);
        let trip = Trip {
            code: FaultCode::SwitchRate,
            value: 9.0,
            limit: 8.0,
        };
        b.sm.latch_fault(&mut rec, 5, trip);
        assert_eq!(
            b.op(Operator::Arm),
            Err(Refusal::Faulted(FaultCode::SwitchRate))
        );
        b.op(Operator::ResetFault).unwrap();
        assert_eq!((b.sm.stage(), b.sm.armed()), (Stage::Idle, false));
        assert_eq!(b.sm.coil(), CoilState::On);
        b.op(Operator::SetMode(Mode::PassiveOff)).unwrap();
        assert_eq!(
            (b.sm.stage(), b.sm.coil()),
            (Stage::Passive, CoilState::Off)
        );
        assert!(b.op(Operator::Arm).is_err(), "passive: choose a mode first");
        b.op(Operator::SetMode(Mode::Combined)).unwrap();
        assert_eq!(b.sm.stage(), Stage::Idle, "not armed: Idle");
        b.op(Operator::Arm).unwrap();
        b.op(Operator::Disarm).unwrap();
        assert_eq!(b.sm.stage(), Stage::Idle);
    }
}
