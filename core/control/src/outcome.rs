//! What the pipeline produces, in the controller's own terms: the coil decision, the
//! estimates for telemetry, the events and the status. Nothing here knows the process that
//! runs the pipeline (when it published, how long a sample took, how old it was):
//! [`crate::publish`] adds that when it makes the `rig_protocol` payloads.

use core::fmt::Write;

use rig_protocol::{CoilState, CommandReason, EVENT_TEXT_LEN, EventKind, FaultCode, Mode, Stage};

use crate::estimator::Estimate;

/// The coil decision for one sample, or a safe-state command.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Command {
    /// Counts every command the pipeline issued, safe-state ones included.
    pub seq: u64,
    /// The sample it answers.
    pub answers_seq: u64,
    /// That sample's time, ns.
    pub sample_t_ns: u64,
    pub state: CoilState,
    pub reason: CommandReason,
    /// The stage after the sample.
    pub stage: Stage,
}

impl Command {
    /// Before the first sample: nothing answered, coils off.
    pub const NONE: Self = Self {
        seq: 0,
        answers_seq: 0,
        sample_t_ns: 0,
        state: CoilState::Off,
        reason: CommandReason::Hold,
        stage: Stage::Idle,
    };

    /// The coil drive level: 1 on, 0 off.
    #[inline]
    pub fn level(&self) -> f64 {
        on_level(self.state)
    }
}

/// The drive level of a coil state: 1 on, 0 off.
#[inline]
pub fn on_level(state: CoilState) -> f64 {
    if state == CoilState::On { 1.0 } else { 0.0 }
}

/// The coil state of an on-off decision.
#[inline]
pub fn coil_state(on: bool) -> CoilState {
    if on { CoilState::On } else { CoilState::Off }
}

/// Running counts since the pipeline started (new sessions of the source go on counting).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counters {
    pub samples: u64,
    /// Samples missing from the sequence.
    pub lost: u64,
    /// Samples refused by the conditioning (NaN, saturated, implausible).
    pub rejected: u64,
    /// Changes of the commanded coil state.
    pub switches: u64,
    /// Events issued.
    pub events: u64,
}

/// What one sample estimated and decided: the telemetry, without its timing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Report {
    pub seq: u64,
    pub t_ns: u64,
    pub estimate: Estimate,
    /// The energy `V` with the stiffness acting ([`crate::monitor::energy`], App. D), J.
    pub energy_j: f64,
    /// Live decay from successive peaks: amplitude ratio per cycle, ζ_eq (4.13), period.
    pub decay_ratio: f64,
    pub zeta_eq: f64,
    pub period_s: f64,
    pub counters: Counters,
    pub stage: Stage,
    pub coil: CoilState,
    pub mode: Mode,
    pub fault: FaultCode,
    /// `rig_protocol::telemetry_flags`.
    pub flags: u32,
    /// The coil winding temperature of the thermal model, °C.
    pub coil_temperature_c: f64,
}

impl Report {
    /// Before the first sample.
    pub const NONE: Self = Self {
        seq: 0,
        t_ns: 0,
        estimate: Estimate::ZERO,
        energy_j: 0.0,
        decay_ratio: 0.0,
        zeta_eq: 0.0,
        period_s: 0.0,
        counters: Counters {
            samples: 0,
            lost: 0,
            rejected: 0,
            switches: 0,
            events: 0,
        },
        stage: Stage::Idle,
        coil: CoilState::Off,
        mode: Mode::Combined,
        fault: FaultCode::None,
        flags: 0,
        coil_temperature_c: 0.0,
    };
}

/// A snapshot of the controller for `<rig>/status` and control responses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Status {
    pub last_seq: u64,
    pub last_t_ns: u64,
    pub counters: Counters,
    pub damping: Damping,
    pub delay: Delays,
    pub stage: Stage,
    pub mode: Mode,
    pub coil: CoilState,
    pub armed: bool,
    pub fault: FaultCode,
    pub samples_flowing: bool,
    pub identified: Identified,
    pub thermal: Thermal,
    /// Each accelerometer channel's health: [base, mass].
    pub sensors: [rig_protocol::SensorHealth; 2],
}

/// The rig as the residual decays identify it (all zero until a decay was fitted).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Identified {
    pub f_on_hz: f64,
    pub f_off_hz: f64,
    /// σ = 1 − (f_off/f_on)² (5.1).
    pub sigma: f64,
    pub zeta_on: f64,
    pub zeta_off: f64,
    /// ζ_eq (4.13) for the identified σ.
    pub zeta_eq: f64,
    /// One standard deviation of f_on, f_off, σ.
    pub f_on_sd_hz: f64,
    pub f_off_sd_hz: f64,
    pub sigma_sd: f64,
    /// The coils switched this much later than the delay in use says, s.
    pub switch_offset_s: f64,
    pub samples: u64,
    pub decays: u32,
    /// Decays refused as not physical ([`crate::identify::physical`]).
    pub refused: u32,
    /// `rig_protocol::ident_flags`.
    pub flags: u32,
}

/// The coils' thermal state.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Thermal {
    /// Winding temperature of the model, °C.
    pub temperature_c: f64,
    /// Electrical power at the commanded level, W.
    pub power_w: f64,
    /// 0 normal, 1 above the warning, 2 the maximum was passed (thermal fault until reset).
    pub state: u32,
}

/// The stiffness ratio and the equivalent damping it gives.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Damping {
    /// `σ = Δk/k` (3.12) of the configured rig.
    pub sigma: f64,
    /// ζ_eq of the undamped on-off law for σ ((4.12) into (4.13)).
    pub theory: f64,
    /// ζ_eq from the live decay estimate.
    pub live: f64,
}

/// The actuation delay, s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Delays {
    /// In use: the measured one once adopted, else the configured one.
    pub in_use_s: f64,
    /// The stability limit for σ (App. D).
    pub limit_s: f64,
    /// Measured from the coil read-back (0 until measured).
    pub measured_s: f64,
}

/// Fixed-capacity event text (no allocation): what does not fit is cut off.
#[derive(Clone, Copy)]
pub struct Text {
    buf: [u8; EVENT_TEXT_LEN],
    len: usize,
}

impl Text {
    const EMPTY: Self = Self {
        buf: [0; EVENT_TEXT_LEN],
        len: 0,
    };

    /// The text, NUL-padded to the payload's length.
    pub fn bytes(&self) -> &[u8; EVENT_TEXT_LEN] {
        &self.buf
    }

    /// The text (up to the last whole character when it was cut off).
    pub fn as_str(&self) -> &str {
        let b = &self.buf[..self.len];
        core::str::from_utf8(b)
            .unwrap_or_else(|e| core::str::from_utf8(&b[..e.valid_up_to()]).unwrap_or_default())
    }
}

impl Write for Text {
    fn write_str(&mut self, s: &str) -> core::fmt::Result {
        let n = s.len().min(EVENT_TEXT_LEN - self.len);
        self.buf[self.len..self.len + n].copy_from_slice(&s.as_bytes()[..n]);
        self.len += n;
        Ok(())
    }
}

impl core::fmt::Debug for Text {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        core::fmt::Debug::fmt(self.as_str(), f)
    }
}

/// Something the controller reports, stamped with the sample it happened at.
#[derive(Debug, Clone, Copy)]
pub struct Event {
    /// Counts the pipeline's events.
    pub seq: u64,
    /// The last sample taken when it happened (0 at the start of a session).
    pub sample_seq: u64,
    /// Sample time, ns.
    pub t_ns: u64,
    pub kind: EventKind,
    pub code: FaultCode,
    /// The numbers that go with it, e.g. (z, ż) of a switch, (value, limit) of a fault.
    pub values: (f64, f64),
    /// The stage before and after (the same unless the stage changed).
    pub stage_from: Stage,
    pub stage_to: Stage,
    /// The coil state commanded when it happened.
    pub coil: CoilState,
    pub text: Text,
}

impl Event {
    const EMPTY: Self = Self {
        seq: 0,
        sample_seq: 0,
        t_ns: 0,
        kind: EventKind::Alarm,
        code: FaultCode::None,
        values: (0.0, 0.0),
        stage_from: Stage::Idle,
        stage_to: Stage::Idle,
        coil: CoilState::Off,
        text: Text::EMPTY,
    };

    pub fn text(&self) -> &str {
        self.text.as_str()
    }
}

/// Events one call can raise at most (more are dropped).
pub const MAX_EVENTS: usize = 8;

/// The events of one call.
#[derive(Debug, Clone, Copy)]
pub struct Events {
    list: [Event; MAX_EVENTS],
    n: usize,
}

impl Events {
    #[inline]
    pub fn as_slice(&self) -> &[Event] {
        &self.list[..self.n]
    }
}

impl Default for Events {
    fn default() -> Self {
        Self {
            list: [Event::EMPTY; MAX_EVENTS],
            n: 0,
        }
    }
}

/// What one call produced.
#[derive(Debug, Clone, Copy)]
pub struct Outcome {
    pub command: Command,
    pub report: Report,
    pub events: Events,
    /// The sample repeated one already processed (a lock-step resend): only the command is
    /// sent again, nothing else happened.
    pub duplicate: bool,
    /// What the sample gives the online identification (the shell forwards it).
    pub ident: crate::identify::Feed,
}

impl Default for Outcome {
    fn default() -> Self {
        Self {
            command: Command::NONE,
            report: Report::NONE,
            events: Events::default(),
            duplicate: false,
            ident: crate::identify::Feed::None,
        }
    }
}

impl Outcome {
    #[inline]
    pub fn events(&self) -> &[Event] {
        self.events.as_slice()
    }

    /// A new call: no events yet, not a duplicate.
    #[inline]
    pub fn begin(&mut self) {
        self.events.n = 0;
        self.duplicate = false;
        self.ident = crate::identify::Feed::None;
    }
}

/// The stage (before and after) and the coil state an event is stamped with.
#[derive(Debug, Clone, Copy)]
pub struct At {
    pub from: Stage,
    pub to: Stage,
    pub coil: CoilState,
}

/// The pipeline's count of the events it issued (their numbering), and of those it dropped.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
pub struct Journal {
    issued: u64,
    dropped: u64,
}

impl Journal {
    /// A decoded state's event counts are ones a run reaches (each event adds one).
    pub fn check(&self) -> Result<(), &'static str> {
        if !crate::snapshot::counts(&[self.issued, self.dropped]) {
            return Err("an event count");
        }
        Ok(())
    }

    #[inline]
    pub fn issued(&self) -> u64 {
        self.issued
    }

    /// Events dropped because their call had already raised [`MAX_EVENTS`] (not numbered).
    #[inline]
    pub fn dropped(&self) -> u64 {
        self.dropped
    }
}

/// Records events into one call's outcome, numbered on from the journal, for the sample
/// `sample_seq`.
pub struct Recorder<'a> {
    journal: &'a mut Journal,
    events: &'a mut Events,
    pub sample_seq: u64,
}

impl<'a> Recorder<'a> {
    #[inline]
    pub fn new(journal: &'a mut Journal, out: &'a mut Outcome, sample_seq: u64) -> Self {
        Self {
            journal,
            events: &mut out.events,
            sample_seq,
        }
    }

    /// An event of `kind` at `t_ns`, stamped with `at`, to be described and recorded:
    /// `rec.event(at, kind, t_ns).code(c).values(a, b).record(format_args!(…))`.
    #[inline]
    pub fn event(&mut self, at: At, kind: EventKind, t_ns: u64) -> EventBuilder<'_> {
        Recorder {
            journal: &mut *self.journal,
            events: &mut *self.events,
            sample_seq: self.sample_seq,
        }
        .into_event(at, kind, t_ns)
    }

    /// [`Recorder::event`] for a recorder made for this one event.
    #[inline]
    pub fn into_event(self, at: At, kind: EventKind, t_ns: u64) -> EventBuilder<'a> {
        EventBuilder {
            rec: self,
            at,
            kind,
            t_ns,
            code: FaultCode::None,
            values: (0.0, 0.0),
        }
    }
}

/// One event being described: fault code [`FaultCode::None`] and values `(0, 0)` unless
/// set; [`EventBuilder::record`] adds its text and records it (dropped, and counted in
/// [`Journal::dropped`], when the call's list is full).
#[must_use = "an event is recorded by `.record(text)`"]
pub struct EventBuilder<'a> {
    rec: Recorder<'a>,
    at: At,
    kind: EventKind,
    t_ns: u64,
    code: FaultCode,
    values: (f64, f64),
}

impl EventBuilder<'_> {
    /// The fault code that goes with it.
    #[inline]
    pub fn code(mut self, code: FaultCode) -> Self {
        self.code = code;
        self
    }

    /// The numbers that go with it ([`Event::values`]).
    #[inline]
    pub fn values(mut self, a: f64, b: f64) -> Self {
        self.values = (a, b);
        self
    }

    /// Records the event with its text.
    pub fn record(self, text: core::fmt::Arguments<'_>) {
        let Self {
            rec,
            at,
            kind,
            t_ns,
            code,
            values,
        } = self;
        let Some(slot) = rec.events.list.get_mut(rec.events.n) else {
            rec.journal.dropped += 1;
            return;
        };
        let mut t = Text::EMPTY;
        let _ = t.write_fmt(text);
        *slot = Event {
            seq: rec.journal.issued,
            sample_seq: rec.sample_seq,
            t_ns,
            kind,
            code,
            values,
            stage_from: at.from,
            stage_to: at.to,
            coil: at.coil,
            text: t,
        };
        rec.events.n += 1;
        rec.journal.issued += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at() -> At {
        At {
            from: Stage::Idle,
            to: Stage::Armed,
            coil: CoilState::On,
        }
    }

    #[test]
    fn events_are_numbered_on_across_calls_and_a_full_list_drops_the_rest() {
        let mut j = Journal::default();
        let mut out = Outcome::default();
        for call in 0..2u64 {
            out.begin();
            let mut rec = Recorder::new(&mut j, &mut out, 40 + call);
            for i in 0..MAX_EVENTS + 3 {
                rec.event(at(), EventKind::Alarm, 7)
                    .values(i as f64, 0.0)
                    .record(format_args!("event {i}"));
            }
            let ev = out.events();
            assert_eq!(ev.len(), MAX_EVENTS);
            assert_eq!(ev[0].seq, call * MAX_EVENTS as u64);
            assert_eq!(ev[3].text(), "event 3");
            assert_eq!(ev[3].sample_seq, 40 + call);
            assert_eq!(
                (ev[3].stage_from, ev[3].stage_to),
                (Stage::Idle, Stage::Armed)
            );
            assert_eq!(
                j.dropped(),
                3 * (call + 1),
                "the three past the list, counted"
            );
        }
        assert_eq!(j.issued(), 2 * MAX_EVENTS as u64);
    }

    #[test]
    fn an_event_has_no_code_and_zero_values_unless_given() {
        let mut j = Journal::default();
        let mut out = Outcome::default();
        let mut rec = Recorder::new(&mut j, &mut out, 5);
        rec.event(at(), EventKind::Config, 9)
            .record(format_args!("plain"));
        rec.event(at(), EventKind::Fault, 10)
            .code(FaultCode::Thermal)
            .values(1.5, -2.0)
            .record(format_args!("hot {}", 3));
        let ev = out.events();
        assert_eq!((ev[0].code, ev[0].values), (FaultCode::None, (0.0, 0.0)));
        assert_eq!((ev[0].t_ns, ev[0].text()), (9, "plain"));
        assert_eq!(
            (ev[1].code, ev[1].values),
            (FaultCode::Thermal, (1.5, -2.0))
        );
        assert_eq!(
            (ev[1].kind, ev[1].seq, ev[1].text()),
            (EventKind::Fault, 1, "hot 3")
        );
        assert_eq!((j.issued(), j.dropped()), (2, 0));
    }

    #[test]
    fn long_texts_are_cut_to_the_payload_and_stay_valid_utf8() {
        let mut t = Text::EMPTY;
        let long = "σ".repeat(EVENT_TEXT_LEN); // two bytes each
        let _ = write!(t, "x{long}");
        assert_eq!(t.bytes().len(), EVENT_TEXT_LEN);
        assert_eq!(t.bytes()[EVENT_TEXT_LEN - 1], 0xcf, "the bytes as written");
        // One ASCII byte and 63 whole σ fit; the 64th σ is cut in half.
        assert_eq!(t.as_str().chars().count(), 1 + 63);
    }

    #[test]
    fn the_command_level_follows_the_coil_state() {
        let mut c = Command::NONE;
        assert_eq!(c.level(), 0.0);
        c.state = CoilState::On;
        assert_eq!(c.level(), 1.0);
    }
}
