//! The per-sample controller: condition → estimate → stage machine → law → delay handling →
//! monitor → command → telemetry (DESIGN section 4). Driven by sample time only; allocates
//! nothing, locks nothing, does no I/O after construction.

use core::fmt::Write;

use nalgebra::{Matrix2, Vector2};
use rig_model::laws::shock_stage_law;
use rig_model::propagator::Propagator;
use rig_model::{ResidualForm, RigParams};
use rig_protocol::{
    CoilCommand, CoilState, CommandReason, Event, EventKind, FaultCode, Mode, PROTOCOL_VERSION,
    RigStatus, Stage, Telemetry, sample_flags, telemetry_flags,
};

use crate::config::{Compensation, Config, EstimatorKind};
use crate::estimator::{Estimator, Noise};
use crate::monitor::{Monitor, Trip};
use crate::residual::{DelayLine, LiveDecay, ResidualLaw};

/// One sample as the controller receives it.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SampleIn {
    pub seq: u64,
    pub t_ns: u64,
    pub base_accel_mps2: f64,
    pub mass_accel_mps2: f64,
    pub flags: u32,
}

/// Events one sample can raise at most (more are counted as dropped).
pub const MAX_EVENTS: usize = 8;

/// What one sample produced.
#[derive(Debug, Clone, Copy)]
pub struct Outcome {
    pub command: CoilCommand,
    pub telemetry: Telemetry,
    pub events: [Event; MAX_EVENTS],
    pub n_events: usize,
    /// The sample repeated one already processed (a lock-step resend): only the command is
    /// sent again, nothing else happened.
    pub duplicate: bool,
}

impl Default for Outcome {
    fn default() -> Self {
        Self {
            command: CoilCommand::default(),
            telemetry: Telemetry::default(),
            events: [Event::default(); MAX_EVENTS],
            n_events: 0,
            duplicate: false,
        }
    }
}

impl Outcome {
    pub fn events(&self) -> &[Event] {
        &self.events[..self.n_events]
    }
}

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
}

impl core::fmt::Display for Refusal {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Refusal::Busy(s) => write!(
                f,
                "refused: a shock is being handled (stage {s}); try again when it has settled"
            ),
            Refusal::Faulted(c) => write!(f, "refused: fault {c} is latched; `rigctl reset` first"),
            Refusal::NotAllowed(why) => write!(f, "refused: {why}"),
        }
    }
}

/// Fixed-capacity text writer for event messages (no allocation).
struct TextBuf<const N: usize> {
    buf: [u8; N],
    len: usize,
}

impl<const N: usize> TextBuf<N> {
    fn new() -> Self {
        Self {
            buf: [0; N],
            len: 0,
        }
    }
}

impl<const N: usize> Write for TextBuf<N> {
    fn write_str(&mut self, s: &str) -> core::fmt::Result {
        for &b in s.as_bytes() {
            if self.len < N {
                self.buf[self.len] = b;
                self.len += 1;
            }
        }
        Ok(())
    }
}

/// Auto-zero of the accelerometer offsets over the first samples at rest.
#[derive(Debug, Clone, Copy, Default)]
struct Zeroing {
    n: u64,
    sum_base: f64,
    sum_mass: f64,
    sum_sq_base: f64,
    sum_sq_mass: f64,
    /// Σ|Δ| of successive base samples: the white noise's share only (σ = mean|Δ|·√π/2),
    /// whatever slow motion there is.
    sum_abs_diff_base: f64,
    prev_base: f64,
    /// The same for the mass channel: a mass still ringing (rigd restarted after a shock)
    /// has a spread far above its white noise.
    sum_abs_diff_mass: f64,
    prev_mass: f64,
    /// Σ(Δ²)² of the mass channel's second differences: white noise σ² · 6 per sample,
    /// blind to a slow vibration left in the window (its second difference is (ω·dt)² A).
    sum_sq_diff2_mass: f64,
    prev_diff_mass: f64,
    min_base: f64,
    max_base: f64,
    /// Windows restarted because the mass was moving.
    retries: u32,
    done: bool,
}

/// Windows the auto-zero waits for a moving mass to come to rest before it gives up and
/// keeps the configured offsets (40 × the 50 ms window: 2 s, far longer than the ring-down
/// of a controlled shock).
const MAX_ZERO_RETRIES: u32 = 40;
/// A mass whose spread exceeds this many times its white noise is moving: white noise
/// alone gives a ratio of 1 ± 0.1 over a window of 100 samples.
const MOVING_RATIO: f64 = 2.0;

/// Thresholds in force: the configured ones, raised to the measured noise (auto-zero).
#[derive(Debug, Clone, Copy)]
struct Thresholds {
    /// Standard deviation of the amplitude estimate at rest, m.
    amp_noise_m: f64,
    start_amplitude_m: f64,
    stop_amplitude_m: f64,
    onset_threshold_mps2: f64,
}

impl Thresholds {
    fn configured(cfg: &Config) -> Self {
        Self {
            amp_noise_m: 0.0,
            start_amplitude_m: cfg.residual.start_amplitude_m,
            stop_amplitude_m: cfg.residual.stop_amplitude_m,
            onset_threshold_mps2: cfg.shock.onset_threshold_mps2,
        }
    }

    /// Raised to the noise: the stop amplitude to `noise_stop_factor` σ_A, the start
    /// amplitude to twice the stop amplitude, the shock onset to 6 σ of the base channel
    /// (a false onset once in 10⁹ samples).
    fn for_noise(cfg: &Config, amp_noise_m: f64, base_noise_mps2: f64) -> Self {
        let r = &cfg.residual;
        let stop = r.stop_amplitude_m.max(r.noise_stop_factor * amp_noise_m);
        Self {
            amp_noise_m,
            start_amplitude_m: r.start_amplitude_m.max(2.0 * stop),
            stop_amplitude_m: stop,
            onset_threshold_mps2: cfg.shock.onset_threshold_mps2.max(6.0 * base_noise_mps2),
        }
    }
}

/// The controller.
pub struct Pipeline {
    cfg: Box<Config>,
    /// The configured rig, as rig-model describes it.
    rig: RigParams,
    dt_ns: u64,
    dt_checked: bool,
    est: Estimator,
    law: ResidualLaw,
    delay: DelayLine,
    phi_on: Matrix2<f64>,
    phi_off: Matrix2<f64>,
    monitor: Monitor,
    decay: LiveDecay,
    stage: Stage,
    mode: Mode,
    armed: bool,
    fault: FaultCode,
    stage_since_ns: u64,
    onset_ns: u64,
    shock_end_ns: Option<u64>,
    max_xi: f64,
    max_xid: f64,
    max_xidd: f64,
    quiet_since: Option<u64>,
    base_offset: f64,
    mass_offset: f64,
    zero: Zeroing,
    invalid_run: u32,
    last_seq: Option<u64>,
    last_t_ns: u64,
    last_gap_alarm_ns: Option<u64>,
    stopped: bool,
    samples: u64,
    lost: u64,
    rejected: u64,
    switches: u64,
    events: u64,
    events_dropped: u64,
    cmd_seq: u64,
    coil: CoilState,
    last_command: CoilCommand,
    delay_limit_s: f64,
    zeta_eq_theory: f64,
    predicted: bool,
    /// The source reports the coil state (it set COIL_ON at least once).
    readback_seen: bool,
    /// The last switch commanded and not yet seen in the read-back: (time, state).
    pending_switch: Option<(u64, bool)>,
    delays: [f64; DELAY_SAMPLES],
    n_delays: usize,
    measured_delay_s: f64,
    /// The measured delay in use (adopted once stable), s; None while the configured one is.
    adopted_delay_s: Option<f64>,
    /// Sensor noise measured during the auto-zero window.
    noise: Option<Noise>,
    thresholds: Thresholds,
}

/// Switches over which the measured actuation delay is a median.
const DELAY_SAMPLES: usize = 16;
/// The measured delay in use is the median of this many recent switches: one that a latency
/// spike of the transport delayed (or up to three in a row) changes nothing, while a real
/// change of the rig's delay is followed from the fifth switch on.
const DELAY_RECENT: usize = 7;

/// The delay to adopt from the measurements `delays` (a ring of `DELAY_SAMPLES`, `n` so
/// far): the median of the last `DELAY_RECENT` (at least three), when the measurements next
/// to it agree within two samples and 10 %; `None` while they do not.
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
    let median = sorted[k / 2];
    let tol = 2.0 * dt + 0.1 * median;
    (sorted[k / 2 + 1] - sorted[k / 2 - 1] <= tol).then_some(median)
}

const MIN_SHOCK_NS: u64 = 1_000_000;

/// Below this many stop amplitudes, chatter is the noise's and the law settles; above it,
/// it is the monitor's switch-rate fault.
const NOISE_SETTLE_AMPLITUDES: f64 = 4.0;

/// The stability limit of the actuation delay for the configured rig (App. D, fig. E2), s:
/// the largest delay at which the on-off law still removes energy (undamped, worst case).
pub fn delay_limit_s(cfg: &Config) -> f64 {
    let rig = cfg.rig.params();
    let sigma = rig.sigma();
    if sigma > 0.0 {
        rig_model::studies::max_stable_delay_over_tm(sigma) * rig.mean_period()
    } else {
        f64::INFINITY
    }
}
/// A sample this many sequence numbers behind the last one, with its own sample time, is a
/// duplicate (lock-step resend, late delivery); further back, or with another time, the
/// source started a new session.
const DUPLICATE_WINDOW: u64 = 1024;

/// Largest gap over which the estimator is carried on by prediction; beyond it is reset.
const MAX_PREDICTED_GAP: u64 = 1000;

impl Pipeline {
    /// A controller for a validated configuration. The stability limit of the delay for the
    /// configured σ is computed here (App. D), once.
    pub fn new(cfg: Config) -> Self {
        let dt = 1.0 / cfg.timing.rate_hz;
        let sigma = cfg.rig.sigma();
        let delay_limit_s = delay_limit_s(&cfg);
        let idle_on = cfg.safety.idle_coil == CoilState::On;
        let mut p = Self {
            rig: cfg.rig.params(),
            dt_ns: (dt * 1e9).round() as u64,
            dt_checked: false,
            est: Estimator::new(&cfg, dt),
            law: ResidualLaw::new(
                cfg.residual.law,
                cfg.residual.hysteresis,
                cfg.residual.min_dwell_s,
            ),
            delay: DelayLine::new(idle_on, 0),
            phi_on: Matrix2::identity(),
            phi_off: Matrix2::identity(),
            monitor: Monitor::new(
                cfg.monitor.growth_half_cycles,
                cfg.monitor.growth_ratio,
                cfg.monitor.max_switches_per_period,
                cfg.monitor.max_displacement_m,
            ),
            decay: LiveDecay::default(),
            stage: Stage::Idle,
            mode: cfg.control.mode,
            armed: false,
            fault: FaultCode::None,
            stage_since_ns: 0,
            onset_ns: 0,
            shock_end_ns: None,
            max_xi: 0.0,
            max_xid: 0.0,
            max_xidd: 0.0,
            quiet_since: None,
            base_offset: cfg.conditioning.base_offset_mps2,
            mass_offset: cfg.conditioning.mass_offset_mps2,
            zero: Zeroing {
                done: !cfg.conditioning.auto_zero,
                ..Default::default()
            },
            invalid_run: 0,
            last_seq: None,
            last_t_ns: 0,
            last_gap_alarm_ns: None,
            stopped: false,
            samples: 0,
            lost: 0,
            rejected: 0,
            switches: 0,
            events: 0,
            events_dropped: 0,
            cmd_seq: 0,
            coil: cfg.safety.idle_coil,
            last_command: CoilCommand::default(),
            delay_limit_s,
            zeta_eq_theory: rig_model::theory::zeta_eq(sigma),
            predicted: false,
            readback_seen: false,
            pending_switch: None,
            delays: [0.0; DELAY_SAMPLES],
            n_delays: 0,
            measured_delay_s: 0.0,
            adopted_delay_s: None,
            noise: None,
            thresholds: Thresholds::configured(&cfg),
            cfg: Box::new(cfg),
        };
        p.rebuild(dt);
        match p.mode {
            Mode::PassiveOn | Mode::PassiveOff => {
                p.stage = Stage::Passive;
                p.coil = p.passive_coil();
            }
            _ => {
                if p.cfg.control.start_armed {
                    p.armed = true;
                    p.stage = Stage::Armed;
                }
            }
        }
        p
    }

    /// Rebuilds what depends on the sample period and the run-time parameters.
    fn rebuild(&mut self, dt: f64) {
        self.rig = self.cfg.rig.params();
        let c = &self.cfg;
        let m = c.rig.mass_kg;
        let (k_on, c_on) = self.rig.k_c(true);
        let (k_off, c_off) = self.rig.k_c(false);
        self.phi_on = Propagator::new(k_on, c_on, m, dt).phi;
        self.phi_off = Propagator::new(k_off, c_off, m, dt).phi;
        self.law = ResidualLaw::new(
            c.residual.law,
            c.residual.hysteresis,
            c.residual.min_dwell_s,
        );
        self.delay
            .set_delay((self.delay_source_s() / dt).round() as usize);
        let c = &self.cfg;
        self.thresholds = match self.noise {
            Some(n) if c.estimator.adapt_noise => {
                // The softer state's ω: the larger amplitude noise of the two.
                let w = (c.rig.k_off_npm / c.rig.mass_kg).sqrt();
                Thresholds::for_noise(c, self.est.amplitude_noise(w), n.base_mps2)
            }
            _ => Thresholds::configured(c),
        };
        self.law.noise_band_m = c.residual.noise_hysteresis_factor * self.thresholds.amp_noise_m;
        self.monitor.growth_half_cycles = c.monitor.growth_half_cycles;
        self.monitor.growth_ratio = c.monitor.growth_ratio;
        self.monitor.max_switches_per_period = c.monitor.max_switches_per_period;
        self.monitor.max_displacement_m = c.monitor.max_displacement_m;
    }

    pub fn config(&self) -> &Config {
        &self.cfg
    }

    pub fn stage(&self) -> Stage {
        self.stage
    }

    pub fn coil(&self) -> CoilState {
        self.coil
    }

    /// Stability limit of the actuation delay for the configured σ (App. D), s.
    pub fn delay_limit_s(&self) -> f64 {
        self.delay_limit_s
    }

    fn passive_coil(&self) -> CoilState {
        if self.mode == Mode::PassiveOff {
            CoilState::Off
        } else {
            CoilState::On
        }
    }

    fn event(
        &mut self,
        out: &mut Outcome,
        kind: EventKind,
        t_ns: u64,
        code: FaultCode,
        values: (f64, f64),
        text: core::fmt::Arguments<'_>,
    ) {
        if out.n_events == MAX_EVENTS {
            self.events_dropped += 1;
            return;
        }
        let mut tb = TextBuf::<{ rig_protocol::EVENT_TEXT_LEN }>::new();
        let _ = tb.write_fmt(text);
        out.events[out.n_events] = Event {
            seq: self.events,
            sample_seq: self.last_seq.unwrap_or(0),
            t_ns,
            mono_ns: 0,
            value_a: values.0,
            value_b: values.1,
            version: PROTOCOL_VERSION,
            kind: kind as u32,
            stage_from: self.stage as u32,
            stage_to: self.stage as u32,
            code: code as u32,
            coil: self.coil as u32,
            text: tb.buf,
        };
        out.n_events += 1;
        self.events += 1;
    }

    fn set_stage(&mut self, out: &mut Outcome, to: Stage, t_ns: u64, why: &str) {
        if to == self.stage {
            return;
        }
        let from = self.stage;
        self.event(
            out,
            EventKind::StageChange,
            t_ns,
            FaultCode::None,
            (0.0, 0.0),
            format_args!("{from} -> {to}: {why}"),
        );
        if out.n_events > 0 {
            out.events[out.n_events - 1].stage_from = from as u32;
            out.events[out.n_events - 1].stage_to = to as u32;
        }
        self.stage = to;
        self.stage_since_ns = t_ns;
    }

    fn latch_fault(&mut self, out: &mut Outcome, t_ns: u64, trip: Trip) {
        self.fault = trip.code;
        let safe = self.cfg.safety.safe_coil;
        self.coil = safe;
        let why = match trip.code {
            FaultCode::EnergyGrowth => {
                "energy grew every half cycle (switching delay past the stability limit, or an inverted law)"
            }
            FaultCode::SwitchRate => "too many switches per period (chatter or delay)",
            FaultCode::InvalidSamples => "too many invalid samples in a row",
            FaultCode::Amplitude => "displacement left the rattle space",
            _ => "fault",
        };
        self.event(
            out,
            EventKind::Fault,
            t_ns,
            trip.code,
            (trip.value, trip.limit),
            format_args!(
                "{}: {why}: {:.3} vs limit {:.3}; coils {safe}",
                trip.code, trip.value, trip.limit
            ),
        );
        self.set_stage(out, Stage::Fault, t_ns, "fault latched");
    }

    /// Processes one sample into `out`.
    pub fn process(&mut self, s: &SampleIn, out: &mut Outcome) {
        out.n_events = 0;
        out.duplicate = false;
        if let Some(last) = self.last_seq
            && s.seq <= last
        {
            // A resend (lock-step) or a late duplicate repeats a recent sample with its own
            // sample time: answer it again, change nothing. A sequence number that went back
            // with another time is a source that started again (a new plant-sim, a board
            // reset or power-cycled): a new session.
            let behind = last - s.seq;
            let expected_t = self
                .last_t_ns
                .saturating_sub(behind.saturating_mul(self.dt_ns));
            if behind <= DUPLICATE_WINDOW && s.t_ns.abs_diff(expected_t) <= self.dt_ns / 2 {
                out.command = self.last_command;
                out.command.answers_seq = s.seq;
                out.command.sample_t_ns = s.t_ns;
                out.duplicate = true;
                return;
            }
            self.new_session(out, s, last);
        } else if let Some(last) = self.last_seq
            && s.flags & sample_flags::NEW_SESSION != 0
        {
            // The source says so (rig-daq numbers a restarted board's samples on).
            self.new_session(out, s, last);
        }
        let t = s.t_ns;
        let mut flags = 0u32;
        if self.armed {
            flags |= telemetry_flags::ARMED;
        }
        // Sequence accounting.
        if let Some(last) = self.last_seq {
            let gap = s.seq - last - 1;
            if gap > 0 {
                self.lost += gap;
                flags |= telemetry_flags::SEQUENCE_GAP;
                let acting = self.delay.acting();
                if gap <= MAX_PREDICTED_GAP {
                    for _ in 0..gap {
                        self.est.hold(acting);
                    }
                } else {
                    self.est.reset();
                }
                if self
                    .last_gap_alarm_ns
                    .is_none_or(|a| t.saturating_sub(a) > 100_000_000)
                {
                    self.last_gap_alarm_ns = Some(t);
                    let total = self.lost;
                    self.event(
                        out,
                        EventKind::Alarm,
                        t,
                        FaultCode::SequenceGap,
                        (gap as f64, total as f64),
                        format_args!("{gap} samples lost before seq {} ({total} in all)", s.seq),
                    );
                }
                if gap > MAX_PREDICTED_GAP {
                    self.abandon_stage(out, t, "estimates lost in a long sample gap");
                }
            } else if !self.dt_checked {
                self.check_rate(out, t - self.last_t_ns);
            }
        }
        self.last_seq = Some(s.seq);
        self.last_t_ns = t;
        self.samples += 1;
        if self.stopped {
            self.stopped = false;
            self.event(
                out,
                EventKind::SamplesResumed,
                t,
                FaultCode::None,
                (0.0, 0.0),
                format_args!("samples resumed at seq {}", s.seq),
            );
            self.restart_estimation(out, t, "samples resumed; estimates restarted");
        }

        // Condition: NaN, saturation and implausible values never reach the law.
        let valid = s.base_accel_mps2.is_finite()
            && s.mass_accel_mps2.is_finite()
            && s.flags & (sample_flags::BASE_SATURATED | sample_flags::MASS_SATURATED) == 0
            && s.base_accel_mps2.abs() <= self.cfg.conditioning.max_abs_accel_mps2
            && s.mass_accel_mps2.abs() <= self.cfg.conditioning.max_abs_accel_mps2;
        self.measure_delay(s, out);
        let acting = self.acting(s);
        let mut reason;
        let est;
        if !valid {
            self.rejected += 1;
            self.invalid_run += 1;
            flags |= telemetry_flags::SAMPLE_REJECTED;
            est = self.est.hold(acting);
            reason = CommandReason::InvalidSample;
            if self.invalid_run >= self.cfg.conditioning.max_invalid_run
                && self.stage != Stage::Fault
            {
                let run = self.invalid_run as f64;
                let max = self.cfg.conditioning.max_invalid_run as f64;
                self.latch_fault(
                    out,
                    t,
                    Trip {
                        code: FaultCode::InvalidSamples,
                        value: run,
                        limit: max,
                    },
                );
            }
        } else {
            self.invalid_run = 0;
            self.zeroing(out, t, s);
            let base = s.base_accel_mps2 - self.base_offset;
            let mass = s.mass_accel_mps2 - self.mass_offset;
            est = self.est.update(base, mass, acting);
            reason = self.stages(out, t, &est, acting);
        }

        // Command.
        if self.samples > 1 && self.coil as u32 != self.last_command.state {
            self.switches += 1;
            self.pending_switch = Some((t, self.coil == CoilState::On));
            let (r, c) = (reason, self.coil);
            self.event(
                out,
                EventKind::Switch,
                t,
                FaultCode::None,
                (est.z, est.zd),
                format_args!("coils {c} ({r})"),
            );
            if self.stage == Stage::Residual {
                let period = self.period_ns();
                if let Some(trip) = self.monitor.switched(t, period) {
                    self.latch_fault(out, t, trip);
                }
            }
        }
        if self.stage == Stage::Fault {
            reason = CommandReason::Fault;
        }
        let level = if self.coil == CoilState::On { 1.0 } else { 0.0 };
        self.delay.push(self.coil == CoilState::On);
        self.cmd_seq += 1;
        out.command = CoilCommand {
            seq: self.cmd_seq,
            answers_seq: s.seq,
            sample_t_ns: t,
            publish_mono_ns: 0,
            level,
            version: PROTOCOL_VERSION,
            state: self.coil as u32,
            reason: reason as u32,
            stage: self.stage as u32,
        };
        self.last_command = out.command;

        // Live decay and telemetry.
        let (k_act, _) = self.rig.k_c(acting);
        let m = self.cfg.rig.mass_kg;
        let energy = 0.5 * m * est.zd * est.zd + 0.5 * k_act * est.z * est.z;
        let omega = (k_act / m).sqrt();
        let amp = est.amplitude(omega);
        self.decay.update(
            t,
            est.z,
            est.zd,
            (0.3 * amp).max(self.thresholds.stop_amplitude_m),
            (0.5 * 2.0 * std::f64::consts::PI / omega * 1e9) as u64,
        );
        if self.predicted {
            flags |= telemetry_flags::PREDICTED;
        }
        out.telemetry = Telemetry {
            seq: s.seq,
            t_ns: t,
            base_accel_mps2: est.base_accel,
            mass_accel_mps2: est.mass_accel,
            mass_disp_m: est.v,
            mass_vel_mps: est.vd,
            base_disp_m: est.xi,
            base_vel_mps: est.xid,
            rel_disp_m: est.z,
            energy_j: energy,
            decay_ratio: self.decay.ratio,
            zeta_eq: self.decay.zeta_eq,
            period_s: self.decay.period_s,
            coil_level: level,
            compute_ns: 0,
            sample_age_ns: 0,
            switch_count: self.switches,
            lost_samples: self.lost,
            rejected_samples: self.rejected,
            version: PROTOCOL_VERSION,
            stage: self.stage as u32,
            coil_state: self.coil as u32,
            mode: self.mode as u32,
            flags,
            fault: self.fault as u32,
        };
    }

    /// The source started again: conditioning (auto-zero, noise) and estimation restart,
    /// a shock or residual stage in progress is abandoned, counters go on.
    fn new_session(&mut self, out: &mut Outcome, s: &SampleIn, last: u64) {
        let (from_t, to_t) = (self.last_t_ns as f64 * 1e-9, s.t_ns as f64 * 1e-9);
        self.event(
            out,
            EventKind::Alarm,
            s.t_ns,
            FaultCode::None,
            (s.seq as f64, last as f64),
            format_args!(
                "source restarted: seq {} at {to_t:.3} s after seq {last} at {from_t:.3} s; new session",
                s.seq
            ),
        );
        self.last_seq = None;
        self.last_gap_alarm_ns = None;
        self.dt_checked = false;
        self.stopped = false;
        self.pending_switch = None;
        self.invalid_run = 0;
        self.zero = Zeroing {
            done: !self.cfg.conditioning.auto_zero,
            ..Default::default()
        };
        self.restart_estimation(out, s.t_ns, "source restarted; estimates restarted");
    }

    /// Where the controller waits for the next shock: Armed if armed, else Idle.
    fn rest_stage(&self) -> Stage {
        if self.armed {
            Stage::Armed
        } else {
            Stage::Idle
        }
    }

    /// A shock or residual stage in progress is abandoned (its estimates are gone).
    fn abandon_stage(&mut self, out: &mut Outcome, t: u64, why: &str) {
        if matches!(self.stage, Stage::Shock | Stage::Residual) {
            let to = self.rest_stage();
            self.set_stage(out, to, t, why);
        }
    }

    /// Estimation starts again from rest: estimator, live decay and monitor reset, a stage
    /// in progress abandoned, the coils held as the stage wants (a fault keeps its state).
    fn restart_estimation(&mut self, out: &mut Outcome, t: u64, why: &str) {
        self.est.reset();
        self.decay.reset();
        self.monitor.reset();
        self.abandon_stage(out, t, why);
        if self.stage != Stage::Fault {
            self.coil = self.hold_coil();
        }
    }

    /// The actuation delay from the source's read-back of the coil (COIL_ON): the time from
    /// a switch command to the first sample that shows it.
    fn measure_delay(&mut self, s: &SampleIn, out: &mut Outcome) {
        let on = s.flags & sample_flags::COIL_ON != 0;
        self.readback_seen |= on;
        let Some((t0, want)) = self.pending_switch else {
            return;
        };
        if !self.readback_seen || on != want {
            return;
        }
        self.pending_switch = None;
        let d = s.t_ns.saturating_sub(t0) as f64 * 1e-9;
        self.delays[self.n_delays % DELAY_SAMPLES] = d;
        self.n_delays += 1;
        let n = self.n_delays.min(DELAY_SAMPLES);
        let mut sorted = self.delays;
        sorted[..n].sort_unstable_by(f64::total_cmp);
        self.measured_delay_s = sorted[n / 2];
        self.adopt_measured_delay(s.t_ns, out);
    }

    /// Adopts the measured delay for prediction (and, without a read-back, for the
    /// stiffness acting now) once it is stable: the median of the recent switches, see
    /// [`recent_delay`]. Adopted at once, also in the middle of the residual
    /// law: an unknown delay is what makes the law unstable (App. D), and a prediction
    /// horizon that grows by a few samples is a small change of the switching instant.
    fn adopt_measured_delay(&mut self, t: u64, out: &mut Outcome) {
        if !self.cfg.delay.use_measured {
            return;
        }
        let dt = self.dt_ns as f64 * 1e-9;
        let Some(median) = recent_delay(&self.delays, self.n_delays, dt) else {
            return;
        };
        if self
            .adopted_delay_s
            .is_some_and(|a| (median - a).abs() < 1.5 * dt)
        {
            return;
        }
        self.adopted_delay_s = Some(median);
        self.delay
            .set_delay((self.delay_source_s() / dt).round() as usize);
        let limit = self.delay_limit_s;
        self.event(
            out,
            EventKind::Config,
            t,
            FaultCode::None,
            (median, limit),
            format_args!(
                "actuation delay measured from the coil read-back: {:.2} ms ({:.0} % of the {:.2} ms stability limit); in use",
                median * 1e3,
                100.0 * median / limit,
                limit * 1e3
            ),
        );
    }

    /// The stiffness acting on the rig now: the source's read-back when it has one (and
    /// `delay.use_readback`), else the command issued one actuation delay ago. An observer
    /// that models the commanded stiffness while the old one still acts reads the spring
    /// force with the wrong `k` and jumps its displacement by `1/(1 − σ)`; with any
    /// unconfigured delay that jump made the law chatter.
    #[inline]
    fn acting(&self, s: &SampleIn) -> bool {
        if self.readback_seen && self.cfg.delay.use_readback {
            s.flags & sample_flags::COIL_ON != 0
        } else {
            self.delay.acting()
        }
    }

    /// The actuation delay in use, s: the measured one once adopted (and
    /// `delay.use_measured`), else the configured one.
    fn delay_source_s(&self) -> f64 {
        self.adopted_delay_s
            .filter(|_| self.cfg.delay.use_measured)
            .unwrap_or(self.cfg.delay.actuation_delay_s)
    }

    /// Start and stop amplitudes in force (raised to the measured noise), m.
    pub fn amplitudes_in_force(&self) -> (f64, f64) {
        (
            self.thresholds.start_amplitude_m,
            self.thresholds.stop_amplitude_m,
        )
    }

    /// The actuation delay measured from the coil read-back, s (0 until measured).
    pub fn measured_delay_s(&self) -> f64 {
        self.measured_delay_s
    }

    fn hold_coil(&self) -> CoilState {
        match self.stage {
            Stage::Fault => self.cfg.safety.safe_coil,
            Stage::Passive => self.passive_coil(),
            _ => self.cfg.safety.idle_coil,
        }
    }

    fn period_ns(&self) -> u64 {
        let t = if self.decay.period_s > 0.0 {
            self.decay.period_s
        } else {
            self.rig.mean_period()
        };
        (t * 1e9) as u64
    }

    fn check_rate(&mut self, out: &mut Outcome, delta_ns: u64) {
        self.dt_checked = true;
        if delta_ns == 0 {
            return;
        }
        let ratio = delta_ns as f64 / self.dt_ns as f64;
        if (ratio - 1.0).abs() > 0.01 {
            // The source samples at another rate than configured: rebuild the discretisation
            // for the real period (control timing is sample time, so this is what counts).
            let dt = delta_ns as f64 * 1e-9;
            self.dt_ns = delta_ns;
            let noise = self.noise.unwrap_or(Noise::configured(&self.cfg));
            self.est = Estimator::with_noise(&self.cfg, dt, noise);
            self.rebuild(dt);
            let (t, configured) = (self.last_t_ns, self.cfg.timing.rate_hz);
            self.event(
                out,
                EventKind::Alarm,
                t,
                FaultCode::None,
                (1.0 / dt, configured),
                format_args!(
                    "source samples at {:.1} Hz, configured {configured:.1} Hz: using the source's rate",
                    1.0 / dt
                ),
            );
        }
    }

    fn zeroing(&mut self, out: &mut Outcome, t: u64, s: &SampleIn) {
        if self.zero.done {
            return;
        }
        let z = &mut self.zero;
        if z.n == 0 {
            z.min_base = s.base_accel_mps2;
            z.max_base = s.base_accel_mps2;
        }
        z.n += 1;
        z.sum_base += s.base_accel_mps2;
        z.sum_mass += s.mass_accel_mps2;
        z.sum_sq_base += s.base_accel_mps2 * s.base_accel_mps2;
        z.sum_sq_mass += s.mass_accel_mps2 * s.mass_accel_mps2;
        z.min_base = z.min_base.min(s.base_accel_mps2);
        z.max_base = z.max_base.max(s.base_accel_mps2);
        if z.n > 1 {
            z.sum_abs_diff_base += (s.base_accel_mps2 - z.prev_base).abs();
            let d = s.mass_accel_mps2 - z.prev_mass;
            z.sum_abs_diff_mass += d.abs();
            if z.n > 2 {
                z.sum_sq_diff2_mass += (d - z.prev_diff_mass).powi(2);
            }
            z.prev_diff_mass = d;
        }
        z.prev_base = s.base_accel_mps2;
        z.prev_mass = s.mass_accel_mps2;
        let window = (self.cfg.conditioning.zero_window_s * 1e9 / self.dt_ns as f64) as u64;
        if z.n < window.max(2) {
            return;
        }
        let n = z.n as f64;
        let mean = z.sum_base / n;
        let excursion = (z.max_base - mean).max(mean - z.min_base);
        // White noise from the mean |Δ| of successive samples (σ = mean|Δ|·√π/2), and the
        // spread (standard deviation) of a channel over the window.
        let white_of =
            |sum_abs_diff: f64| sum_abs_diff / (n - 1.0) * core::f64::consts::PI.sqrt() / 2.0;
        let std = |sq: f64, mean: f64| (sq / n - mean * mean).max(0.0).sqrt();
        let white = white_of(z.sum_abs_diff_base);
        let white_mass = white_of(z.sum_abs_diff_mass);
        let spread_mass = std(z.sum_sq_mass, z.sum_mass / n);
        // (The µm/s² floor keeps the rounding of a noiseless source from counting as motion.)
        let moving = spread_mass > MOVING_RATIO * white_mass + 1e-6;
        if moving && z.retries < MAX_ZERO_RETRIES {
            // The mass still rings (a restart in the middle of a residual vibration): its
            // mean is not the offset and its spread not the noise. Wait for rest.
            let retries = z.retries + 1;
            self.zero = Zeroing {
                retries,
                ..Default::default()
            };
            if retries == 1 {
                self.event(
                    out,
                    EventKind::Alarm,
                    t,
                    FaultCode::None,
                    (spread_mass, white_mass),
                    format_args!(
                        "auto-zero waits: the mass is moving ({spread_mass:.3} m/s² rms, noise {white_mass:.3})"
                    ),
                );
            }
            return;
        }
        let z = &mut self.zero;
        if moving {
            z.done = true;
            self.event(
                out,
                EventKind::Alarm,
                t,
                FaultCode::None,
                (spread_mass, white_mass),
                format_args!(
                    "auto-zero abandoned: the mass did not come to rest ({spread_mass:.3} m/s² rms); configured offsets kept"
                ),
            );
            return;
        }
        // The base moved (a shock while zeroing) when it left its mean by half the onset
        // threshold and by far more than its noise could (6 σ: once in 10⁶ windows).
        if excursion > 0.5 * self.cfg.shock.onset_threshold_mps2 && excursion > 6.0 * white {
            // Something moved while zeroing: keep the configured offsets.
            z.done = true;
            self.event(
                out,
                EventKind::Alarm,
                t,
                FaultCode::None,
                (excursion, white),
                format_args!(
                    "auto-zero abandoned: the base moved ({excursion:.3} m/s²); configured offsets kept"
                ),
            );
        } else {
            z.done = true;
            self.base_offset = z.sum_base / n;
            self.mass_offset = z.sum_mass / n;
            // What is left of a ring-down below the motion test must not count as noise (it
            // would raise the thresholds): the second differences see only the white part.
            let white2_mass = (z.sum_sq_diff2_mass / (6.0 * (n - 2.0).max(1.0))).sqrt();
            let noise = Noise {
                base_mps2: std(z.sum_sq_base, self.base_offset),
                mass_mps2: spread_mass.min(white2_mass),
            };
            let (b, m) = (self.base_offset, self.mass_offset);
            if self.cfg.estimator.adapt_noise {
                // The observer is retuned to the noise it really gets (one Riccati solution,
                // once, while the rig is still at rest).
                let floor = 1e-3 * self.cfg.estimator.accel_noise_mps2;
                let tuned = Noise {
                    base_mps2: noise.base_mps2.max(floor),
                    mass_mps2: noise.mass_mps2.max(floor),
                };
                self.noise = Some(tuned);
                let dt = self.dt_ns as f64 * 1e-9;
                self.est = Estimator::with_noise(&self.cfg, dt, tuned);
                self.rebuild(dt);
            } else {
                self.est.reset();
            }
            let (start, stop) = self.amplitudes_in_force();
            self.event(
                out,
                EventKind::Config,
                t,
                FaultCode::None,
                (b, m),
                format_args!(
                    "offsets measured: base {b:.4}, mass {m:.4} m/s²; noise {:.4}/{:.4} m/s² rms; start/stop {:.0}/{:.0} um",
                    noise.base_mps2,
                    noise.mass_mps2,
                    start * 1e6,
                    stop * 1e6
                ),
            );
        }
    }

    /// The stage machine for one valid sample; sets `self.coil`, returns the reason.
    fn stages(
        &mut self,
        out: &mut Outcome,
        t: u64,
        est: &crate::estimator::Estimate,
        acting: bool,
    ) -> CommandReason {
        self.predicted = false;
        if matches!(self.stage, Stage::Shock | Stage::Residual)
            && let Some(trip) = self.monitor.check_displacement(est.z_travel)
        {
            self.latch_fault(out, t, trip);
        }
        let m = self.cfg.rig.mass_kg;
        let (k_act, _) = self.rig.k_c(acting);
        let omega = (k_act / m).sqrt();
        let amp = est.amplitude(omega);
        let th = self.thresholds;
        match self.stage {
            Stage::Fault => {
                self.coil = self.cfg.safety.safe_coil;
                CommandReason::Fault
            }
            Stage::Passive => {
                self.coil = self.passive_coil();
                CommandReason::Hold
            }
            Stage::Idle => {
                self.coil = self.cfg.safety.idle_coil;
                CommandReason::Hold
            }
            Stage::Armed => {
                self.coil = self.cfg.safety.idle_coil;
                let shock_modes = matches!(self.mode, Mode::Combined | Mode::Shock);
                if shock_modes && self.zero.done && est.base_accel.abs() > th.onset_threshold_mps2 {
                    self.onset_ns = t;
                    self.shock_end_ns = None;
                    self.est.reset_integrators();
                    self.max_xi = 0.0;
                    self.max_xid = 0.0;
                    self.max_xidd = est.base_accel.abs();
                    self.decay.reset();
                    let a = est.base_accel;
                    self.set_stage(out, Stage::Shock, t, "onset");
                    if out.n_events > 0 {
                        out.events[out.n_events - 1].value_a = a;
                    }
                    return self.shock(out, t, est, acting);
                }
                // Any vibration above the start amplitude engages the law in combined mode
                // too (a tap on the mass, a knock through the frame): no base shock needed.
                if matches!(self.mode, Mode::Residual | Mode::Combined)
                    && self.zero.done
                    && amp > th.start_amplitude_m
                {
                    self.enter_residual(out, t, est, "vibration above the start amplitude");
                    return self.residual(out, t, est, acting, amp, omega);
                }
                CommandReason::Hold
            }
            Stage::Shock => self.shock(out, t, est, acting),
            Stage::Residual => self.residual(out, t, est, acting, amp, omega),
            Stage::Settled => {
                self.coil = self.cfg.safety.idle_coil;
                let quiet = amp < th.start_amplitude_m;
                let waited = t.saturating_sub(self.stage_since_ns) as f64 * 1e-9
                    >= self.cfg.control.rearm_after_s;
                if self.armed && quiet && waited {
                    self.set_stage(out, Stage::Armed, t, "re-armed after a quiet settle");
                }
                CommandReason::Hold
            }
        }
    }

    fn enter_residual(
        &mut self,
        out: &mut Outcome,
        t: u64,
        est: &crate::estimator::Estimate,
        why: &str,
    ) {
        self.monitor.reset();
        self.quiet_since = None;
        self.law.start(t, est.z, est.zd, est.mass_accel);
        self.set_stage(out, Stage::Residual, t, why);
    }

    fn shock(
        &mut self,
        out: &mut Outcome,
        t: u64,
        est: &crate::estimator::Estimate,
        acting: bool,
    ) -> CommandReason {
        let c = self.cfg.shock;
        self.max_xi = self.max_xi.max(est.xi.abs());
        self.max_xid = self.max_xid.max(est.xid.abs());
        self.max_xidd = self.max_xidd.max(est.base_accel.abs());
        let since = t - self.onset_ns;
        if self.shock_end_ns.is_none() {
            // The base is back at rest when its velocity and acceleration are both small
            // against their maxima in this shock. (The displacement is not used: integrated
            // across the acceleration jumps of a pulse it carries an error of the order of
            // the threshold; velocity and acceleration together already tell the end from
            // the pulse's own zero crossings, where one of them is at its largest.)
            let f = c.end_fraction;
            let at_rest =
                est.xid.abs() < f * self.max_xid && est.base_accel.abs() < f * self.max_xidd;
            let too_long = since as f64 * 1e-9 > c.max_duration_s;
            if (since >= MIN_SHOCK_NS && at_rest) || too_long {
                self.shock_end_ns = Some(t);
                let tau = since as f64 * 1e-9;
                self.event(
                    out,
                    EventKind::StageChange,
                    t,
                    FaultCode::None,
                    (tau, 0.0),
                    format_args!(
                        "pulse ended after {:.2} ms{}",
                        tau * 1e3,
                        if too_long {
                            " (shock.max_duration_s reached)"
                        } else {
                            ""
                        }
                    ),
                );
            }
        }
        let tau = self
            .shock_end_ns
            .map_or(f64::INFINITY, |e| (e - self.onset_ns) as f64 * 1e-9);
        let on = shock_stage_law(since as f64 * 1e-9, tau, c.onset_delay_s, c.end_delay_s);
        self.coil = if on { CoilState::On } else { CoilState::Off };
        if let Some(end) = self.shock_end_ns
            && (t - end) as f64 * 1e-9 >= c.end_delay_s
        {
            match self.mode {
                Mode::Combined => {
                    self.enter_residual(out, t, est, "pulse over: residual law");
                    let (k_act, _) = self.rig.k_c(acting);
                    let omega = (k_act / self.cfg.rig.mass_kg).sqrt();
                    let amp = est.amplitude(omega);
                    return self.residual(out, t, est, acting, amp, omega);
                }
                _ => {
                    self.coil = self.cfg.safety.idle_coil;
                    self.set_stage(out, Stage::Settled, t, "pulse over");
                }
            }
        }
        CommandReason::ShockStage
    }

    fn residual(
        &mut self,
        out: &mut Outcome,
        t: u64,
        est: &crate::estimator::Estimate,
        acting: bool,
        amp: f64,
        omega: f64,
    ) -> CommandReason {
        let r = &self.cfg.residual;
        let m = self.cfg.rig.mass_kg;
        // In the residual stage the base is at rest, so the law's absolute state is the
        // relative one, which the observer estimates without drift.
        let (mut z, mut zd, mut a) = (est.z, est.zd, est.mass_accel);
        if self.cfg.delay.compensation == Compensation::Predictive && self.delay.delay() > 0 {
            let x = self
                .delay
                .predict(Vector2::new(z, zd), &self.phi_on, &self.phi_off);
            let (k, c) = self.rig.k_c(self.law.is_on());
            z = x[0];
            zd = x[1];
            a = -(k * z + c * zd) / m;
            self.predicted = true;
        } else if self.cfg.residual.law == ResidualForm::AccelVel
            && self.cfg.estimator.kind == EstimatorKind::Observer
        {
            // The observer's model acceleration: the measured one carries the full sensor
            // noise, which makes `ẍ·ẋ` chatter at small amplitudes.
            let (k, c) = self.rig.k_c(acting);
            a = -(k * z + c * zd) / m;
        }
        let was_on = self.law.is_on();
        let on = self.law.decide(t, z, zd, a, amp, omega);
        let stop = self.thresholds.stop_amplitude_m;
        if on != was_on && amp < NOISE_SETTLE_AMPLITUDES * stop {
            // Switching faster than the law does, down near the noise: the law stops here
            // (settles) instead of letting the monitor call it a fault.
            let recent = self.monitor.recent_switches(t, self.period_ns());
            if recent + 2 >= self.cfg.monitor.max_switches_per_period {
                self.coil = self.cfg.safety.idle_coil;
                self.set_stage(
                    out,
                    Stage::Settled,
                    t,
                    "switching on noise near the stop amplitude: settled",
                );
                return CommandReason::Hold;
            }
        }
        self.coil = if on { CoilState::On } else { CoilState::Off };
        // Monitor the energy per half cycle.
        let (k_act, _) = self.rig.k_c(acting);
        let energy = 0.5 * m * est.zd * est.zd + 0.5 * k_act * est.z * est.z;
        let band = (0.1 * amp).max(0.5 * stop);
        // Energy growth counts only where the motion is well above the estimate's noise:
        // near the stop amplitude noise alone makes half cycles "grow".
        let significant = amp > 2.0 * stop;
        if let Some(trip) = self.monitor.half_cycle(est.z, energy, band, significant) {
            self.latch_fault(out, t, trip);
            return CommandReason::Fault;
        }
        // End of the stage: amplitude below the threshold for the hold time.
        if amp < stop {
            let since = *self.quiet_since.get_or_insert(t);
            if (t - since) as f64 * 1e-9 >= r.stop_hold_s {
                self.coil = self.cfg.safety.idle_coil;
                self.set_stage(
                    out,
                    Stage::Settled,
                    t,
                    "amplitude below residual.stop_amplitude_m",
                );
                return CommandReason::Hold;
            }
        } else {
            self.quiet_since = None;
        }
        if (t - self.stage_since_ns) as f64 * 1e-9 > r.max_duration_s {
            self.coil = self.cfg.safety.idle_coil;
            self.set_stage(out, Stage::Settled, t, "residual.max_duration_s reached");
            return CommandReason::Hold;
        }
        CommandReason::Law
    }

    /// An operator command, applied between samples (sample time `t_ns` of the last one).
    pub fn operator(&mut self, op: Operator, out: &mut Outcome) -> Result<(), Refusal> {
        out.n_events = 0;
        let t = self.last_t_ns;
        let busy = matches!(self.stage, Stage::Shock | Stage::Residual);
        match op {
            Operator::Arm => {
                if self.stage == Stage::Fault {
                    return Err(Refusal::Faulted(self.fault));
                }
                if matches!(self.mode, Mode::PassiveOn | Mode::PassiveOff) {
                    return Err(Refusal::NotAllowed(
                        "the mode is passive; choose combined, shock or residual first",
                    ));
                }
                self.armed = true;
                self.event(
                    out,
                    EventKind::Operator,
                    t,
                    FaultCode::None,
                    (0.0, 0.0),
                    format_args!("armed"),
                );
                if matches!(self.stage, Stage::Idle | Stage::Settled) {
                    self.set_stage(out, Stage::Armed, t, "armed by the operator");
                }
            }
            Operator::Disarm => {
                self.armed = false;
                self.event(
                    out,
                    EventKind::Operator,
                    t,
                    FaultCode::None,
                    (0.0, 0.0),
                    format_args!("disarmed"),
                );
                if matches!(
                    self.stage,
                    Stage::Armed | Stage::Settled | Stage::Shock | Stage::Residual
                ) {
                    self.coil = self.cfg.safety.idle_coil;
                    self.set_stage(out, Stage::Idle, t, "disarmed by the operator");
                }
            }
            Operator::SetMode(mode) => {
                if self.stage == Stage::Fault {
                    return Err(Refusal::Faulted(self.fault));
                }
                if busy {
                    return Err(Refusal::Busy(self.stage));
                }
                self.mode = mode;
                self.event(
                    out,
                    EventKind::Config,
                    t,
                    FaultCode::None,
                    (mode as u32 as f64, 0.0),
                    format_args!("mode {mode}"),
                );
                match mode {
                    Mode::PassiveOn | Mode::PassiveOff => {
                        self.coil = self.passive_coil();
                        self.set_stage(out, Stage::Passive, t, "passive mode");
                    }
                    _ => {
                        let to = self.rest_stage();
                        self.coil = self.cfg.safety.idle_coil;
                        self.set_stage(out, to, t, "active mode");
                    }
                }
            }
            Operator::ResetFault => {
                if self.stage != Stage::Fault {
                    return Err(Refusal::NotAllowed("no fault is latched"));
                }
                let f = self.fault;
                self.fault = FaultCode::None;
                self.armed = false;
                self.est.reset();
                self.monitor.reset();
                self.decay.reset();
                self.invalid_run = 0;
                self.event(
                    out,
                    EventKind::Operator,
                    t,
                    FaultCode::None,
                    (0.0, 0.0),
                    format_args!("fault {f} reset by the operator"),
                );
                self.coil = self.cfg.safety.idle_coil;
                let to = if matches!(self.mode, Mode::PassiveOn | Mode::PassiveOff) {
                    Stage::Passive
                } else {
                    Stage::Idle
                };
                self.set_stage(out, to, t, "fault reset");
                if to == Stage::Passive {
                    self.coil = self.passive_coil();
                }
            }
        }
        Ok(())
    }

    /// Swaps in a new configuration (validated by the caller against the same rig) at a
    /// sample boundary. Refused while a shock is handled; returns the old one, so that it is
    /// dropped off the control thread.
    pub fn apply_config(
        &mut self,
        new: Box<Config>,
        out: &mut Outcome,
    ) -> Result<Box<Config>, (Refusal, Box<Config>)> {
        out.n_events = 0;
        if matches!(self.stage, Stage::Shock | Stage::Residual) {
            return Err((Refusal::Busy(self.stage), new));
        }
        let old = core::mem::replace(&mut self.cfg, new);
        let dt = self.dt_ns as f64 * 1e-9;
        self.rebuild(dt);
        let t = self.last_t_ns;
        self.event(
            out,
            EventKind::Config,
            t,
            FaultCode::None,
            (0.0, 0.0),
            format_args!("parameters changed"),
        );
        Ok(old)
    }

    /// Samples stopped (the caller's wall-clock watchdog): command the safe state once.
    /// Returns whether a command was produced.
    pub fn samples_stopped(&mut self, out: &mut Outcome) -> bool {
        let ms = self.cfg.safety.sample_timeout_ms;
        let (safe, last) = (self.cfg.safety.safe_coil, self.last_seq.unwrap_or(0));
        self.go_stopped(
            out,
            ms as f64,
            format_args!("no sample for {ms} ms after seq {last}: coils {safe}"),
        )
    }

    /// The caller's loop did not run for `gap_ms` (the process was stopped or starved):
    /// while it stood still its commands stopped and the downstream watchdogs made the coils
    /// safe. Like a sample timeout: the safe state once, estimation restarts with the next
    /// fresh sample.
    pub fn control_stalled(&mut self, out: &mut Outcome, gap_ms: f64) -> bool {
        let ms = self.cfg.safety.sample_timeout_ms;
        let safe = self.cfg.safety.safe_coil;
        self.go_stopped(
            out,
            gap_ms,
            format_args!(
                "control thread stalled for {gap_ms:.0} ms: coils {safe}; samples older than {ms} ms skipped"
            ),
        )
    }

    fn go_stopped(&mut self, out: &mut Outcome, value: f64, text: core::fmt::Arguments) -> bool {
        out.n_events = 0;
        out.duplicate = false;
        if self.stopped || self.last_seq.is_none() {
            return false;
        }
        self.stopped = true;
        self.coil = self.cfg.safety.safe_coil;
        let t = self.last_t_ns;
        self.event(
            out,
            EventKind::SamplesStopped,
            t,
            FaultCode::SampleTimeout,
            (value, 0.0),
            text,
        );
        out.command = self.safe_command(CommandReason::SampleTimeout);
        true
    }

    /// The safe-state command for shutdown (signal, panic) or a timeout.
    pub fn safe_command(&mut self, reason: CommandReason) -> CoilCommand {
        let safe = self.cfg.safety.safe_coil;
        self.cmd_seq += 1;
        let cmd = CoilCommand {
            seq: self.cmd_seq,
            answers_seq: self.last_seq.unwrap_or(0),
            sample_t_ns: self.last_t_ns,
            publish_mono_ns: 0,
            level: if safe == CoilState::On { 1.0 } else { 0.0 },
            version: PROTOCOL_VERSION,
            state: safe as u32,
            reason: reason as u32,
            stage: self.stage as u32,
        };
        self.last_command = cmd;
        cmd
    }

    pub fn is_stopped(&self) -> bool {
        self.stopped
    }

    /// A snapshot for `<rig>/status` and control responses (the caller adds timing).
    pub fn status(&self) -> RigStatus {
        RigStatus {
            last_seq: self.last_seq.unwrap_or(0),
            last_t_ns: self.last_t_ns,
            samples: self.samples,
            lost_samples: self.lost,
            rejected_samples: self.rejected,
            switch_count: self.switches,
            events: self.events,
            uptime_s: 0.0,
            sample_rate_hz: 1e9 / self.dt_ns as f64,
            sigma: self.rig.sigma(),
            zeta_eq_theory: self.zeta_eq_theory,
            zeta_eq_live: self.decay.zeta_eq,
            actuation_delay_s: self.delay_source_s(),
            delay_limit_s: self.delay_limit_s,
            measured_delay_s: self.measured_delay_s,
            compute_p99_ns: 0,
            compute_max_ns: 0,
            version: PROTOCOL_VERSION,
            stage: self.stage as u32,
            mode: self.mode as u32,
            coil_state: self.coil as u32,
            armed: self.armed as u32,
            fault: self.fault as u32,
            samples_flowing: (!self.stopped && self.last_seq.is_some()) as u32,
            // The shell knows what the thread got; it fills this in.
            realtime: 0,
        }
    }
}

#[cfg(test)]
mod delay_tests {
    use super::*;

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
        // Three agreeing switches: adopted at once.
        let r = in_use(&[1e-3, 1e-3 + dt, 1e-3]);
        assert_eq!(r[..2], [None, None]);
        assert!((r[2].unwrap() - 1e-3).abs() <= dt);
        // A steady 1 ms, then a spike of three switches at 4.8 ms (CI load): 1 ms stays in
        // use throughout and after.
        let mut v = vec![1e-3; 7];
        v.extend([4.8e-3; 3]);
        v.extend([1e-3; 3]);
        for (i, d) in in_use(&v).iter().enumerate().skip(2) {
            assert!((d.unwrap() - 1e-3).abs() < 1e-9, "switch {i}: {d:?}");
        }
        // The rig's delay really goes from 1 to 3 ms: followed from the fifth switch on.
        let mut v = vec![1e-3; 7];
        v.extend([3e-3; 6]);
        let r = in_use(&v);
        assert!((r[10].unwrap() - 1e-3).abs() < 1e-9);
        assert!((r[11].unwrap() - 3e-3).abs() < 1e-9, "{:?}", r[11]);
        assert!((r[12].unwrap() - 3e-3).abs() < 1e-9);
        // Scattered measurements: nothing adopted.
        let r = in_use(&[1e-3, 3e-3, 5e-3, 2e-3, 6e-3]);
        assert!(r.iter().all(Option::is_none), "{r:?}");
    }
}
