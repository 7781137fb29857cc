//! The simulated rig as a sample source, independent of the transport (iceoryx2 or a serial
//! port): produces sample n, takes the commands that answer samples, accumulates the run's
//! summary.

use std::time::{Duration, Instant};

use rig_model::Plant;
use rig_model::engine::Observation;
use rig_model::sensor::{Accelerometer, Reading};
use rig_protocol::sample_flags;

use crate::scenario::{Built, Channel, Fault, FaultKind};
use crate::summary::SummaryAcc;

/// One produced sample.
#[derive(Debug, Clone, Copy)]
pub struct Produced {
    pub seq: u64,
    pub t_s: f64,
    /// Raw ADC readings (what a board sends over the serial port).
    pub base: Reading,
    pub mass: Reading,
    /// What the host sees, m/s² (NaN when a NaN fault is active).
    pub base_mps2: f64,
    pub mass_mps2: f64,
    pub flags: u32,
    pub truth: Observation,
    /// false while a drop fault is active: the sample is produced but not sent.
    pub send: bool,
    /// Wall-clock stall to perform before sending, s.
    pub stall_s: f64,
    /// The simulator should exit now, as if it crashed.
    pub crash: bool,
}

pub struct SimCore {
    plant: Plant,
    mass: Accelerometer,
    base: Accelerometer,
    dt: f64,
    n: u64,
    n_total: u64,
    delay: f64,
    faults: Vec<Fault>,
    stalled: Vec<bool>,
    last: Option<(Reading, Reading)>,
    /// Per channel (base, mass): the sensor fault in force (Freeze, Stuck or Noise).
    sensor_fault: [Option<FaultKind>; 2],
    pub summary: SummaryAcc,
    last_level: f64,
    coil_on: bool,
}

impl SimCore {
    pub fn new(
        b: &Built,
        rate_hz: f64,
        duration_s: f64,
        onset_s: f64,
        delay_s: f64,
        faults: &[Fault],
        seed: u64,
    ) -> Self {
        let mut plant = Plant::new(b.rig, b.pulse.clone(), onset_s, b.initial_level);
        if let Some(r) = b.repeat_s {
            plant
                .set_repeat(r)
                .expect("validated when the scenario was built");
        }
        let dt = 1.0 / rate_hz;
        let n_total = (duration_s * rate_hz).round() as u64;
        Self {
            plant,
            mass: Accelerometer::new(b.mass_sensor, seed),
            base: Accelerometer::new(b.base_sensor, seed.wrapping_add(0x5DEECE66D)),
            dt,
            n: 0,
            n_total,
            delay: delay_s,
            faults: faults.to_vec(),
            stalled: vec![false; faults.len()],
            last: None,
            sensor_fault: [None; 2],
            summary: SummaryAcc::new(b, onset_s, n_total as usize),
            last_level: b.initial_level,
            coil_on: b.initial_level >= 0.5,
        }
    }

    /// Calibration of the mass channel (its ADC is the board's).
    pub fn mass_calibration(&self) -> rig_model::sensor::Calibration {
        self.mass.params.calibration
    }

    pub fn dt(&self) -> f64 {
        self.dt
    }

    pub fn total(&self) -> u64 {
        self.n_total
    }

    pub fn plant(&self) -> &Plant {
        &self.plant
    }

    fn fault_active(&self, kind: FaultKind, t: f64) -> bool {
        self.active(kind, t).next().is_some()
    }

    /// The faults of `kind` active at `t`.
    fn active(&self, kind: FaultKind, t: f64) -> impl Iterator<Item = &Fault> {
        let half = 0.5 * self.dt;
        self.faults
            .iter()
            .filter(move |f| f.kind == kind && t >= f.at_s && t < f.at_s + f.duration_s.max(half))
    }

    /// Whether a fault of `kind` on `channel` is active at `t`.
    fn channel_fault(&self, kind: FaultKind, channel: Channel, t: f64) -> Option<&Fault> {
        self.active(kind, t).find(|f| f.takes(channel))
    }

    /// Starts and ends the channels' freeze, stuck and noise faults at `t`.
    fn sensor_faults(&mut self, t: f64) {
        for (i, channel) in [Channel::Base, Channel::Mass].into_iter().enumerate() {
            let (now, factor) = [FaultKind::Stuck, FaultKind::Freeze, FaultKind::Noise]
                .into_iter()
                .find_map(|k| {
                    self.channel_fault(k, channel, t)
                        .map(|f| (Some(k), f.factor.unwrap_or(1.0)))
                })
                .unwrap_or((None, 1.0));
            if now == self.sensor_fault[i] {
                continue;
            }
            let sensor = if i == 0 {
                &mut self.base
            } else {
                &mut self.mass
            };
            let last = self.last.map(|(b, m)| if i == 0 { b } else { m });
            sensor.set_noise_factor(1.0);
            if let Some(last) = last {
                sensor.set_stuck(false, last);
                match now {
                    Some(FaultKind::Stuck) => sensor.set_stuck(true, last),
                    Some(FaultKind::Freeze) => sensor.set_frozen(true, last),
                    _ => {}
                }
            }
            if now == Some(FaultKind::Noise) {
                sensor.set_noise_factor(factor);
            }
            self.sensor_fault[i] = now;
        }
    }

    /// Produces the next sample, or `None` when the run is over.
    pub fn next_sample(&mut self) -> Option<Produced> {
        if self.n >= self.n_total {
            return None;
        }
        let seq = self.n;
        let t = seq as f64 * self.dt;
        self.plant.advance_to(t);
        let truth = self.plant.observe();
        if truth.coil_on() != self.coil_on {
            self.coil_on = truth.coil_on();
            self.summary
                .coil_changed(rig_runtime::mono_ns(), self.coil_on);
        }
        self.sensor_faults(t);
        let mut base = self.base.measure(truth.base.accel_mps2);
        let mut mass = self.mass.measure(truth.vdd);
        for (r, sensor, channel, truth) in [
            (&mut base, &self.base, Channel::Base, truth.base.accel_mps2),
            (&mut mass, &self.mass, Channel::Mass, truth.vdd),
        ] {
            if self
                .channel_fault(FaultKind::Saturate, channel, t)
                .is_some()
            {
                // The rail the signal drives the overloaded conditioner to.
                let (lo, hi) = sensor.params.calibration.count_range();
                r.counts = if truth < 0.0 { lo } else { hi };
                r.accel_mps2 = sensor.params.calibration.counts_to_mps2(r.counts);
                r.saturated = true;
            }
        }
        self.last = Some((base, mass));
        let mut flags = sample_flags::SIMULATED;
        if seq == 0 {
            flags |= sample_flags::NEW_SESSION;
        }
        if base.saturated {
            flags |= sample_flags::BASE_SATURATED;
        }
        if mass.saturated {
            flags |= sample_flags::MASS_SATURATED;
        }
        if truth.coil_on() {
            flags |= sample_flags::COIL_ON;
        }
        let nan = |c| self.channel_fault(FaultKind::Nan, c, t).is_some();
        let (base_mps2, mass_mps2) = (
            if nan(Channel::Base) {
                f64::NAN
            } else {
                base.accel_mps2
            },
            if nan(Channel::Mass) {
                f64::NAN
            } else {
                mass.accel_mps2
            },
        );
        let mut stall_s = 0.0;
        for (i, f) in self.faults.iter().enumerate() {
            if f.kind == FaultKind::Stall && !self.stalled[i] && t >= f.at_s {
                self.stalled[i] = true;
                stall_s += f.duration_s;
            }
        }
        let crash = self
            .faults
            .iter()
            .any(|f| f.kind == FaultKind::Crash && t >= f.at_s);
        let send = !self.fault_active(FaultKind::Drop, t);
        self.summary.record(seq, t, &truth, send);
        self.n += 1;
        Some(Produced {
            seq,
            t_s: t,
            base,
            mass,
            base_mps2,
            mass_mps2,
            flags,
            truth,
            send,
            stall_s,
            crash,
        })
    }

    /// Applies a command answering `answers_seq`, arriving at simulation time `t_arrival`:
    /// the coil sees it after the actuation delay.
    pub fn command(&mut self, level: f64, t_arrival: f64) {
        self.summary.command_arrived(rig_runtime::mono_ns());
        let t_apply = t_arrival.max(self.plant.time()) + self.delay;
        self.plant.schedule().at(t_apply, level);
        self.last_level = level;
    }

    /// The watchdog's safe coil state, from now (no actuation delay: the board's own driver).
    pub fn safe_state(&mut self, level: f64) {
        let t = self.plant.time();
        self.plant.schedule().at(t, level);
    }

    pub fn time(&self) -> f64 {
        self.plant.time()
    }

    pub fn produced(&self) -> u64 {
        self.n
    }
}

/// The real-time schedule: sample `n` is due at `t0 + (n − n0)·period`.
pub struct Pace {
    t0: Instant,
    n0: u64,
    period: Duration,
}

/// Later than this behind schedule, the process was stopped (SIGSTOP, a debugger) or
/// starved: the schedule restarts from now instead of bursting out the missed samples.
const BEHIND_LIMIT: Duration = Duration::from_millis(50);

impl Pace {
    pub fn new(period_s: f64) -> Self {
        Self {
            t0: Instant::now(),
            n0: 0,
            period: Duration::from_secs_f64(period_s),
        }
    }

    pub fn due(&self, n: u64) -> Instant {
        self.t0 + self.period.mul_f64(n.saturating_sub(self.n0) as f64)
    }

    /// Sample `n` is due now.
    pub fn anchor(&mut self, n: u64) {
        self.t0 = Instant::now();
        self.n0 = n;
    }

    pub fn shift(&mut self, d: Duration) {
        self.t0 += d;
    }

    /// When sample `n` is due, re-anchoring first if the schedule is far behind.
    pub fn catch_up(&mut self, n: u64) -> Instant {
        let due = self.due(n);
        if Instant::now().saturating_duration_since(due) > BEHIND_LIMIT {
            self.anchor(n);
            return self.t0;
        }
        due
    }
}

/// One step of waiting for `due` while the caller polls for commands between steps: false
/// once `due` has come. Sleeps in slices of at most 100 µs while more than `spin` remains
/// (so commands are still taken within ~0.1 ms), spins for the rest (`spin` = 0: never
/// spins, at the price of the sleeps' overshoot, ~50-60 µs here).
pub fn pace_towards(due: std::time::Instant, spin: std::time::Duration) -> bool {
    use std::time::{Duration, Instant};
    let now = Instant::now();
    if now >= due {
        return false;
    }
    let left = due - now;
    if left > spin {
        std::thread::sleep(
            left.saturating_sub(spin.min(Duration::from_micros(200)))
                .min(Duration::from_micros(100)),
        );
    } else {
        std::hint::spin_loop();
    }
    true
}
