//! The per-sample controller (docs/architecture.md, *The pipeline*): intake → condition →
//! estimate → stage machine → law → delay handling → monitor → command → report, each step
//! a part of its own module, composed here. Driven by sample time only; allocates nothing,
//! locks nothing, does no I/O after construction.

use rig_model::RigParams;
use rig_protocol::{
    CoilState, CommandReason, EventKind, FaultCode, SensorHealth, Stage, ident_flags, sample_flags,
    telemetry_flags,
};

use crate::condition::{Conditioner, Thresholds, Zeroed};
use crate::config::Config;
use crate::decayfit::DecayFit;
use crate::delay::Delay;
use crate::estimator::{Estimate, Estimator, Motion, Noise, Springs};
use crate::forcing::BaseWatch;
use crate::health::{self, ChannelWatch, Clip};
use crate::identify::Splitter;
use crate::intake::{Arrival, Intake, SampleIn};
use crate::law::Law;
use crate::monitor::{Monitor, Trip};
use crate::outcome::{
    Command, Counters, Damping, Delays, EventBuilder, Identified, Journal, Outcome, Recorder,
    Report, Status,
};
use crate::residual::LiveDecay;
use crate::stages::{Operator, Parts, Refusal, Sample, StageMachine};
use crate::thermal::{Crossing, ThermalGuard};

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

/// The longest interval the thermal model integrates at one level, s: after the sample
/// timeout the watchdog made the coils safe, what they did in a longer gap is not known.
fn thermal_max_dt_s(cfg: &Config) -> f64 {
    cfg.safety.sample_timeout_ms as f64 * 1e-3
}

/// The commands issued: their count, the last one (answered again to a duplicate), and how
/// many changed the coil state.
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
struct Commands {
    issued: u64,
    last: Command,
    switches: u64,
}

impl Commands {
    fn issue(
        &mut self,
        answers_seq: u64,
        sample_t_ns: u64,
        state: CoilState,
        reason: CommandReason,
        stage: Stage,
    ) -> Command {
        self.issued += 1;
        let c = Command {
            seq: self.issued,
            answers_seq,
            sample_t_ns,
            state,
            reason,
            stage,
        };
        self.last = c;
        c
    }
}

/// How the event of a stalled control loop ([`Pipeline::control_stalled`]) begins: rigd's
/// server finds it by this to attribute the stall to the machine or to rigd.
pub const STALL_TEXT: &str = "control thread stalled for";

/// The controller. A clone carries on independently from the same state (the fuzz targets
/// start every input from a clone instead of paying `new`'s delay-limit study each time).
#[derive(Clone)]
pub struct Pipeline {
    cfg: Box<Config>,
    rig: RigParams,
    springs: Springs,
    /// `T_m` of the rig (4.6): the vibration's period until the live decay measured one, s.
    mean_period_s: f64,
    intake: Intake,
    cond: Conditioner,
    thresholds: Thresholds,
    /// The sensor noise the estimator is tuned to, once measured (`estimator.adapt_noise`).
    tuned_noise: Option<Noise>,
    est: Estimator,
    stages: StageMachine,
    law: Law,
    delay: Delay,
    monitor: Monitor,
    decay: LiveDecay,
    commands: Commands,
    journal: Journal,
    /// The last valid sample's law decided on the predicted state.
    predicted: bool,
    delay_limit_s: f64,
    zeta_eq_theory: f64,
    /// The last identification of the rig from its residual decays.
    identified: Identified,
    /// Which samples make a residual decay for the identification.
    splitter: Splitter,
    /// The coils' thermal model and its limits.
    thermal: ThermalGuard,
    /// What the base is doing (a forcing, its frequency).
    base: BaseWatch,
    /// The model's switching crossover and the frequency where its benefit fades to three
    /// margins (computed once: the rig and the margin are not run-time parameters), Hz.
    crossover_hz: f64,
    upper_hz: f64,
    /// The band of steady forcing frequencies where switching helps, Hz.
    forced_band_hz: (f64, f64),
    /// The accelerometer channels' health: [base, mass].
    sensors: [ChannelWatch; 2],
}

/// What a [`Pipeline`] learned and where it is: everything but its configuration and what
/// follows from it alone (the rig's model, the delay's stability limit, the band limits).
/// Plain data with no heap, so that the control thread copies it whole into a preallocated
/// slot ([`Pipeline::save`]) and another thread serialises it ([`crate::snapshot`]).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct PipelineState {
    springs: Springs,
    mean_period_s: f64,
    intake: Intake,
    cond: Conditioner,
    thresholds: Thresholds,
    tuned_noise: Option<Noise>,
    est: Estimator,
    stages: StageMachine,
    law: Law,
    delay: Delay,
    monitor: Monitor,
    decay: LiveDecay,
    commands: Commands,
    /// The event counters (events are numbered on across a restart).
    journal: Journal,
    predicted: bool,
    identified: Identified,
    splitter: Splitter,
    thermal: ThermalGuard,
    base: BaseWatch,
    forced_band_hz: (f64, f64),
    sensors: [ChannelWatch; 2],
}

impl PipelineState {
    /// The last sample taken: its sequence number and source time, ns.
    pub fn last_seq(&self) -> u64 {
        self.intake.sample_seq()
    }

    pub fn last_t_ns(&self) -> u64 {
        self.intake.last_t_ns()
    }

    pub fn stage(&self) -> Stage {
        self.stages.stage()
    }

    /// The sample period in use, s.
    pub fn period_s(&self) -> f64 {
        self.intake.period_s()
    }

    pub fn thermal(&self) -> &ThermalGuard {
        &self.thermal
    }

    /// The checks a decoded state passes before it is adopted: what indexes a buffer is
    /// inside it, what scales a decision or the coils' model is a number in its range. A
    /// state this build wrote always passes; a crafted or damaged one that the checksum let
    /// through is refused by name instead of panicking or running on nonsense.
    pub fn validate(&self) -> Result<(), String> {
        let bad = |what: &str| Err(format!("{what} out of range"));
        let period = self.intake.period_s();
        if !(1e-6..=1.0).contains(&period) {
            return bad("the sample period");
        }
        if !(self.mean_period_s.is_finite() && self.mean_period_s > 0.0) {
            return bad("the vibration period");
        }
        self.delay.check().map_err(|e| format!("delay: {e}"))?;
        // The counts each sample, command, switch, event or decay adds one to: those of a
        // run, not ones at the brink of overflow (snapshot::MAX_COUNT).
        self.intake.check().map_err(|e| format!("intake: {e}"))?;
        self.journal.check().map_err(|e| format!("events: {e}"))?;
        let c = &self.commands;
        let i = &self.identified;
        if !crate::snapshot::counts(&[c.issued, c.switches, i.samples])
            || !crate::snapshot::small_counts(&[i.decays, i.refused])
        {
            return bad("a command or identification count");
        }
        self.monitor.check().map_err(|e| format!("monitor: {e}"))?;
        self.decay.check().map_err(|e| format!("live decay: {e}"))?;
        self.stages.check().map_err(|e| format!("stages: {e}"))?;
        self.base.check().map_err(|e| format!("base watch: {e}"))?;
        for (name, s) in CHANNELS.iter().zip(&self.sensors) {
            s.check().map_err(|e| format!("{name} channel: {e}"))?;
        }
        self.splitter
            .check()
            .map_err(|e| format!("identification: {e}"))?;
        self.cond
            .check()
            .map_err(|e| format!("conditioning: {e}"))?;
        if !self.thresholds.is_finite() {
            return bad("a threshold");
        }
        let t = self.thermal.temperature_c();
        if !(-100.0..=1000.0).contains(&t) {
            return bad("the coil temperature");
        }
        if !self.est.is_finite() {
            return bad("an estimate");
        }
        Ok(())
    }
}

/// Copies the state fields between a [`Pipeline`] and a [`PipelineState`], in either
/// direction, by one list (a field added to one and not the other does not compile).
macro_rules! state_fields {
    ($dst:expr, $src:expr) => {{
        let (d, s) = ($dst, $src);
        d.springs = s.springs;
        d.mean_period_s = s.mean_period_s;
        d.intake.clone_from(&s.intake);
        d.cond.clone_from(&s.cond);
        d.thresholds = s.thresholds;
        d.tuned_noise = s.tuned_noise;
        d.est.clone_from(&s.est);
        d.stages.clone_from(&s.stages);
        d.law = s.law;
        d.delay.clone_from(&s.delay);
        d.monitor.clone_from(&s.monitor);
        d.decay = s.decay;
        d.commands = s.commands;
        d.journal.clone_from(&s.journal);
        d.predicted = s.predicted;
        d.identified = s.identified;
        d.splitter.clone_from(&s.splitter);
        d.thermal = s.thermal;
        d.base.clone_from(&s.base);
        d.forced_band_hz = s.forced_band_hz;
        d.sensors.clone_from(&s.sensors);
    }};
}

/// The channels' names, in the order of [`Pipeline`]'s `sensors`.
const CHANNELS: [&str; 2] = ["base", "mass"];
/// The source's saturation flags, in the same order.
const SATURATED: [u32; 2] = [sample_flags::BASE_SATURATED, sample_flags::MASS_SATURATED];

/// The base watch for the rig's band: up to three times `f_on` (and at least 50 Hz), quiet
/// once a period of the soft rig has passed without forcing.
fn base_watch(rig: &RigParams, dt: f64, noise: Noise) -> BaseWatch {
    BaseWatch::new(
        dt,
        (3.0 * rig.f_on_hz()).max(50.0),
        noise.base_mps2,
        rig.period_off(),
    )
}

/// The steady forcing frequencies where the residual law acts (docs/forcing.md): from the
/// crossover, where switching stops making the rig worse, times `1 + margin`, up to where
/// the model says its benefit has fallen to `3 margin` (`upper_hz`), and no higher than
/// where a quarter period (the law switches four times a period) is one and a half minimum
/// dwells: above, the dwell makes every switch late, which is the delay of App. D.
fn forced_band_hz(crossover_hz: f64, upper_hz: f64, margin: f64, min_dwell_s: f64) -> (f64, f64) {
    let lo = crossover_hz * (1.0 + margin);
    let dwell = if min_dwell_s > 0.0 {
        1.0 / (6.0 * min_dwell_s)
    } else {
        f64::INFINITY
    };
    (lo, upper_hz.min(dwell).max(lo))
}

/// Residual decays longer than this are identified in parts, s.
const MAX_DECAY_S: f64 = 5.0;

impl Pipeline {
    /// A controller for a validated configuration. The stability limit of the delay for the
    /// configured σ is computed here (App. D), once.
    pub fn new(cfg: Config) -> Self {
        let dt = 1.0 / cfg.timing.rate_hz;
        let rig = cfg.rig.params();
        let mut p = Self {
            mean_period_s: rig.mean_period(),
            springs: Springs::new(&rig),
            intake: Intake::new((dt * 1e9).round() as u64),
            cond: Conditioner::new(&cfg.conditioning),
            thresholds: Thresholds::configured(&cfg),
            tuned_noise: None,
            est: Estimator::new(&cfg, dt),
            stages: StageMachine::new(&cfg),
            law: Law::new(&cfg, 0.0),
            delay: Delay::new(&cfg.delay, cfg.safety.idle_coil == CoilState::On),
            monitor: Monitor::for_config(&cfg.monitor),
            decay: LiveDecay::default(),
            commands: Commands {
                issued: 0,
                last: Command::NONE,
                switches: 0,
            },
            journal: Journal::default(),
            predicted: false,
            delay_limit_s: delay_limit_s(&cfg),
            zeta_eq_theory: rig_model::theory::zeta_eq(rig.sigma()),
            identified: Identified::default(),
            splitter: Splitter::new(cfg.timing.rate_hz, MAX_DECAY_S),
            thermal: ThermalGuard::new(&cfg.coil, thermal_max_dt_s(&cfg)),
            base: base_watch(&rig, dt, Noise::configured(&cfg)),
            crossover_hz: rig_model::studies::switching_crossover_hz(&rig),
            upper_hz: rig_model::studies::switching_upper_hz(
                &rig,
                1.0 - 3.0 * cfg.residual.forcing_margin,
            ),
            forced_band_hz: (0.0, 0.0),
            sensors: [
                ChannelWatch::new(&cfg.calibration_base, 1, health::MIN_BLOCK),
                ChannelWatch::new(&cfg.calibration_mass, 1, health::MIN_BLOCK),
            ],
            rig,
            cfg: Box::new(cfg),
        };
        p.rebuild(dt);
        p
    }

    /// The state now, for a snapshot ([`crate::snapshot`]).
    pub fn state(&self) -> PipelineState {
        PipelineState {
            springs: self.springs,
            mean_period_s: self.mean_period_s,
            intake: self.intake.clone(),
            cond: self.cond.clone(),
            thresholds: self.thresholds,
            tuned_noise: self.tuned_noise,
            est: self.est.clone(),
            stages: self.stages.clone(),
            law: self.law,
            delay: self.delay.clone(),
            monitor: self.monitor.clone(),
            decay: self.decay,
            commands: self.commands,
            journal: self.journal.clone(),
            predicted: self.predicted,
            identified: self.identified,
            splitter: self.splitter.clone(),
            thermal: self.thermal,
            base: self.base.clone(),
            forced_band_hz: self.forced_band_hz,
            sensors: self.sensors.clone(),
        }
    }

    /// Copies the state into `slot`: on the control thread, no allocation (the state is
    /// plain data), 10 times a second and at stage changes.
    #[inline]
    pub fn save(&self, slot: &mut PipelineState) {
        state_fields!(slot, self);
    }

    /// Carries on from `st`, a state this configuration produced ([`crate::snapshot`] checks
    /// that, and the state's own consistency, before this is called): the next sample is
    /// taken as the one after the state's last, a gap bridged like any other. Off the
    /// per-sample path (a restart's first sample, a replay's seed).
    pub fn restore(&mut self, st: &PipelineState) {
        state_fields!(self, st);
    }

    /// [`Self::restore`] a state made under a configuration that differs from this one in
    /// run-time parameters only ([`crate::config::RUNTIME_KEYS`]): what follows from them
    /// is made anew, as when an operator sets them between shocks ([`Self::apply_config`]).
    pub fn restore_reconfigured(&mut self, st: &PipelineState) {
        self.restore(st);
        self.rebuild(self.intake.period_s());
    }

    /// An event about the controller's own state (a snapshot adopted or refused, the coils
    /// assumed hot), stamped with the last sample taken.
    pub fn state_event(&mut self, out: &mut Outcome, value: f64, text: core::fmt::Arguments) {
        out.begin();
        let t = self.intake.last_t_ns();
        self.event(out, EventKind::State, t)
            .values(value, 0.0)
            .record(text);
    }

    /// The coils' temperature when no state could be adopted: carried over from a snapshot
    /// that said how hot they were (cooled over the gap), or assumed at the warning
    /// temperature when nothing could be trusted. `warned` keeps a warning already raised
    /// from being raised again; a latched thermal fault is not carried (the next sample
    /// above the maximum latches it anew, with its event).
    pub fn set_coil_temperature(&mut self, temperature_c: f64, warned: bool) {
        self.thermal.set_temperature(temperature_c, warned);
    }

    /// The coils' thermal model as it stands.
    pub fn coil_model(&self) -> crate::thermal::ThermalModel {
        self.thermal.model
    }

    /// The coils until sample time `t_ns`, which no sample showed (a restart's gap):
    /// [`crate::thermal::ThermalModel::coast`].
    pub fn coast_coils_to(&mut self, t_ns: u64) {
        let level = self.safe_level();
        self.thermal.coast_to(t_ns, level);
    }

    /// The level of the safe coil state (what the source's watchdog holds while no rigd
    /// commands), 0 or 1.
    pub fn safe_level(&self) -> f64 {
        if self.stages.safe_coil() == CoilState::On {
            1.0
        } else {
            0.0
        }
    }

    /// Rebuilds what depends on the sample period `dt` (s) and the run-time parameters.
    fn rebuild(&mut self, dt: f64) {
        let c = &self.cfg;
        self.rig = c.rig.params();
        self.mean_period_s = self.rig.mean_period();
        self.springs = Springs::new(&self.rig);
        self.delay.configure(&c.delay, &self.rig, dt);
        self.thresholds = match self.tuned_noise {
            Some(n) if c.estimator.adapt_noise => {
                // The softer state's ω: the larger amplitude noise of the two.
                let w = self.rig.omega_off();
                Thresholds::for_noise(c, self.est.amplitude_noise(w), n.base_mps2)
            }
            _ => Thresholds::configured(c),
        };
        // The base watch is made anew only when what it is tuned to changed (the sample
        // period, the noise): a run-time parameter must not make it forget a forcing.
        let noise = self.noise();
        let watch = base_watch(&self.rig, dt, noise);
        if !self.base.same_setup(&watch) {
            self.base = watch;
        }
        self.forced_band_hz = forced_band_hz(
            self.crossover_hz,
            self.upper_hz,
            c.residual.forcing_margin,
            c.residual.min_dwell_s,
        );
        let noise_band = c.residual.noise_hysteresis_factor * self.thresholds.amp_noise_m;
        self.law = Law::new(c, noise_band);
        self.monitor.configure(&c.monitor);
        self.stages.configure(&c.safety);
        self.thermal.configure(&c.coil, thermal_max_dt_s(c));
        let t_on = self.rig.period_on();
        let block = health::block_samples(t_on, dt);
        for (w, cal) in self
            .sensors
            .iter_mut()
            .zip([&c.calibration_base, &c.calibration_mass])
        {
            let fs = cal.full_scale_mps2();
            let bound_s = health::clip_bound_s(t_on, c.monitor.max_displacement_m, fs);
            w.configure(cal, (bound_s / dt) as u32, block);
        }
    }

    /// The sensor noise in force: measured at rest, or the configured one until then.
    fn noise(&self) -> Noise {
        self.tuned_noise.unwrap_or(Noise::configured(&self.cfg))
    }

    /// Processes one sample into `out`.
    pub fn process(&mut self, s: &SampleIn, out: &mut Outcome) {
        out.begin();
        match self.intake.classify(s) {
            Arrival::Duplicate => return self.answer_again(s, out),
            Arrival::NewSession { last } => self.new_session(s, last, out),
            Arrival::Next => {}
        }
        let gap = self.account_for_gap(s, out);
        let resumed = self.intake.take(s);
        if resumed {
            self.resume(s, out);
        }
        if gap || resumed {
            // Samples missing in between: no difference across them is the channel's noise.
            self.sensors.iter_mut().for_each(ChannelWatch::gap);
        }
        self.measure_delay(s, out);
        let acting = self.delay.acting(s.flags);
        let valid = Conditioner::is_valid(s, &self.cfg.conditioning);
        let clipped = if valid {
            self.clips(s, out)
        } else {
            self.sensors.iter_mut().for_each(ChannelWatch::gap);
            [false; 2]
        };
        let est = if valid {
            self.estimate(s, acting, clipped, out)
        } else {
            self.reject(s, acting, out)
        };
        if valid {
            self.judge_sensors(s, clipped, out);
        }
        let motion = self.springs.motion(&est, acting);
        let reason = if !valid {
            CommandReason::InvalidSample
        } else if self.blinded() {
            self.stages.make_safe();
            CommandReason::SensorFault
        } else {
            self.decide(s, &est, motion, acting, out)
        };
        self.guard_coils(s, out);
        self.command(s, &est, reason, out);
        let clip = clipped[0] || clipped[1];
        self.report(s, &est, motion, self.flags(gap, !valid, clip), out);
        // A decay is free only while the base is quiet: a forced response fitted as a
        // free decay gives a rig that is not there. Nor is a decay a clip or a blind
        // channel measured.
        let free = valid
            && !gap
            && !clip
            && !self.blind()
            && self.stages.stage() == Stage::Residual
            && self.base.quiet(s.t_ns);
        let dt = self.intake.period_s();
        out.ident = self.splitter.feed(free, Some(acting), est.mass_accel, dt);
    }

    /// The configured rig's `(ω_on, ζ_on, ω_off, ζ_off)`: a start for the identification.
    pub fn model(&self) -> [f64; 4] {
        crate::identify::model_of(&self.rig)
    }

    /// A residual decay was fitted (None: it could not be): the identification in the status,
    /// an `identified` event, and a `model-mismatch` event when the rig left the configured
    /// model by more than `monitor.model_margin` (with the `[rig]` settings it suggests).
    /// Between samples, like an operator command.
    pub fn identified(&mut self, fit: Option<&DecayFit>, out: &mut Outcome) {
        out.begin();
        let Some(f) = fit else {
            self.identified.flags |= ident_flags::LAST_FIT_FAILED;
            return;
        };
        let noise = self.noise();
        let bound = crate::identify::RESIDUAL_SIGMAS
            * noise.mass_mps2.max(self.cfg.estimator.accel_noise_mps2);
        if crate::identify::physical(f, bound).is_err() {
            self.identified.refused += 1;
            self.identified.flags |= ident_flags::LAST_FIT_FAILED;
            return;
        }
        let tau = core::f64::consts::TAU;
        let (sigma, sigma_sd) = f.sigma();
        let was_mismatched = self.identified.flags & ident_flags::MODEL_MISMATCH != 0;
        let mut id = Identified {
            f_on_hz: f.on.omega / tau,
            f_off_hz: f.off.omega / tau,
            sigma,
            zeta_on: f.on.zeta,
            zeta_off: f.off.zeta,
            zeta_eq: rig_model::theory::zeta_eq(sigma),
            f_on_sd_hz: f.sd[0] / tau,
            f_off_sd_hz: f.sd[2] / tau,
            sigma_sd,
            switch_offset_s: f.switch_offset_s,
            samples: self.identified.samples + f.samples as u64,
            decays: self.identified.decays + 1,
            refused: self.identified.refused,
            flags: 0,
        };
        let t = self.intake.last_t_ns();
        self.event(out, EventKind::Identified, t)
            .values(id.f_on_hz, id.f_off_hz)
            .record(format_args!(
                "identified: f_on {:.2}±{:.2} Hz, f_off {:.2}±{:.2} Hz, σ {:.3}, ζ {:.3}/{:.3}",
                id.f_on_hz,
                id.f_on_sd_hz,
                id.f_off_hz,
                id.f_off_sd_hz,
                sigma,
                f.on.zeta,
                f.off.zeta
            ));
        let d_on = f.on.omega / self.rig.omega_on() - 1.0;
        let d_off = f.off.omega / self.rig.omega_off() - 1.0;
        if d_on.abs().max(d_off.abs()) > self.cfg.monitor.model_margin {
            id.flags |= ident_flags::MODEL_MISMATCH;
            if !was_mismatched {
                let m = self.cfg.rig.mass_kg;
                self.event(out, EventKind::ModelMismatch, t)
                    .values(d_on, d_off)
                    .record(format_args!(
                        "f_on {:+.1} %, f_off {:+.1} % off the model: [rig] k_on_npm = {:.1}, \
                         k_off_npm = {:.1}, zeta_on = {:.3}, zeta_off = {:.3}",
                        100.0 * d_on,
                        100.0 * d_off,
                        m * f.on.omega * f.on.omega,
                        m * f.off.omega * f.off.omega,
                        f.on.zeta,
                        f.off.zeta
                    ));
            }
        }
        self.identified = id;
    }

    /// An event of `kind` at `t_ns` stamped with the stage and coil now, for the last sample
    /// taken: `self.event(out, kind, t_ns).code(c).values(a, b).record(format_args!(…))`.
    fn event<'r>(
        &'r mut self,
        out: &'r mut Outcome,
        kind: EventKind,
        t_ns: u64,
    ) -> EventBuilder<'r> {
        let at = self.stages.at();
        Recorder::new(&mut self.journal, out, self.intake.sample_seq()).into_event(at, kind, t_ns)
    }

    /// A resend or a late duplicate gets the command it got, again; nothing else happens.
    fn answer_again(&mut self, s: &SampleIn, out: &mut Outcome) {
        out.command = Command {
            answers_seq: s.seq,
            sample_t_ns: s.t_ns,
            ..self.commands.last
        };
        out.duplicate = true;
    }

    /// The source started again: conditioning (auto-zero, noise) and estimation restart,
    /// a shock or residual stage in progress is abandoned, counters go on.
    fn new_session(&mut self, s: &SampleIn, last: u64, out: &mut Outcome) {
        let (from_t, to_t) = (self.intake.last_t_ns() as f64 * 1e-9, s.t_ns as f64 * 1e-9);
        self.event(out, EventKind::Alarm, s.t_ns)
            .values(s.seq as f64, last as f64)
            .record(format_args!(
                "source restarted: seq {} at {to_t:.3} s after seq {last} at {from_t:.3} s; new session",
                s.seq
            ));
        self.intake.new_session();
        self.delay.forget_pending();
        self.cond.restart(&self.cfg.conditioning);
        self.base.reset();
        self.sensors.iter_mut().for_each(ChannelWatch::reset);
        self.restart_estimation(s.t_ns, "source restarted; estimates restarted", out);
    }

    /// Estimation starts again from rest: estimator, live decay and monitor reset, a stage
    /// in progress abandoned, the coils held as the stage wants (a fault keeps its state).
    fn restart_estimation(&mut self, t_ns: u64, why: &str, out: &mut Outcome) {
        // The base watch carries on: what the base does does not depend on the estimates,
        // and a forcing that held the law off before a gap still does after it (it notices
        // by itself when the base goes quiet).
        self.est.reset();
        self.decay.reset();
        self.monitor.reset();
        self.abandon(out, t_ns, why);
        self.stages.hold();
    }

    /// A shock or residual stage in progress is abandoned, with its event.
    fn abandon(&mut self, out: &mut Outcome, t_ns: u64, why: &str) {
        let mut rec = Recorder::new(&mut self.journal, out, self.intake.sample_seq());
        self.stages.abandon(&mut rec, t_ns, why);
    }

    /// A fault latches, with its event (the safe coil state).
    fn latch_fault(&mut self, out: &mut Outcome, t_ns: u64, trip: Trip) {
        let mut rec = Recorder::new(&mut self.journal, out, self.intake.sample_seq());
        self.stages.latch_fault(&mut rec, t_ns, trip);
    }

    /// Samples missing before `s` (lost, or skipped by the caller): the estimates carried on
    /// over a short gap, restarted after a long one (a stage in progress abandoned), an alarm
    /// for the lost ones at most every 100 ms. Without a gap, the first interval of a session
    /// checks the sample rate. Returns whether samples were missing.
    fn account_for_gap(&mut self, s: &SampleIn, out: &mut Outcome) -> bool {
        let Some(gap) = self.intake.count_gap(s.seq) else {
            return false;
        };
        if gap == 0 {
            if let Some(period_ns) = self.intake.check_period(s.t_ns) {
                self.use_source_rate(period_ns, out);
            }
            return false;
        }
        let t = s.t_ns;
        let carried_on = self.est.bridge(gap, self.delay.commanded_acting());
        let lost = self.intake.gap_lost();
        if lost > 0 && self.intake.gap_alarm_due(t) {
            let total = self.intake.lost();
            self.event(out, EventKind::Alarm, t)
                .code(FaultCode::SequenceGap)
                .values(lost as f64, total as f64)
                .record(format_args!(
                    "{lost} samples lost before seq {} ({total} in all)",
                    s.seq
                ));
        }
        if !carried_on {
            self.abandon(out, t, "estimates lost in a long sample gap");
        }
        true
    }

    /// The source samples at another rate than configured: the discretisation is rebuilt
    /// for the real period (control timing is sample time, so this is what counts).
    fn use_source_rate(&mut self, period_ns: u64, out: &mut Outcome) {
        let dt = period_ns as f64 * 1e-9;
        let noise = self.noise();
        self.est = Estimator::with_noise(&self.cfg, dt, noise);
        self.rebuild(dt);
        let (t, configured) = (self.intake.last_t_ns(), self.cfg.timing.rate_hz);
        self.event(out, EventKind::Alarm, t)
            .values(1.0 / dt, configured)
            .record(format_args!(
                "source samples at {:.1} Hz, configured {configured:.1} Hz: using the source's rate",
                1.0 / dt
            ));
    }

    /// Samples came back after a stop: estimation restarts.
    fn resume(&mut self, s: &SampleIn, out: &mut Outcome) {
        self.event(out, EventKind::SamplesResumed, s.t_ns)
            .record(format_args!("samples resumed at seq {}", s.seq));
        self.restart_estimation(s.t_ns, "samples resumed; estimates restarted", out);
    }

    /// The actuation delay from the coil read-back; its adoption is reported.
    fn measure_delay(&mut self, s: &SampleIn, out: &mut Outcome) {
        let dt = self.intake.period_s();
        let Some(d) = self.delay.observe(s.t_ns, s.flags, dt) else {
            return;
        };
        let limit = self.delay_limit_s;
        self.event(out, EventKind::Config, s.t_ns)
            .values(d, limit)
            .record(format_args!(
                "actuation delay measured from the coil read-back: {:.2} ms ({:.0} % of the {:.2} ms stability limit); in use",
                d * 1e3,
                100.0 * d / limit,
                limit * 1e3
            ));
    }

    /// A valid sample: the auto-zero while it runs (a clipped sample is no rest), the
    /// offsets removed, the estimate (on the model alone for a clipped mass channel; for a
    /// clipped base channel, [`ChannelWatch::clipped_value`] and
    /// [`Estimator::update_partial`]).
    fn estimate(
        &mut self,
        s: &SampleIn,
        acting: bool,
        clipped: [bool; 2],
        out: &mut Outcome,
    ) -> Estimate {
        self.cond.accept();
        if !(clipped[0] || clipped[1])
            && let Some(z) = self.cond.zero(s, &self.cfg, self.intake.period_ns())
        {
            self.zeroed(z, s.t_ns, out);
        }
        let (base, mass) = self.cond.remove_offsets(s);
        let input = clipped[0].then(|| {
            let raw = self.sensors[0].clipped_value(s.base_accel_mps2);
            base + raw - s.base_accel_mps2
        });
        if self.cond.zeroed() {
            self.base.update(s.t_ns, input.unwrap_or(base));
        }
        self.est
            .update_partial(base, input, (!clipped[1]).then_some(mass), acting)
    }

    /// Which channels of a valid sample are clipped (on a rail, or flagged by the source).
    /// A clip that ends is reported with its length; one past its bound
    /// ([`health::clip_bound_s`]) latches the invalid-samples fault.
    fn clips(&mut self, s: &SampleIn, out: &mut Outcome) -> [bool; 2] {
        let values = [s.base_accel_mps2, s.mass_accel_mps2];
        let dt_ms = self.intake.period_s() * 1e3;
        let mut clipped = [false; 2];
        for i in 0..2 {
            let w = &mut self.sensors[i];
            clipped[i] = s.flags & SATURATED[i] != 0 || w.on_rail(values[i]);
            let (bound, ch) = (w.clip_bound(), CHANNELS[i]);
            let bound_ms = bound as f64 * dt_ms;
            match w.clip(clipped[i], values[i]) {
                Clip::None | Clip::Riding => {}
                Clip::Ended { longest, total } if longest <= bound => self.sensor_alarm(
                    out,
                    s.t_ns,
                    i,
                    SensorHealth::Clipped,
                    format_args!(
                        "{ch} channel clipped for {:.1} ms (longest {:.1} ms), ridden through on the model (bound {bound_ms:.1} ms)",
                        total as f64 * dt_ms,
                        longest as f64 * dt_ms
                    ),
                ),
                Clip::Ended { longest, .. } => self.sensor_alarm(
                    out,
                    s.t_ns,
                    i,
                    SensorHealth::Ok,
                    format_args!(
                        "{ch} channel off its rail after {:.1} ms",
                        longest as f64 * dt_ms
                    ),
                ),
                Clip::PastBound { samples } => {
                    self.sensor_alarm(
                        out,
                        s.t_ns,
                        i,
                        SensorHealth::Dead,
                        format_args!(
                            "{ch} channel at its rail for {:.1} ms, past the {bound_ms:.1} ms ride-through bound",
                            samples as f64 * dt_ms
                        ),
                    );
                    if self.stages.stage() != Stage::Fault {
                        let trip = Trip {
                            code: FaultCode::InvalidSamples,
                            value: samples as f64,
                            limit: bound as f64,
                        };
                        self.latch_fault(out, s.t_ns, trip);
                    }
                }
            }
        }
        clipped
    }

    /// The channels' noise against the floor: a frozen or dead channel blinds the law (a
    /// stage in progress is abandoned, the coils held safe while it lasts), its return
    /// restarts the estimation; a noisy one is an alarm.
    fn judge_sensors(&mut self, s: &SampleIn, clipped: [bool; 2], out: &mut Outcome) {
        let values = [s.base_accel_mps2, s.mass_accel_mps2];
        let was_blind = self.blind();
        for i in 0..2 {
            if clipped[i] {
                continue;
            }
            if let Some(c) = self.sensors[i].feed(values[i]) {
                self.sensor_changed(i, c, s.t_ns, out);
            }
        }
        match (was_blind, self.blind()) {
            (false, true) => self.abandon(out, s.t_ns, "a sensor channel is frozen or dead"),
            (true, false) => {
                let why = "the sensor channels are back; estimates restarted";
                self.restart_estimation(s.t_ns, why, out);
            }
            _ => {}
        }
    }

    /// A sensor alarm on channel `i` (its health `to` in the event's values).
    fn sensor_alarm(
        &mut self,
        out: &mut Outcome,
        t_ns: u64,
        i: usize,
        to: SensorHealth,
        text: core::fmt::Arguments<'_>,
    ) {
        self.event(out, EventKind::Alarm, t_ns)
            .code(FaultCode::Sensor)
            .values(i as f64, to as u32 as f64)
            .record(text);
    }

    /// A channel's health changed: its event.
    fn sensor_changed(&mut self, i: usize, c: health::Change, t_ns: u64, out: &mut Outcome) {
        let ch = CHANNELS[i];
        let floor = self.sensors[i].floor();
        let safe = self.stages.safe_coil();
        let ms = self.sensors[i].block_s(self.intake.period_s()) * 1e3;
        let (pct, sigmas, noise) = (100.0 * c.value, health::NOISY_SIGMAS, c.value * floor);
        match (c.from, c.to) {
            (_, SensorHealth::Frozen) => self.sensor_alarm(
                out,
                t_ns,
                i,
                c.to,
                format_args!(
                    "{ch} channel frozen: noise {noise:.4} m/s² over {ms:.1} ms against the {floor:.4} measured at rest; coils {safe} while it lasts"
                ),
            ),
            (_, SensorHealth::Dead) => self.sensor_alarm(
                out,
                t_ns,
                i,
                c.to,
                format_args!(
                    "{ch} channel dead: an exact constant for {ms:.1} ms (noise {floor:.4} m/s² at rest); coils {safe} while it lasts"
                ),
            ),
            (_, SensorHealth::Noisy) => self.sensor_alarm(
                out,
                t_ns,
                i,
                c.to,
                format_args!(
                    "{ch} channel noisy: {pct:.0} % of its sample-to-sample differences past {sigmas} σ of the {floor:.4} m/s² floor (a loose cable, or vibration far above the rig's band); control goes on"
                ),
            ),
            (SensorHealth::Noisy, _) => self.sensor_alarm(
                out,
                t_ns,
                i,
                c.to,
                format_args!("{ch} channel calm again: {pct:.1} % past {sigmas} σ of the floor"),
            ),
            _ => self.sensor_alarm(
                out,
                t_ns,
                i,
                c.to,
                format_args!(
                    "{ch} channel back: noise {noise:.4} m/s² against the {floor:.4} at rest"
                ),
            ),
        }
    }

    /// A channel is frozen or dead.
    fn blind(&self) -> bool {
        self.sensors.iter().any(ChannelWatch::blind)
    }

    /// The law is blind where the stage decides from the samples (armed, a shock, the
    /// residual stage, settled): the coils are held safe. Idle, passive and a fault do not
    /// use the samples.
    fn blinded(&self) -> bool {
        self.blind()
            && matches!(
                self.stages.stage(),
                Stage::Armed | Stage::Shock | Stage::Residual | Stage::Settled
            )
    }

    /// The auto-zero concluded: a measurement retunes the estimator and the thresholds.
    fn zeroed(&mut self, z: Zeroed, t_ns: u64, out: &mut Outcome) {
        let Zeroed::Measured { noise, .. } = z else {
            let (a, b) = z.values();
            return self
                .event(out, EventKind::Alarm, t_ns)
                .values(a, b)
                .record(format_args!("{z}"));
        };
        self.retune(noise);
        self.sensors[0].set_floor(noise.base_mps2);
        self.sensors[1].set_floor(noise.mass_mps2);
        let (start, stop) = self.amplitudes_in_force();
        let (a, b) = z.values();
        self.event(out, EventKind::Config, t_ns)
            .values(a, b)
            .record(format_args!(
                "{z}; noise {:.4}/{:.4} m/s² rms; start/stop {:.0}/{:.0} um",
                noise.base_mps2,
                noise.mass_mps2,
                start * 1e6,
                stop * 1e6
            ));
    }

    /// With `estimator.adapt_noise` the observer is retuned to the noise it really gets (one
    /// Riccati solution, once, while the rig is still at rest) and the thresholds follow;
    /// else the estimate restarts with the offsets removed.
    fn retune(&mut self, measured: Noise) {
        let e = &self.cfg.estimator;
        if !e.adapt_noise {
            self.est.reset();
            return;
        }
        let floor = 1e-3 * e.accel_noise_mps2;
        let tuned = Noise {
            base_mps2: measured.base_mps2.max(floor),
            mass_mps2: measured.mass_mps2.max(floor),
        };
        self.tuned_noise = Some(tuned);
        let dt = self.intake.period_s();
        self.est = Estimator::with_noise(&self.cfg, dt, tuned);
        self.rebuild(dt);
    }

    /// An invalid sample (NaN, saturated, implausible) never reaches the law: the estimate
    /// is carried on by the model, and a run of them latches a fault.
    fn reject(&mut self, s: &SampleIn, acting: bool, out: &mut Outcome) -> Estimate {
        let trip = self.cond.reject(&self.cfg.conditioning);
        let est = self.est.hold(acting);
        if let Some(trip) = trip
            && self.stages.stage() != Stage::Fault
        {
            self.latch_fault(out, s.t_ns, trip);
        }
        est
    }

    /// The stage machine decides the coil state for a valid sample.
    fn decide(
        &mut self,
        s: &SampleIn,
        est: &Estimate,
        motion: Motion,
        acting: bool,
        out: &mut Outcome,
    ) -> CommandReason {
        let x = Sample {
            t_ns: s.t_ns,
            est,
            motion,
            acting,
            zeroed: self.cond.zeroed(),
            base: &self.base,
            dt_s: self.intake.period_s(),
            measured: self.est.measured(),
        };
        let period_ns = self.period_ns(s.t_ns);
        let mut parts = Parts {
            cfg: &self.cfg,
            rig: &self.rig,
            thresholds: &self.thresholds,
            law: &mut self.law,
            delay: &self.delay,
            monitor: &mut self.monitor,
            decay: &self.decay,
            mean_period_s: self.mean_period_s,
            forced_band_hz: self.forced_band_hz,
            period_ns,
        };
        let mut rec = Recorder::new(&mut self.journal, out, self.intake.sample_seq());
        let step = self.stages.step(&mut rec, &x, &mut parts);
        if step.pulse_ended {
            self.base.restart_at(s.t_ns);
        }
        if step.onset {
            // The rig was at rest until the onset: integration error accumulated before
            // cannot bias the pulse's displacement, and the live decay starts over.
            self.est.reset_integrators();
            self.decay.reset();
        }
        self.predicted = step.predicted;
        step.reason
    }

    /// The coil thermal guard ([`crate::thermal`]): the windings heated by the level held
    /// since the last sample. Past the warning an alarm, which changes no decision; past the
    /// maximum the thermal fault, coils off whatever the stage (a shock mid-pulse included).
    fn guard_coils(&mut self, s: &SampleIn, out: &mut Outcome) {
        let crossing = self.thermal.advance(s.t_ns, self.commands.last.level());
        let (t, warn, max) = (
            self.thermal.temperature_c(),
            self.thermal.warn_c,
            self.thermal.max_c,
        );
        match crossing {
            Crossing::None => {}
            Crossing::Warning => self
                .event(out, EventKind::Alarm, s.t_ns)
                .code(FaultCode::Thermal)
                .values(t, warn)
                .record(format_args!(
                    "coils at {t:.1} °C, above the warning {warn:.1} °C (maximum {max:.1} °C)"
                )),
            Crossing::Maximum => {
                let trip = Trip {
                    code: FaultCode::Thermal,
                    value: t,
                    limit: max,
                };
                self.latch_fault(out, s.t_ns, trip);
            }
        }
    }

    /// The coil command for the sample. A change of the coil state is a switch: an event,
    /// its delay measured from the read-back, and in the residual stage counted by the
    /// monitor (chatter latches a fault, and the command is the safe state).
    fn command(&mut self, s: &SampleIn, est: &Estimate, reason: CommandReason, out: &mut Outcome) {
        let t = s.t_ns;
        let coil = self.stages.coil();
        if self.intake.samples() > 1 && coil != self.commands.last.state {
            self.commands.switches += 1;
            self.delay.switched(t, coil == CoilState::On);
            self.event(out, EventKind::Switch, t)
                .values(est.z, est.zd)
                .record(format_args!("coils {coil} ({reason})"));
            if self.stages.stage() == Stage::Residual
                && let Some(trip) = self.monitor.switched(t, self.period_ns(t))
            {
                self.latch_fault(out, t, trip);
            }
        }
        let (stage, coil) = (self.stages.stage(), self.stages.coil());
        let reason = if stage == Stage::Fault {
            CommandReason::Fault
        } else {
            reason
        };
        self.delay.commanded(coil == CoilState::On);
        out.command = self.commands.issue(s.seq, t, coil, reason, stage);
    }

    /// The period the switch rate is counted over, ns: the vibration's own (the live decay,
    /// or `T_m`), or a steady base forcing's when that is shorter (the law switches four
    /// times a period of whatever drives the motion).
    fn period_ns(&self, t_ns: u64) -> u64 {
        let own = self.decay.period_ns_or(self.mean_period_s);
        match self.base.frequency_hz(t_ns) {
            Some(f) => own.min((1e9 / f) as u64),
            None => own,
        }
    }

    fn flags(&self, gap: bool, rejected: bool, clipped: bool) -> u32 {
        let mut flags = 0;
        for (on, flag) in [
            (self.stages.armed(), telemetry_flags::ARMED),
            (gap, telemetry_flags::SEQUENCE_GAP),
            (rejected, telemetry_flags::SAMPLE_REJECTED),
            (self.predicted, telemetry_flags::PREDICTED),
            (clipped, telemetry_flags::CLIPPED),
            (self.blind(), telemetry_flags::SENSOR_BLIND),
        ] {
            if on {
                flags |= flag;
            }
        }
        flags
    }

    /// The live decay estimate from the peaks, and the sample's report.
    fn report(&mut self, s: &SampleIn, est: &Estimate, m: Motion, flags: u32, out: &mut Outcome) {
        self.decay.update(
            s.t_ns,
            est.z,
            est.zd,
            (0.3 * m.amp).max(self.thresholds.stop_amplitude_m),
            (0.5 * 2.0 * std::f64::consts::PI / m.omega * 1e9) as u64,
        );
        out.report = Report {
            seq: s.seq,
            t_ns: s.t_ns,
            estimate: *est,
            energy_j: m.energy,
            decay_ratio: self.decay.ratio,
            zeta_eq: self.decay.zeta_eq,
            period_s: self.decay.period_s,
            counters: self.counters(),
            stage: self.stages.stage(),
            coil: self.stages.coil(),
            mode: self.stages.mode(),
            fault: self.stages.fault(),
            flags,
            coil_temperature_c: self.thermal.temperature_c(),
        };
    }

    fn counters(&self) -> Counters {
        Counters {
            samples: self.intake.samples(),
            lost: self.intake.lost(),
            rejected: self.cond.rejected(),
            switches: self.commands.switches,
            events: self.journal.issued(),
        }
    }

    /// An operator command, applied between samples (at the last sample's time).
    pub fn operator(&mut self, op: Operator, out: &mut Outcome) -> Result<(), Refusal> {
        out.begin();
        let thermal_fault = self.stages.fault() == FaultCode::Thermal;
        if op == Operator::ResetFault && thermal_fault && !self.thermal.cooled() {
            return Err(Refusal::Hot {
                temperature_c: self.thermal.temperature_c(),
                warn_c: self.thermal.warn_c,
            });
        }
        let mut rec = Recorder::new(&mut self.journal, out, self.intake.sample_seq());
        self.stages
            .operator(&mut rec, op, self.intake.last_t_ns())?;
        // The stage may change while no sample comes, the coils may not: they stay in the
        // safe state commanded at the stop until estimation restarts (`hold` on resume).
        if self.intake.is_stopped() {
            self.stages.make_safe();
        }
        if op == Operator::ResetFault {
            if thermal_fault {
                self.thermal.reset();
            }
            self.est.reset();
            self.monitor.reset();
            self.decay.reset();
            self.cond.clear_invalid_run();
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
        out.begin();
        if self.stages.busy() {
            return Err((Refusal::Busy(self.stages.stage()), new));
        }
        let old = core::mem::replace(&mut self.cfg, new);
        self.rebuild(self.intake.period_s());
        self.event(out, EventKind::Config, self.intake.last_t_ns())
            .record(format_args!("parameters changed"));
        Ok(old)
    }

    /// Samples stopped (the caller's wall-clock watchdog): command the safe state once.
    /// Returns whether a command was produced.
    pub fn samples_stopped(&mut self, out: &mut Outcome) -> bool {
        let ms = self.cfg.safety.sample_timeout_ms;
        let (safe, last) = (self.stages.safe_coil(), self.intake.sample_seq());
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
        let safe = self.stages.safe_coil();
        self.go_stopped(
            out,
            gap_ms,
            format_args!(
                "{STALL_TEXT} {gap_ms:.0} ms: coils {safe}; samples older than {ms} ms skipped"
            ),
        )
    }

    /// The caller skipped `count` samples, seq `first..=last`, after the last one taken: they
    /// came older than the sample timeout (its loop, or the machine, stood still), and a
    /// command for them would reach the coils that late. They are recorded as an event, so
    /// that a replay skips the same ones, and the gap they leave before the next sample is
    /// bridged like any gap but counted apart from the samples lost.
    pub fn samples_skipped(&mut self, first: u64, last: u64, count: u64, out: &mut Outcome) {
        out.begin();
        self.intake.skip(count);
        let ms = self.cfg.safety.sample_timeout_ms;
        let total = self.intake.skipped();
        self.event(out, EventKind::SamplesSkipped, self.intake.last_t_ns())
            .values(first as f64, last as f64)
            .record(format_args!(
                "{count} samples skipped, seq {first}..={last}: older than the {ms} ms sample \
                 timeout when they came ({total} in all)"
            ));
    }

    fn go_stopped(&mut self, out: &mut Outcome, value: f64, text: core::fmt::Arguments) -> bool {
        out.begin();
        if !self.intake.stop() {
            return false;
        }
        self.stages.make_safe();
        let t = self.intake.last_t_ns();
        self.event(out, EventKind::SamplesStopped, t)
            .code(FaultCode::SampleTimeout)
            .values(value, 0.0)
            .record(text);
        out.command = self.safe_command(CommandReason::SampleTimeout);
        true
    }

    /// The safe-state command for shutdown (signal, panic) or a timeout.
    pub fn safe_command(&mut self, reason: CommandReason) -> Command {
        self.commands.issue(
            self.intake.sample_seq(),
            self.intake.last_t_ns(),
            self.stages.safe_coil(),
            reason,
            self.stages.stage(),
        )
    }

    pub fn is_stopped(&self) -> bool {
        self.intake.is_stopped()
    }

    /// A snapshot for `<rig>/status` and control responses ([`crate::publish::status`]
    /// adds the shell's timing).
    pub fn status(&self) -> Status {
        Status {
            last_seq: self.intake.sample_seq(),
            last_t_ns: self.intake.last_t_ns(),
            counters: self.counters(),
            damping: Damping {
                sigma: self.rig.sigma(),
                theory: self.zeta_eq_theory,
                live: self.decay.zeta_eq,
            },
            delay: Delays {
                in_use_s: self.delay.in_use_s(),
                limit_s: self.delay_limit_s,
                measured_s: self.delay.measured_s(),
            },
            stage: self.stages.stage(),
            mode: self.stages.mode(),
            coil: self.stages.coil(),
            armed: self.stages.armed(),
            fault: self.stages.fault(),
            samples_flowing: self.intake.flowing(),
            identified: self.identified,
            thermal: self.thermal.status(),
            sensors: [self.sensors[0].health(), self.sensors[1].health()],
        }
    }

    pub fn config(&self) -> &Config {
        &self.cfg
    }

    pub fn stage(&self) -> Stage {
        self.stages.stage()
    }

    pub fn coil(&self) -> CoilState {
        self.stages.coil()
    }

    /// Stability limit of the actuation delay for the configured σ (App. D), s.
    pub fn delay_limit_s(&self) -> f64 {
        self.delay_limit_s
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
        self.delay.measured_s()
    }

    /// Events dropped since the start because their call had already raised
    /// [`crate::outcome::MAX_EVENTS`] (they are in no outcome and not numbered).
    pub fn events_dropped(&self) -> u64 {
        self.journal.dropped()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::outcome::MAX_EVENTS;
    use crate::snapshot;

    /// Found by the fuzz target snapshot: an intact snapshot whose event count was at
    /// u64::MAX passed the checks, and the first event after adoption (the coils made safe
    /// when samples stopped) overflowed `issued += 1`. Counts past what a run reaches are
    /// refused now (snapshot::MAX_COUNT), one within them adopted.
    #[test]
    fn a_snapshot_with_an_event_count_at_the_brink_of_overflow_is_refused() {
        let cfg = Config::default();
        let mut pipe = Pipeline::new(cfg.clone());
        let mut st = pipe.state();
        // Journal's fields are its own: set them through its serde form (two u64s).
        let journal = |issued: u64| {
            postcard::from_bytes::<Journal>(&postcard::to_allocvec(&(issued, 0u64)).unwrap())
                .unwrap()
        };
        st.journal = journal(u64::MAX);
        let e = st.validate().unwrap_err();
        assert!(e.contains("event count"), "{e}");
        let header = snapshot::Header::of(&st, snapshot::Reason::Request, 0, "t");
        let mut bytes = Vec::new();
        snapshot::encode(&header, &cfg.to_toml(), &st, 1 << 20, &mut bytes).unwrap();
        assert!(matches!(
            snapshot::decode(&bytes),
            Err(snapshot::SnapshotError::Invalid(_))
        ));
        st.journal = journal(snapshot::MAX_COUNT);
        st.validate().unwrap();
        pipe.restore(&st);
        let mut out = Outcome::default();
        pipe.process(&SampleIn::default(), &mut out);
        assert!(pipe.samples_stopped(&mut out));
        assert!(pipe.status().counters.events > snapshot::MAX_COUNT);
    }

    #[test]
    fn events_past_the_list_of_one_sample_are_counted_as_dropped() {
        let mut pipe = Pipeline::new(Config::default());
        let mut out = Outcome::default();
        let sample = SampleIn {
            seq: 0,
            t_ns: 0,
            base_accel_mps2: 0.0,
            mass_accel_mps2: 0.0,
            flags: 0,
        };
        pipe.process(&sample, &mut out);
        assert_eq!(pipe.events_dropped(), 0);
        let issued = pipe.counters().events;
        // One more call raising MAX_EVENTS + 3 events: the list keeps MAX_EVENTS.
        out.begin();
        for i in 0..MAX_EVENTS + 3 {
            pipe.event(&mut out, EventKind::Alarm, 7)
                .values(i as f64, 0.0)
                .record(format_args!("event {i}"));
        }
        assert_eq!(out.events().len(), MAX_EVENTS);
        assert_eq!(
            out.events()[MAX_EVENTS - 1].text(),
            format!("event {}", MAX_EVENTS - 1)
        );
        assert_eq!(pipe.events_dropped(), 3);
        assert_eq!(pipe.counters().events, issued + MAX_EVENTS as u64);
        // The next call starts an empty list; the count goes on.
        pipe.process(
            &SampleIn {
                seq: 1,
                t_ns: 100_000,
                ..sample
            },
            &mut out,
        );
        assert!(out.events().len() < MAX_EVENTS);
        assert_eq!(pipe.events_dropped(), 3);
    }
}
