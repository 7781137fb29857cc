//! What a simulator run achieved: maximax responses (raw and normalised as in 3.3.2), the
//! residual decay from the peaks, switches, commands and loop latency; printed as JSON.

use rig_analysis::{DecayOptions, DecayPeaks, log_decrement};
use rig_model::engine::Observation;
use serde_json::{Value, json};

use crate::scenario::Built;

/// Accumulates one run.
pub struct SummaryAcc {
    onset_s: f64,
    tau_s: f64,
    peak_base_disp: f64,
    peak_base_accel: f64,
    period_on: f64,
    max_abs_disp: f64,
    max_rel_disp: f64,
    max_abs_accel: f64,
    /// The same while the pulse acts, `onset ≤ t ≤ onset + τ` (Table 6.1's measure).
    pulse_abs_disp: f64,
    pulse_rel_disp: f64,
    pulse_abs_accel: f64,
    /// Relative displacement from the end of the pulse on, for the decay.
    tail: Vec<f64>,
    tail_start_s: f64,
    dt: f64,
    pub samples_produced: u64,
    pub samples_sent: u64,
    pub commands_received: u64,
    pub late_commands: u64,
    pub resends: u64,
    pub watchdog_trips: u64,
    pub shutdown_command_seen: bool,
    pub last_command_reason: Option<u32>,
    pub final_coil_on: bool,
    latencies_ns: Vec<u64>,
    /// Sample time (s) and lateness of each latency, in arrival order.
    latency_at: Vec<(f32, bool)>,
    pub interrupted: bool,
    pub controller_lost: bool,
    /// Repeated pulses: the period, and each pulse's residual relative displacement.
    repeat_s: Option<f64>,
    pulse_tails: Vec<Vec<f64>>,
    /// CLOCK_MONOTONIC when each repeated pulse began, ns.
    pulse_mono_ns: Vec<u64>,
    /// Coil transitions at the plant: (CLOCK_MONOTONIC ns, on), at most `MAX_TRANSITIONS`.
    coil_transitions: Vec<(u64, bool)>,
    transitions_dropped: u64,
    /// Gaps between commands longer than `COMMAND_GAP_NS`: (last before, first after).
    command_gaps: Vec<(u64, u64)>,
    last_command_mono: Option<u64>,
    first_command_mono: Option<u64>,
    pub lockstep_resumed: u64,
}

const MAX_TRANSITIONS: usize = 20_000;
/// Gaps shorter than this are ordinary scheduling; longer ones are a controller missing.
const COMMAND_GAP_NS: u64 = 20_000_000;

impl SummaryAcc {
    pub fn new(b: &Built, onset_s: f64, capacity: usize) -> Self {
        let t_on = b.rig.period_on();
        // Residual phase: from a quarter period after the pulse (the base has stopped).
        let tail_start_s = onset_s + b.tau_s + 0.25 * t_on;
        Self {
            onset_s,
            tau_s: b.tau_s,
            peak_base_disp: b.pulse.peak_disp(),
            peak_base_accel: b.pulse.peak_accel(),
            period_on: t_on,
            max_abs_disp: 0.0,
            max_rel_disp: 0.0,
            max_abs_accel: 0.0,
            pulse_abs_disp: 0.0,
            pulse_rel_disp: 0.0,
            pulse_abs_accel: 0.0,
            tail: Vec::with_capacity(capacity),
            tail_start_s,
            dt: 0.0,
            samples_produced: 0,
            samples_sent: 0,
            commands_received: 0,
            late_commands: 0,
            resends: 0,
            watchdog_trips: 0,
            shutdown_command_seen: false,
            last_command_reason: None,
            final_coil_on: b.initial_level >= 0.5,
            latencies_ns: Vec::with_capacity(capacity),
            latency_at: Vec::with_capacity(capacity),
            interrupted: false,
            controller_lost: false,
            repeat_s: b.repeat_s,
            pulse_tails: Vec::new(),
            pulse_mono_ns: Vec::new(),
            coil_transitions: Vec::new(),
            transitions_dropped: 0,
            command_gaps: Vec::new(),
            last_command_mono: None,
            first_command_mono: None,
            lockstep_resumed: 0,
        }
    }

    /// A command reached the plant at `mono_ns`.
    pub fn command_arrived(&mut self, mono_ns: u64) {
        if let Some(last) = self.last_command_mono
            && mono_ns.saturating_sub(last) > COMMAND_GAP_NS
        {
            self.command_gaps.push((last, mono_ns));
        }
        self.last_command_mono = Some(mono_ns);
        self.first_command_mono.get_or_insert(mono_ns);
    }

    /// The coil at the plant (after delay and driver) is now `on`, at `mono_ns`.
    pub fn coil_changed(&mut self, mono_ns: u64, on: bool) {
        if self.coil_transitions.len() < MAX_TRANSITIONS {
            self.coil_transitions.push((mono_ns, on));
        } else {
            self.transitions_dropped += 1;
        }
    }

    pub fn record(&mut self, seq: u64, t: f64, o: &Observation, sent: bool) {
        if seq == 1 {
            self.dt = t;
        }
        self.samples_produced += 1;
        if sent {
            self.samples_sent += 1;
        }
        self.max_abs_disp = self.max_abs_disp.max(o.v.abs());
        self.max_rel_disp = self.max_rel_disp.max(o.z.abs());
        self.max_abs_accel = self.max_abs_accel.max(o.vdd.abs());
        if t >= self.onset_s && t <= self.onset_s + self.tau_s {
            self.pulse_abs_disp = self.pulse_abs_disp.max(o.v.abs());
            self.pulse_rel_disp = self.pulse_rel_disp.max(o.z.abs());
            self.pulse_abs_accel = self.pulse_abs_accel.max(o.vdd.abs());
        }
        match self.repeat_s {
            None => {
                if t >= self.tail_start_s {
                    self.tail.push(o.z);
                }
            }
            Some(p) => {
                // Pulse k acts from onset + k·p; its residual runs until the next one.
                let since = t - self.onset_s;
                if since >= 0.0 {
                    let k = (since / p).floor() as usize;
                    while self.pulse_mono_ns.len() <= k {
                        self.pulse_mono_ns.push(rig_runtime::mono_ns());
                    }
                    if since - k as f64 * p >= self.tail_start_s - self.onset_s {
                        if self.pulse_tails.len() <= k {
                            self.pulse_tails.resize_with(k + 1, Vec::new);
                        }
                        self.pulse_tails[k].push(o.z);
                        if k == 0 {
                            self.tail.push(o.z);
                        }
                    }
                }
            }
        }
        self.final_coil_on = o.coil_on();
    }

    /// The loop latency of the command answering the sample of time `t_s`; `late`: it came
    /// after the next sample was due.
    pub fn latency(&mut self, t_s: f64, ns: u64, late: bool) {
        self.latencies_ns.push(ns);
        self.latency_at.push((t_s as f32, late));
    }

    /// Latency statistics of the samples with time in `[from_s, to_s)`; `l` unsorted.
    fn latency_stats(l: &[u64], at: &[(f32, bool)], from_s: f64, to_s: f64) -> Value {
        let mut v: Vec<u64> = Vec::new();
        let (mut late, mut worst, mut worst_at) = (0u64, 0u64, 0.0f64);
        for (&ns, &(t, is_late)) in l.iter().zip(at) {
            let t = t as f64;
            if t >= from_s && t < to_s {
                v.push(ns);
                late += is_late as u64;
                if ns >= worst {
                    worst = ns;
                    worst_at = t;
                }
            }
        }
        v.sort_unstable();
        json!({
            "count": v.len(),
            "late": late,
            "p50": Self::percentile(&v, 50.0),
            "p99": Self::percentile(&v, 99.0),
            "p99_9": Self::percentile(&v, 99.9),
            "max": v.last().map(|x| *x as f64 / 1000.0),
            "max_at_s": if v.is_empty() { Value::Null } else { json!(worst_at) },
        })
    }

    fn percentile(sorted: &[u64], p: f64) -> Option<f64> {
        if sorted.is_empty() {
            return None;
        }
        let i = ((p / 100.0) * (sorted.len() - 1) as f64).round() as usize;
        Some(sorted[i.min(sorted.len() - 1)] as f64 / 1000.0)
    }

    fn decay_of(tail: &[f64], dt: f64) -> Option<rig_analysis::LogDecrement> {
        if dt > 0.0 && tail.len() > 16 {
            log_decrement(
                tail,
                dt,
                &DecayOptions {
                    peaks: DecayPeaks::Positive,
                    min_relative_amplitude: 0.05,
                    peak_threshold: 0.01,
                    ..Default::default()
                },
            )
            .ok()
        } else {
            None
        }
    }

    /// The summary as JSON, with the counters of the plant.
    pub fn finish_json(&mut self, header: Value, switches: u64, impacts: u64) -> Value {
        let norm = |v: f64, by: f64| if by > 0.0 { json!(v / by) } else { Value::Null };
        let decay = Self::decay_of(&self.tail, self.dt);
        let pulses: Vec<Value> = self
            .pulse_tails
            .iter()
            .enumerate()
            .map(|(k, tail)| {
                let d = Self::decay_of(tail, self.dt);
                json!({
                    "onset_s": self.onset_s + k as f64 * self.repeat_s.unwrap_or(0.0),
                    "onset_mono_ns": self.pulse_mono_ns.get(k),
                    "zeta_eq": d.as_ref().map(|d| d.zeta),
                    "peaks_used": d.as_ref().map(|d| d.n_peaks),
                    "first_peak_m": d.as_ref().and_then(|d| d.peaks.first().map(|p| p.value)),
                })
            })
            .collect();
        let residual = match &decay {
            Some(d) => json!({
                "decay_ratio_per_cycle": d.mean_decay_ratio.recip(),
                "zeta_eq": d.zeta,
                "zeta_eq_fit": d.zeta_fit,
                "peaks_used": d.n_peaks,
                "first_peak_m": d.peaks.first().map(|p| p.value),
                "damped_frequency_hz": d.damped_frequency,
                "natural_frequency_hz": d.natural_frequency,
            }),
            None => Value::Null,
        };
        // Start-up (page faults, first publishes, the peers' wake-up) apart from the steady
        // state: the first second, and the rest.
        let warm_up = 1.0;
        let latency_start =
            Self::latency_stats(&self.latencies_ns, &self.latency_at, f64::MIN, warm_up);
        let latency_steady =
            Self::latency_stats(&self.latencies_ns, &self.latency_at, warm_up, f64::MAX);
        self.latencies_ns.sort_unstable();
        let l = &self.latencies_ns;
        let mut obj = header;
        let extra = json!({
            "samples_sent": self.samples_sent,
            "samples_produced": self.samples_produced,
            "commands_received": self.commands_received,
            "late_commands": self.late_commands,
            "resent_samples": self.resends,
            "watchdog_trips": self.watchdog_trips,
            "switch_count": switches,
            "impacts": impacts,
            "shutdown_command_seen": self.shutdown_command_seen,
            "last_command_reason": self.last_command_reason,
            "final_coil": if self.final_coil_on { "on" } else { "off" },
            "interrupted": self.interrupted,
            "controller_lost": self.controller_lost,
            "lockstep_resumed": self.lockstep_resumed,
            "pulses": pulses,
            "coil_transitions_mono_ns": self.coil_transitions.iter().map(|&(t, on)| json!([t, on])).collect::<Vec<_>>(),
            "coil_transitions_dropped": self.transitions_dropped,
            "first_command_mono_ns": self.first_command_mono,
            "command_gaps_mono_ns": self.command_gaps.iter().map(|&(a, b)| json!([a, b])).collect::<Vec<_>>(),
            "pulse_onset_s": self.onset_s,
            "pulse_tau_s": self.tau_s,
            "pulse_tau_hat": self.tau_s / self.period_on,
            "maximax": {
                "abs_disp_m": self.max_abs_disp,
                "rel_disp_m": self.max_rel_disp,
                "abs_accel_mps2": self.max_abs_accel,
                "abs_disp_norm": norm(self.max_abs_disp, self.peak_base_disp),
                "rel_disp_norm": norm(self.max_rel_disp, self.peak_base_disp),
                "abs_accel_norm": norm(self.max_abs_accel, self.peak_base_accel),
                "peak_base_disp_m": self.peak_base_disp,
                "peak_base_accel_mps2": self.peak_base_accel,
            },
            "during_pulse": {
                "abs_disp_m": self.pulse_abs_disp,
                "rel_disp_m": self.pulse_rel_disp,
                "abs_accel_mps2": self.pulse_abs_accel,
            },
            "residual": residual,
            "latency_us": {
                "count": l.len(),
                "p50": Self::percentile(l, 50.0),
                "p99": Self::percentile(l, 99.0),
                "p99_9": Self::percentile(l, 99.9),
                "max": l.last().map(|v| *v as f64 / 1000.0),
            },
            "latency_start_us": latency_start,
            "latency_steady_us": latency_steady,
        });
        if let (Value::Object(a), Value::Object(b)) = (&mut obj, extra) {
            a.extend(b);
        }
        obj
    }
}
