//! rigctl as a library: the control client, the live monitor, recording to MCAP, export,
//! plots and analysis of recordings.

pub mod analyze;
pub mod ctl;
pub mod doctor;
pub mod export;
pub mod lab;
pub mod mcapfmt;
pub mod monitor;
pub mod plot;
pub mod qualify;
pub mod record;
pub mod replay;
pub mod serve;
pub mod trigger;

use rig_protocol::{
    CoilState, FaultCode, Mode, RigStatus, SensorHealth, Stage, ident_flags, sensor_health,
};
use rig_runtime::realtime::flags as rt;
use serde_json::{Value, json};

fn name<T: Copy>(v: Option<T>, f: fn(T) -> &'static str) -> &'static str {
    v.map_or("?", f)
}

/// rigd's status as readable lines.
pub fn status_text(rig: &str, s: &RigStatus) -> String {
    let stage = name(Stage::from_u32(s.stage), Stage::as_str);
    let mode = name(Mode::from_u32(s.mode), Mode::as_str);
    let coil = name(CoilState::from_u32(s.coil_state), CoilState::as_str);
    let fault = name(FaultCode::from_u32(s.fault), FaultCode::as_str);
    let (base, mass) = sensors(s);
    let margin = if s.delay_limit_s > 0.0 && s.delay_limit_s.is_finite() {
        format!("{:.0} % of", 100.0 * s.actuation_delay_s / s.delay_limit_s)
    } else {
        "no limit for".into()
    };
    format!(
        "rig {rig}: stage {stage}, mode {mode}, armed {}, coils {coil}, fault {fault}\n\
         samples {} ({:.1} Hz){}, lost {}, rejected {}, switches {}, events {}\n\
         sensors: base {base}, mass {mass}\n\
         σ {:.3}, ζ_eq theory {:.3}, live {:.3}\n\
         actuation delay in use {:.2} ms ({margin} the stability limit {:.2} ms), measured from the coil read-back {:.2} ms\n\
         coil temperature {}, {:.2} W per coil\n\
         compute p99 {:.2} µs, max {:.2} µs, uptime {:.1} s\n\
         control thread: {}{}\n",
        if s.armed != 0 { "yes" } else { "no" },
        s.samples,
        s.sample_rate_hz,
        if s.samples_flowing != 0 {
            ""
        } else {
            ", NOT FLOWING"
        },
        s.lost_samples,
        s.rejected_samples,
        s.switch_count,
        s.events,
        s.sigma,
        s.zeta_eq_theory,
        s.zeta_eq_live,
        s.actuation_delay_s * 1e3,
        s.delay_limit_s * 1e3,
        s.measured_delay_s * 1e3,
        thermal_text(s.coil_temperature_c, s.thermal_state),
        s.coil_power_w,
        s.compute_p99_ns as f64 / 1e3,
        s.compute_max_ns as f64 / 1e3,
        s.uptime_s,
        realtime_text(s.realtime),
        if s.wait_fallbacks > 0 {
            format!(
                "; the anticipating wait fell back to the event wake-up {} times",
                s.wait_fallbacks
            )
        } else {
            String::new()
        }
    ) + &identified_text(s)
}

/// Each channel's health by name, (base, mass).
fn sensors(s: &RigStatus) -> (&'static str, &'static str) {
    let (base, mass) = sensor_health::unpack(s.sensor_health);
    (
        name(base, SensorHealth::as_str),
        name(mass, SensorHealth::as_str),
    )
}

fn sensors_json(s: &RigStatus) -> Value {
    let (base, mass) = sensors(s);
    json!({ "base": base, "mass": mass })
}

/// The online identification's line (and the mismatch), empty until a decay was fitted.
fn identified_text(s: &RigStatus) -> String {
    let refused = if s.ident_refused > 0 {
        format!(
            "identification refused {} decay(s) as not physical (forced motion, not a free decay)\n",
            s.ident_refused
        )
    } else {
        String::new()
    };
    if s.ident_decays == 0 {
        return "identified: not yet (after the first residual decay)\n".to_string() + &refused;
    }
    let mut t = format!(
        "identified ({} decay(s), {} samples): f_on {:.2} ± {:.2} Hz, f_off {:.2} ± {:.2} Hz, \
         σ {:.3} ± {:.3}, ζ on {:.3} off {:.3}, ζ_eq {:.3}; coils switch {:+.2} ms from the delay in use\n",
        s.ident_decays,
        s.ident_samples,
        s.ident_f_on_hz,
        s.ident_f_on_sd_hz,
        s.ident_f_off_hz,
        s.ident_f_off_sd_hz,
        s.ident_sigma,
        s.ident_sigma_sd,
        s.ident_zeta_on,
        s.ident_zeta_off,
        s.ident_zeta_eq,
        s.ident_switch_offset_s * 1e3,
    );
    if s.ident_flags & ident_flags::MODEL_MISMATCH != 0 {
        t += &format!(
            "MODEL MISMATCH: the rig is not the configured one (σ {:.3} configured); the \
             suggested [rig] settings are in the model-mismatch event (rigctl events --alarms)\n",
            s.sigma
        );
    }
    t + &refused
}

/// The thermal guard's state (`RigStatus.thermal_state`) in a word.
pub fn thermal_state_name(state: u32) -> &'static str {
    match state {
        0 => "normal",
        1 => "warning",
        2 => "maximum",
        _ => "?",
    }
}

/// The coils' modelled temperature with what the guard makes of it, for people.
pub fn thermal_text(temperature_c: f64, state: u32) -> String {
    let what = match state {
        0 => "",
        1 => " (above the warning)",
        2 => {
            " (past the maximum: thermal fault, coils off until cooled below the warning and reset)"
        }
        _ => " (unknown thermal state)",
    };
    format!("{temperature_c:.1} °C{what}")
}

fn realtime_text(bits: u32) -> String {
    if bits == 0 {
        "real-time state not reported (an older rigd)".into()
    } else {
        rig_runtime::realtime::describe(bits)
    }
}

/// rigd's status as JSON.
pub fn status_json(rig: &str, s: &RigStatus) -> Value {
    let mut v = status_json_core(rig, s);
    v["sensors"] = sensors_json(s);
    v["wait_fallbacks"] = s.wait_fallbacks.into();
    v
}

fn status_json_core(rig: &str, s: &RigStatus) -> Value {
    json!({
        "rig": rig,
        "stage": name(Stage::from_u32(s.stage), Stage::as_str),
        "mode": name(Mode::from_u32(s.mode), Mode::as_str),
        "armed": s.armed != 0,
        "coil": name(CoilState::from_u32(s.coil_state), CoilState::as_str),
        "fault": name(FaultCode::from_u32(s.fault), FaultCode::as_str),
        "samples_flowing": s.samples_flowing != 0,
        "last_seq": s.last_seq,
        "samples": s.samples,
        "lost_samples": s.lost_samples,
        "rejected_samples": s.rejected_samples,
        "switch_count": s.switch_count,
        "events": s.events,
        "sample_rate_hz": s.sample_rate_hz,
        "sigma": s.sigma,
        "zeta_eq_theory": s.zeta_eq_theory,
        "zeta_eq_live": s.zeta_eq_live,
        "actuation_delay_s": s.actuation_delay_s,
        "delay_limit_s": s.delay_limit_s,
        "measured_delay_s": s.measured_delay_s,
        "thermal": {
            "temperature_c": s.coil_temperature_c,
            "power_w": s.coil_power_w,
            "state": thermal_state_name(s.thermal_state),
        },
        "compute_p99_ns": s.compute_p99_ns,
        "compute_max_ns": s.compute_max_ns,
        "uptime_s": s.uptime_s,
        "ident_refused": s.ident_refused,
        "identified": if s.ident_decays == 0 { Value::Null } else { json!({
            "f_on_hz": s.ident_f_on_hz,
            "f_off_hz": s.ident_f_off_hz,
            "sigma": s.ident_sigma,
            "zeta_on": s.ident_zeta_on,
            "zeta_off": s.ident_zeta_off,
            "zeta_eq": s.ident_zeta_eq,
            "f_on_sd_hz": s.ident_f_on_sd_hz,
            "f_off_sd_hz": s.ident_f_off_sd_hz,
            "sigma_sd": s.ident_sigma_sd,
            "switch_offset_s": s.ident_switch_offset_s,
            "samples": s.ident_samples,
            "decays": s.ident_decays,
            "model_mismatch": s.ident_flags & ident_flags::MODEL_MISMATCH != 0,
            "last_fit_failed": s.ident_flags & ident_flags::LAST_FIT_FAILED != 0,
        })},
        "realtime": {
            "fifo": s.realtime & rt::FIFO != 0,
            "memory_locked": s.realtime & rt::MEMORY_LOCKED != 0,
            "pinned": s.realtime & rt::PINNED != 0,
            "refused": s.realtime & rt::REFUSED != 0,
            "fifo_skipped_throttling": s.realtime & rt::FIFO_SKIPPED_THROTTLING != 0,
            "off": s.realtime & rt::OFF != 0,
            "cpu_latency_held": s.realtime & rt::CPU_LATENCY_HELD != 0,
            "text": realtime_text(s.realtime),
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_status_says_the_coil_temperature_and_the_guards_state() {
        let s = RigStatus {
            coil_temperature_c: 106.04,
            coil_power_w: 17.22,
            thermal_state: 2,
            fault: FaultCode::Thermal as u32,
            ..RigStatus::default()
        };
        let text = status_text("bench", &s);
        assert!(text.contains("fault thermal"), "{text}");
        assert!(
            text.contains(
                "coil temperature 106.0 °C (past the maximum: thermal fault, coils off until cooled below the warning and reset), 17.22 W per coil"
            ),
            "{text}"
        );
        let j = status_json("bench", &s);
        assert_eq!(j["thermal"]["state"], "maximum");
        assert_eq!(j["thermal"]["temperature_c"], 106.04);
        assert_eq!(j["fault"], "thermal");
        assert_eq!(thermal_text(70.94, 0), "70.9 °C");
        assert_eq!(thermal_state_name(1), "warning");
    }
}
