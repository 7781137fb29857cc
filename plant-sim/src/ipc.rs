//! The simulator on iceoryx2: publishes `<rig>/accel` and `<rig>/truth`, applies
//! `<rig>/coil`, in lock-step or paced in real time.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use rig_protocol::service::ACCEL_BUFFER;
use rig_protocol::{
    AccelSample, CoilCommand, CommandReason, PROTOCOL_VERSION, RigName, SimTruth, Topic,
};
use rig_runtime::lifecycle::{
    self, Flow, OpenError, RunError, Task, listener, node, notifier, publisher, subscriber,
};
use rig_runtime::{RigNode, create_source_publisher, mono_ns, open_topic, wait};

use crate::sim::{Pace, Produced, SimCore};

/// How the simulator waits for the controller's command in lock-step: busy spins on the
/// subscriber, event sleeps on the `<rig>/coil` wake-up.
pub use rig_runtime::WaitMode;

pub struct IpcOptions {
    pub rig: RigName,
    pub lockstep: bool,
    /// Real time: multiple of real time to pace at.
    pub speed: f64,
    /// Lock-step: also pace at `speed` × real time (deterministic and watchable).
    pub speed_paced_lockstep: bool,
    /// `None`: a controller drives the coils. `Some(level)`: passive, coils held.
    pub passive_level: Option<f64>,
    pub wait: WaitMode,
    /// Lock-step: resend a sample when its command has not come after this long.
    pub resend_after: Duration,
    /// Lock-step: give up on the controller after this long without a command.
    pub controller_timeout: Duration,
    /// Real time: watchdog time after which the coils go to the safe state.
    pub watchdog: Duration,
    /// Coil level of the watchdog's safe state.
    pub safe_level: f64,
    /// How long to wait for a controller to appear before starting.
    pub connect_timeout: Duration,
    pub quiet: bool,
    /// Real time: poll for the answer for half a period, then sleep on the coil wake-up
    /// until the next sample is due (a SCHED_FIFO loop must not spin all the time: RT
    /// throttling would stop it).
    pub event_pacing: bool,
    /// Real time: each sample published up to this long after it is due (uniform).
    pub jitter: Duration,
    pub jitter_seed: u64,
}

const RING: usize = 1 << 16;

/// Why a turn of the simulator failed.
#[derive(Debug, thiserror::Error)]
pub enum IpcError {
    #[error("send {what}: {reason}")]
    Send { what: &'static str, reason: String },
}

fn send_error(what: &'static str) -> impl FnOnce(iceoryx2::port::SendError) -> IpcError {
    move |e| IpcError::Send {
        what,
        reason: format!("{e:?}"),
    }
}

fn sample_of(p: &crate::sim::Produced) -> AccelSample {
    AccelSample {
        seq: p.seq,
        t_ns: (p.t_s * 1e9).round() as u64,
        publish_mono_ns: 0,
        base_accel_mps2: p.base_mps2,
        mass_accel_mps2: p.mass_mps2,
        version: PROTOCOL_VERSION,
        flags: p.flags,
    }
}

fn truth_of(p: &crate::sim::Produced) -> SimTruth {
    let o = &p.truth;
    SimTruth {
        seq: p.seq,
        t_ns: (p.t_s * 1e9).round() as u64,
        disp_m: o.v,
        vel_mps: o.vd,
        accel_mps2: o.vdd,
        base_disp_m: o.base.disp_m,
        base_vel_mps: o.base.vel_mps,
        base_accel_mps2: o.base.accel_mps2,
        k_eff_npm: o.k_eff,
        coil_current_a: o.current_a,
        secondary_disp_m: o.v2,
        secondary_vel_mps: o.vd2,
        energy_j: o.energy,
        version: PROTOCOL_VERSION,
        coil_applied: o.coil_on() as u32,
        attached: o.attached as u32,
        flags: p.flags,
    }
}

/// Runs the simulation over iceoryx2 until the scenario ends or `stop` is set.
pub fn run(
    core: &mut SimCore,
    opt: &IpcOptions,
    stop: Arc<AtomicBool>,
) -> Result<(), RunError<IpcError>> {
    lifecycle::run(&stop, || IpcTask::open(core, opt, &stop), |()| {})
}

/// The simulator on iceoryx2 as a [`Task`]: one turn produces one sample, publishes it and
/// waits for its command (lock-step) or for the next sample's time (real time).
struct IpcTask<'a> {
    core: &'a mut SimCore,
    opt: &'a IpcOptions,
    stop: &'a AtomicBool,
    accel_pub: Publisher<ipc::Service, AccelSample, ()>,
    accel_notifier: Notifier<ipc::Service>,
    truth_pub: Publisher<ipc::Service, SimTruth, ()>,
    coil_sub: Subscriber<ipc::Service, CoilCommand, ()>,
    coil_listener: Listener<ipc::Service>,
    _node: RigNode,
    /// A controller drives the coils (not passive).
    controlled: bool,
    dt: f64,
    /// Publish time of each sample (by seq modulo [`RING`]), for the loop latency.
    publish_mono: Vec<u64>,
    pace: Pace,
    last_command_wall: Instant,
    watchdog_tripped: bool,
    /// The jitter's generator.
    jitter_rng: rig_model::sensor::Rng,
}

impl<'a> IpcTask<'a> {
    /// Creates the ports; passive, holds the coils, controlled, waits for the controller.
    fn open(
        core: &'a mut SimCore,
        opt: &'a IpcOptions,
        stop: &'a AtomicBool,
    ) -> Result<Self, OpenError> {
        let node = node(&opt.rig, "plant-sim")?;
        let accel_pub = create_source_publisher(&node)?;
        let accel_notifier = notifier::<AccelSample>(&node)?;
        let truth_pub = publisher::<SimTruth>(&node)?;
        let coil_sub = subscriber::<CoilCommand>(&node, ACCEL_BUFFER, None)?;
        let coil_listener = listener::<CoilCommand>(&node)?;
        let controlled = opt.passive_level.is_none();
        match opt.passive_level {
            Some(level) => core.command(level, 0.0),
            None => wait_for_controller(&node, opt, stop)?,
        }
        let dt = core.dt();
        Ok(Self {
            core,
            opt,
            stop,
            accel_pub,
            accel_notifier,
            truth_pub,
            coil_sub,
            coil_listener,
            _node: node,
            controlled,
            dt,
            publish_mono: vec![0u64; RING],
            pace: Pace::new(dt / opt.speed),
            last_command_wall: Instant::now(),
            watchdog_tripped: false,
            jitter_rng: rig_model::sensor::Rng::new(opt.jitter_seed),
        })
    }

    /// Takes every pending command; returns the highest sample sequence answered.
    /// `t_arrival`: simulation time of arrival (real time); lock-step uses the answered
    /// sample's.
    fn drain(&mut self, current_seq: u64, t_arrival: Option<f64>) -> Option<u64> {
        let mut answered: Option<u64> = None;
        while let Ok(Some(cmd)) = self.coil_sub.receive() {
            let c = *cmd;
            let now = mono_ns();
            let pub_ns = self.publish_mono[(c.answers_seq as usize) % RING];
            let late = c.answers_seq + 1 < current_seq;
            let summary = &mut self.core.summary;
            if pub_ns > 0 && now >= pub_ns && c.answers_seq + RING as u64 > current_seq {
                // Late for the latency figures: back after the next sample was due (one
                // period of wall time), whatever the simulator did meanwhile; `late`
                // above also counts answers that met a burst catching up after the
                // simulator itself woke late.
                let period_ns = self.dt / self.opt.speed * 1e9;
                let due_late = (now - pub_ns) as f64 > period_ns;
                summary.latency(c.answers_seq as f64 * self.dt, now - pub_ns, due_late);
            }
            summary.commands_received += 1;
            if late {
                summary.late_commands += 1;
            }
            if c.reason == CommandReason::Shutdown as u32 {
                summary.shutdown_command_seen = true;
            }
            summary.last_command_reason = Some(c.reason);
            let t = t_arrival.unwrap_or(c.answers_seq as f64 * self.dt);
            self.core.command(c.level, t);
            answered = Some(answered.map_or(c.answers_seq, |a| a.max(c.answers_seq)));
        }
        answered
    }

    /// Real time (and lock-step with the controller lost): the watchdog puts the coils in
    /// the safe state when commands stop.
    fn watchdog(&mut self) {
        let lost = self.core.summary.controller_lost;
        if (!self.opt.lockstep || lost)
            && self.controlled
            && !self.watchdog_tripped
            && self.core.produced() > 0
            && self.last_command_wall.elapsed() > self.opt.watchdog
        {
            self.watchdog_tripped = true;
            self.core.summary.watchdog_trips += 1;
            self.core.safe_state(self.opt.safe_level);
            if !self.opt.quiet {
                rig_runtime::say!(
                    "plant-sim: no command for {:?}: watchdog, coils to the safe state",
                    self.opt.watchdog
                );
            }
        }
    }

    /// Holds the sample back for a pseudo-random part of `jitter` (spinning: a sleep would
    /// add the timer's own lateness).
    fn jitter(&mut self) {
        let until = Instant::now() + self.opt.jitter.mul_f64(self.jitter_rng.uniform());
        while Instant::now() < until {
            std::hint::spin_loop();
        }
    }

    /// Sends a sample (and notifies its readers), stamping its publish time.
    fn send_sample(&mut self, sample: &mut AccelSample) -> Result<(), IpcError> {
        sample.publish_mono_ns = mono_ns();
        self.publish_mono[(sample.seq as usize) % RING] = sample.publish_mono_ns;
        self.accel_pub
            .send_copy(*sample)
            .map_err(send_error("sample"))?;
        let _ = self.accel_notifier.notify();
        Ok(())
    }

    /// Lock-step: waits for the command that answers sample `p`, sending it again when it
    /// is not answered (the controller may have subscribed after it went out).
    fn await_answer(&mut self, p: &Produced, mut sample: AccelSample) {
        let waited_since = Instant::now();
        let mut sent_at = Instant::now();
        loop {
            if let Some(a) = self.drain(p.seq, None)
                && a >= p.seq
            {
                self.last_command_wall = Instant::now();
                break;
            }
            if self.stop.load(Ordering::Relaxed) {
                break;
            }
            if waited_since.elapsed() > self.opt.controller_timeout {
                self.lose_controller(p);
                break;
            }
            if sent_at.elapsed() > self.opt.resend_after {
                let _ = self.send_sample(&mut sample);
                self.core.summary.resends += 1;
                sent_at = Instant::now();
            }
            wait::idle(self.opt.wait, &self.coil_listener, Duration::from_millis(5));
        }
        if self.opt.speed_paced_lockstep {
            // Lock-step, but no faster than `speed` × real time (to watch it).
            let due = self.pace.due(p.seq + 1);
            let now = Instant::now();
            if due > now {
                std::thread::sleep(due - now);
            }
        }
    }

    /// Lock-step without an answer within the controller timeout: coils safe, real time.
    fn lose_controller(&mut self, p: &Produced) {
        self.core.summary.controller_lost = true;
        self.core.summary.watchdog_trips += 1;
        self.core.safe_state(self.opt.safe_level);
        self.watchdog_tripped = true;
        // From here on the rig runs in real time until a controller answers.
        self.pace.anchor(p.seq + 1);
        if !self.opt.quiet {
            rig_runtime::say!(
                "plant-sim: no command for sample {} within {:?}: controller lost, coils to \
                 the safe state; running in real time until a controller answers again",
                p.seq,
                self.opt.controller_timeout
            );
        }
    }

    /// Real time: the next sample is due one period after this one. Commands are taken
    /// while waiting, so their arrival (and the loop latency) is measured when they come,
    /// not when the next sample is made.
    fn pace_to_next(&mut self, p: &Produced) {
        let produced_at = Instant::now();
        let due = self.pace.catch_up(p.seq + 1);
        // SCHED_FIFO pacing polls for the answer during the first half of the period (where
        // a healthy controller answers: its arrival is stamped when it comes) and sleeps on
        // the wake-up for the rest; half the time spinning keeps the loop well inside the
        // kernel's real-time budget (95 %).
        let spin_until = produced_at + (due - produced_at.min(due)) / 2;
        let mut answered = false;
        loop {
            if self.controlled {
                let arrival = p.t_s + produced_at.elapsed().as_secs_f64() * self.opt.speed;
                let n = self.core.produced();
                let got = self.drain(n, Some(arrival));
                answered |= got.is_some_and(|a| a >= p.seq);
                if got.is_some() && self.answered_again() {
                    break;
                }
            }
            if self.opt.event_pacing {
                let now = Instant::now();
                if now >= due {
                    break;
                }
                if self.controlled && !answered && now < spin_until {
                    std::hint::spin_loop();
                } else {
                    rig_runtime::wait_wakeup(&self.coil_listener, due - now);
                }
            } else if !crate::sim::pace_towards(due, Duration::from_micros(300)) {
                break;
            }
        }
    }

    /// A command came: the watchdog is fed; true when it ends a controller loss in
    /// lock-step (lock-step resumes with the next sample).
    fn answered_again(&mut self) -> bool {
        self.last_command_wall = Instant::now();
        self.watchdog_tripped = false;
        if !(self.opt.lockstep && self.core.summary.controller_lost) {
            return false;
        }
        self.core.summary.controller_lost = false;
        self.core.summary.lockstep_resumed += 1;
        if !self.opt.quiet {
            rig_runtime::say!("plant-sim: a controller answers again; lock-step resumed");
        }
        true
    }
}

/// Waits up to the connect timeout for a controller on `<rig>/coil` (or a stop request).
fn wait_for_controller(
    node: &RigNode,
    opt: &IpcOptions,
    stop: &AtomicBool,
) -> Result<(), OpenError> {
    if !opt.quiet {
        rig_runtime::say!(
            "plant-sim: waiting for a controller on {}/coil",
            opt.rig.as_str()
        );
    }
    let coil = open_topic::<CoilCommand>(node)?;
    let ok = rig_runtime::wait_until(opt.connect_timeout, || {
        stop.load(Ordering::Relaxed) || coil.dynamic_config().number_of_publishers() > 0
    });
    if ok {
        return Ok(());
    }
    Err(OpenError::NoPeer {
        peer: "controller",
        service: opt.rig.service(CoilCommand::SUFFIX),
        waited: opt.connect_timeout,
        hint: format!(
            "start rigd --rig {} (or run passive with --coil on|off)",
            opt.rig.as_str()
        ),
    })
}

impl Task for IpcTask<'_> {
    type Ready = ();
    type Error = IpcError;
    type Output = ();

    fn ready(&self) {}

    fn process(&mut self) -> Result<Flow, IpcError> {
        self.watchdog();
        let Some(p) = self.core.next_sample() else {
            return Ok(Flow::Done);
        };
        if p.crash {
            // As if the process died: no summary, no goodbye.
            // SAFETY: _exit ends the process immediately, which is the point.
            unsafe { libc::_exit(70) };
        }
        if p.stall_s > 0.0 {
            let d = Duration::from_secs_f64(p.stall_s);
            std::thread::sleep(d);
            self.pace.shift(d);
        }
        let mut sample = sample_of(&p);
        if !self.opt.lockstep && !self.opt.jitter.is_zero() {
            self.jitter();
        }
        if p.send {
            self.send_sample(&mut sample)?;
        }
        self.truth_pub
            .send_copy(truth_of(&p))
            .map_err(send_error("truth"))?;
        let lost = self.core.summary.controller_lost;
        if self.opt.lockstep && self.controlled && p.send && !lost {
            self.await_answer(&p, sample);
        } else if !self.opt.lockstep || lost {
            self.pace_to_next(&p);
        }
        Ok(Flow::Continue)
    }

    /// Whatever is still in flight counts; a run cut short is marked so.
    fn safe(mut self) {
        if self.controlled {
            let (t_now, n) = (self.core.time(), self.core.produced());
            let _ = self.drain(n, Some(t_now));
        }
        if self.stop.load(Ordering::Relaxed) && self.core.produced() < self.core.total() {
            self.core.summary.interrupted = true;
        }
    }
}
