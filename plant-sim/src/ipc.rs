//! The simulator on iceoryx2: publishes `<rig>/accel` and `<rig>/truth`, applies
//! `<rig>/coil`, in lock-step or paced in real time.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Result, bail};
use iceoryx2::prelude::*;
use rig_protocol::{
    AccelSample, CoilCommand, CommandReason, NodeOptions, PROTOCOL_VERSION, RigName, SimTruth,
    create_node, create_source_publisher, mono_ns, open_topic, open_wakeup,
};

use crate::sim::{Pace, SimCore};

/// How the simulator waits for the controller's command in lock-step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WaitMode {
    /// Spin on the subscriber (lowest latency, burns a core).
    Busy,
    /// Sleep on the `<rig>/coil` wake-up event.
    Event,
}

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
}

const RING: usize = 1 << 16;

/// Takes every pending command; returns the highest sample sequence answered.
/// `t_arrival`: simulation time of arrival (real time); lock-step uses the answered sample's.
fn drain(
    coil_sub: &iceoryx2::port::subscriber::Subscriber<ipc::Service, CoilCommand, ()>,
    publish_mono: &[u64],
    dt: f64,
    core: &mut SimCore,
    current_seq: u64,
    t_arrival: Option<f64>,
) -> Option<u64> {
    let mut answered: Option<u64> = None;
    while let Ok(Some(cmd)) = coil_sub.receive() {
        let c = *cmd;
        let now = mono_ns();
        let pub_ns = publish_mono[(c.answers_seq as usize) % RING];
        let late = c.answers_seq + 1 < current_seq;
        if pub_ns > 0 && now >= pub_ns && c.answers_seq + RING as u64 > current_seq {
            core.summary
                .latency(c.answers_seq as f64 * dt, now - pub_ns, late);
        }
        core.summary.commands_received += 1;
        if late {
            core.summary.late_commands += 1;
        }
        if c.reason == CommandReason::Shutdown as u32 {
            core.summary.shutdown_command_seen = true;
        }
        core.summary.last_command_reason = Some(c.reason);
        let t = t_arrival.unwrap_or(c.answers_seq as f64 * dt);
        core.command(c.level, t);
        answered = Some(answered.map_or(c.answers_seq, |a| a.max(c.answers_seq)));
    }
    answered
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
pub fn run(core: &mut SimCore, opt: &IpcOptions, stop: Arc<AtomicBool>) -> Result<()> {
    let node = create_node(
        &opt.rig,
        &NodeOptions {
            node_name: "plant-sim".into(),
        },
    )?;
    let accel_pub = create_source_publisher(&node)?;
    let accel_notifier = open_wakeup::<AccelSample>(&node)?
        .notifier_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("accel wake-up notifier: {e:?}"))?;
    let truth = open_topic::<SimTruth>(&node)?;
    let truth_pub = truth
        .publisher_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("cannot publish {}/truth: {e:?}", opt.rig))?;
    let coil = open_topic::<CoilCommand>(&node)?;
    let coil_sub = coil
        .subscriber_builder()
        .buffer_size(rig_protocol::service::ACCEL_BUFFER)
        .create()
        .map_err(|e| anyhow::anyhow!("cannot subscribe {}/coil: {e:?}", opt.rig))?;
    let coil_listener = open_wakeup::<CoilCommand>(&node)?
        .listener_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("coil wake-up listener: {e:?}"))?;

    let controlled = opt.passive_level.is_none();
    if let Some(level) = opt.passive_level {
        core.command(level, 0.0);
    } else {
        if !opt.quiet {
            rig_protocol::say!(
                "plant-sim: waiting for a controller on {}/coil",
                opt.rig.as_str()
            );
        }
        let ok = rig_protocol::service::wait_until(opt.connect_timeout, || {
            stop.load(Ordering::Relaxed) || coil.dynamic_config().number_of_publishers() > 0
        });
        if !ok {
            bail!(
                "no controller appeared on {}/coil within {:?}: start rigd --rig {} \
                 (or run passive with --coil on|off)",
                opt.rig.as_str(),
                opt.connect_timeout,
                opt.rig.as_str()
            );
        }
    }

    let dt = core.dt();
    let mut publish_mono = vec![0u64; RING];
    let mut pace = Pace::new(dt / opt.speed);
    let mut last_command_wall = Instant::now();
    let mut watchdog_tripped = false;

    while !stop.load(Ordering::Relaxed) {
        let lost = core.summary.controller_lost;
        // Real time (and lock-step with the controller lost): the watchdog puts the coils in
        // the safe state when commands stop.
        if (!opt.lockstep || lost)
            && controlled
            && !watchdog_tripped
            && core.produced() > 0
            && last_command_wall.elapsed() > opt.watchdog
        {
            watchdog_tripped = true;
            core.summary.watchdog_trips += 1;
            core.safe_state(opt.safe_level);
            if !opt.quiet {
                rig_protocol::say!(
                    "plant-sim: no command for {:?}: watchdog, coils to the safe state",
                    opt.watchdog
                );
            }
        }
        let Some(p) = core.next_sample() else { break };
        if p.crash {
            // As if the process died: no summary, no goodbye.
            // SAFETY: _exit ends the process immediately, which is the point.
            unsafe { libc::_exit(70) };
        }
        if p.stall_s > 0.0 {
            let d = Duration::from_secs_f64(p.stall_s);
            std::thread::sleep(d);
            pace.shift(d);
        }
        let mut sample = sample_of(&p);
        if p.send {
            sample.publish_mono_ns = mono_ns();
            publish_mono[(p.seq as usize) % RING] = sample.publish_mono_ns;
            accel_pub
                .send_copy(sample)
                .map_err(|e| anyhow::anyhow!("send sample: {e:?}"))?;
            let _ = accel_notifier.notify();
        }
        truth_pub
            .send_copy(truth_of(&p))
            .map_err(|e| anyhow::anyhow!("send truth: {e:?}"))?;

        if opt.lockstep && controlled && p.send && !core.summary.controller_lost {
            // Wait for the command that answers this sample.
            let waited_since = Instant::now();
            let mut sent_at = Instant::now();
            loop {
                if let Some(a) = drain(&coil_sub, &publish_mono, dt, core, p.seq, None)
                    && a >= p.seq
                {
                    last_command_wall = Instant::now();
                    break;
                }
                if stop.load(Ordering::Relaxed) {
                    break;
                }
                if waited_since.elapsed() > opt.controller_timeout {
                    core.summary.controller_lost = true;
                    core.summary.watchdog_trips += 1;
                    core.safe_state(opt.safe_level);
                    watchdog_tripped = true;
                    // From here on the rig runs in real time until a controller answers.
                    pace.anchor(p.seq + 1);
                    if !opt.quiet {
                        rig_protocol::say!(
                            "plant-sim: no command for sample {} within {:?}: controller lost, \
                             coils to the safe state; running in real time until a controller \
                             answers again",
                            p.seq,
                            opt.controller_timeout
                        );
                    }
                    break;
                }
                if sent_at.elapsed() > opt.resend_after {
                    // The controller may have subscribed after we sent it: send it again.
                    sample.publish_mono_ns = mono_ns();
                    publish_mono[(p.seq as usize) % RING] = sample.publish_mono_ns;
                    let _ = accel_pub.send_copy(sample);
                    let _ = accel_notifier.notify();
                    core.summary.resends += 1;
                    sent_at = Instant::now();
                }
                match opt.wait {
                    WaitMode::Busy => std::hint::spin_loop(),
                    WaitMode::Event => {
                        let _ = coil_listener.timed_wait(|_| {}, Duration::from_millis(5));
                    }
                }
            }
            if opt.speed_paced_lockstep {
                // Lock-step, but no faster than `speed` × real time (to watch it).
                let due = pace.due(p.seq + 1);
                let now = Instant::now();
                if due > now {
                    std::thread::sleep(due - now);
                }
            }
        } else if !opt.lockstep || core.summary.controller_lost {
            // Pace: the next sample is due one period after this one. Commands are taken
            // while waiting, so their arrival (and the loop latency) is measured when they
            // come, not when the next sample is made.
            let produced_at = Instant::now();
            let due = pace.catch_up(p.seq + 1);
            // SCHED_FIFO pacing polls for the answer during the first half of the period
            // (where a healthy controller answers: its arrival is stamped when it comes) and
            // sleeps on the wake-up for the rest; half the time spinning keeps the loop well
            // inside the kernel's real-time budget (95 %).
            let spin_until = produced_at + (due - produced_at.min(due)) / 2;
            let mut answered = false;
            loop {
                if controlled {
                    let arrival = p.t_s + produced_at.elapsed().as_secs_f64() * opt.speed;
                    let n = core.produced();
                    let got = drain(&coil_sub, &publish_mono, dt, core, n, Some(arrival));
                    answered |= got.is_some_and(|a| a >= p.seq);
                    if got.is_some() {
                        last_command_wall = Instant::now();
                        watchdog_tripped = false;
                        if opt.lockstep && core.summary.controller_lost {
                            core.summary.controller_lost = false;
                            core.summary.lockstep_resumed += 1;
                            if !opt.quiet {
                                rig_protocol::say!(
                                    "plant-sim: a controller answers again; lock-step resumed"
                                );
                            }
                            break;
                        }
                    }
                }
                if opt.event_pacing {
                    let now = Instant::now();
                    if now >= due {
                        break;
                    }
                    if controlled && !answered && now < spin_until {
                        std::hint::spin_loop();
                    } else {
                        rig_protocol::service::wait_wakeup(&coil_listener, due - now);
                    }
                } else if !crate::sim::pace_towards(due, Duration::from_micros(300)) {
                    break;
                }
            }
        }
    }
    // Whatever is still in flight counts.
    if controlled {
        let (t_now, n) = (core.time(), core.produced());
        let _ = drain(&coil_sub, &publish_mono, dt, core, n, Some(t_now));
    }
    if stop.load(Ordering::Relaxed) && core.produced() < core.total() {
        core.summary.interrupted = true;
    }
    Ok(())
}
