//! The one place where the pipeline's results become the `rig_protocol` payloads, with the
//! timing only the process running the pipeline knows: when it published, how long a sample
//! took and how old it was when it came in, how long the process has run. Every shell (rigd's
//! control thread, the demo through it, anything that publishes) converts here; nothing
//! allocates.

use rig_protocol::{CoilCommand, PROTOCOL_VERSION, RigStatus, Telemetry};

use crate::outcome::{Command, Event, Report, Status, on_level};

/// A coil command, published at `publish_mono_ns` (CLOCK_MONOTONIC).
#[inline]
pub fn command(c: &Command, publish_mono_ns: u64) -> CoilCommand {
    CoilCommand {
        seq: c.seq,
        answers_seq: c.answers_seq,
        sample_t_ns: c.sample_t_ns,
        publish_mono_ns,
        level: c.level(),
        version: PROTOCOL_VERSION,
        state: c.state as u32,
        reason: c.reason as u32,
        stage: c.stage as u32,
    }
}

/// A sample's telemetry: the pipeline took `compute_ns` for it, and it was `sample_age_ns`
/// old when received.
#[inline]
pub fn telemetry(r: &Report, compute_ns: u64, sample_age_ns: u64) -> Telemetry {
    let e = &r.estimate;
    Telemetry {
        seq: r.seq,
        t_ns: r.t_ns,
        base_accel_mps2: e.base_accel,
        mass_accel_mps2: e.mass_accel,
        mass_disp_m: e.v,
        mass_vel_mps: e.vd,
        base_disp_m: e.xi,
        base_vel_mps: e.xid,
        rel_disp_m: e.z,
        energy_j: r.energy_j,
        decay_ratio: r.decay_ratio,
        zeta_eq: r.zeta_eq,
        period_s: r.period_s,
        coil_level: on_level(r.coil),
        compute_ns,
        sample_age_ns,
        switch_count: r.counters.switches,
        lost_samples: r.counters.lost,
        rejected_samples: r.counters.rejected,
        version: PROTOCOL_VERSION,
        stage: r.stage as u32,
        coil_state: r.coil as u32,
        mode: r.mode as u32,
        flags: r.flags,
        fault: r.fault as u32,
        coil_temperature_c: r.coil_temperature_c,
    }
}

/// An event, raised at `mono_ns` (CLOCK_MONOTONIC).
#[inline]
pub fn event(e: &Event, mono_ns: u64) -> rig_protocol::Event {
    rig_protocol::Event {
        seq: e.seq,
        sample_seq: e.sample_seq,
        t_ns: e.t_ns,
        mono_ns,
        value_a: e.values.0,
        value_b: e.values.1,
        version: PROTOCOL_VERSION,
        kind: e.kind as u32,
        stage_from: e.stage_from as u32,
        stage_to: e.stage_to as u32,
        code: e.code as u32,
        coil: e.coil as u32,
        text: *e.text.bytes(),
    }
}

/// What the process running the pipeline adds to its status.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StatusTiming {
    /// Since the process started (wall clock), s.
    pub uptime_s: f64,
    /// Measured over the last second, Hz.
    pub sample_rate_hz: f64,
    /// Pipeline compute time: p99 over the last second and the maximum, ns.
    pub compute_p99_ns: u64,
    pub compute_max_ns: u64,
    /// `rig_protocol::realtime_flags` of what the control thread got.
    pub realtime: u32,
    /// The anticipating wait's fallbacks to the event wake-up (`RigStatus::wait_fallbacks`).
    pub wait_fallbacks: u32,
}

/// The status snapshot.
#[inline]
pub fn status(s: &Status, timing: &StatusTiming) -> RigStatus {
    RigStatus {
        last_seq: s.last_seq,
        last_t_ns: s.last_t_ns,
        samples: s.counters.samples,
        lost_samples: s.counters.lost,
        rejected_samples: s.counters.rejected,
        switch_count: s.counters.switches,
        events: s.counters.events,
        uptime_s: timing.uptime_s,
        sample_rate_hz: timing.sample_rate_hz,
        sigma: s.damping.sigma,
        zeta_eq_theory: s.damping.theory,
        zeta_eq_live: s.damping.live,
        actuation_delay_s: s.delay.in_use_s,
        delay_limit_s: s.delay.limit_s,
        measured_delay_s: s.delay.measured_s,
        compute_p99_ns: timing.compute_p99_ns,
        compute_max_ns: timing.compute_max_ns,
        version: PROTOCOL_VERSION,
        stage: s.stage as u32,
        mode: s.mode as u32,
        coil_state: s.coil as u32,
        armed: s.armed as u32,
        fault: s.fault as u32,
        samples_flowing: s.samples_flowing as u32,
        realtime: timing.realtime,
        ident_f_on_hz: s.identified.f_on_hz,
        ident_f_off_hz: s.identified.f_off_hz,
        ident_sigma: s.identified.sigma,
        ident_zeta_on: s.identified.zeta_on,
        ident_zeta_off: s.identified.zeta_off,
        ident_zeta_eq: s.identified.zeta_eq,
        ident_f_on_sd_hz: s.identified.f_on_sd_hz,
        ident_f_off_sd_hz: s.identified.f_off_sd_hz,
        ident_sigma_sd: s.identified.sigma_sd,
        ident_switch_offset_s: s.identified.switch_offset_s,
        coil_temperature_c: s.thermal.temperature_c,
        coil_power_w: s.thermal.power_w,
        ident_samples: s.identified.samples,
        ident_decays: s.identified.decays,
        ident_flags: s.identified.flags,
        thermal_state: s.thermal.state,
        ident_refused: s.identified.refused,
        sensor_health: rig_protocol::sensor_health::pack(s.sensors[0], s.sensors[1]),
        wait_fallbacks: timing.wait_fallbacks,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rig_protocol::{CoilState, CommandReason, Stage, read_text};

    use crate::config::Config;
    use crate::{Operator, Outcome, Pipeline, SampleIn};

    #[test]
    fn the_payloads_carry_the_shells_timing_and_the_pipelines_results() {
        let mut pipe = Pipeline::new(Config::default());
        let mut out = Outcome::default();
        pipe.operator(Operator::Arm, &mut out).unwrap();
        // "armed", then the stage change "idle -> armed".
        let ev = event(&out.events()[1], 99);
        assert_eq!(ev.mono_ns, 99);
        assert!(read_text(&ev.text).starts_with("idle -> armed"));
        assert_eq!(
            (ev.stage_from, ev.stage_to),
            (Stage::Idle as u32, Stage::Armed as u32)
        );
        pipe.process(
            &SampleIn {
                seq: 5,
                t_ns: 500,
                ..Default::default()
            },
            &mut out,
        );
        let c = command(&out.command, 1234);
        assert_eq!(
            (c.publish_mono_ns, c.answers_seq, c.sample_t_ns),
            (1234, 5, 500)
        );
        assert_eq!(c.state, CoilState::On as u32);
        assert_eq!(c.level, 1.0);
        assert_eq!(c.reason, CommandReason::Hold as u32);
        assert_eq!(c.version, PROTOCOL_VERSION);
        let t = telemetry(&out.report, 40, 7000);
        assert_eq!(
            (t.compute_ns, t.sample_age_ns, t.seq, t.t_ns),
            (40, 7000, 5, 500)
        );
        assert_eq!((t.coil_level, t.stage), (1.0, Stage::Armed as u32));
        let st = status(
            &pipe.status(),
            &StatusTiming {
                uptime_s: 2.5,
                sample_rate_hz: 9999.0,
                compute_p99_ns: 80,
                compute_max_ns: 900,
                realtime: 3,
                wait_fallbacks: 17,
            },
        );
        assert_eq!((st.uptime_s, st.sample_rate_hz), (2.5, 9999.0));
        assert_eq!(st.wait_fallbacks, 17);
        assert_eq!(
            (st.compute_p99_ns, st.compute_max_ns, st.realtime),
            (80, 900, 3)
        );
        assert_eq!((st.last_seq, st.samples, st.events), (5, 1, 2));
        assert_eq!((st.armed, st.samples_flowing), (1, 1));
    }
}
