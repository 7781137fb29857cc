//! rigd's configuration: arbitrary TOML text, arbitrary structured configs (`arbitrary`
//! derive) and run-time changes (`rigctl set`) through parsing and validation. An accepted
//! configuration lies inside every range its refusals document, sets each run-time key to
//! its own value, and its `rigd --print-config` text (`Config::to_toml`) parses back to the
//! same configuration. (Building a pipeline from it, ~0.3 s for the delay-limit study, is
//! left to the pipeline targets.)
#![no_main]

use arbitrary::{Arbitrary, Unstructured};
use libfuzzer_sys::fuzz_target;
use rig_control::Config;
use rig_control::config::RUNTIME_KEYS;
use rig_model::sensor::Calibration;

#[derive(Debug, Arbitrary)]
enum Input<'a> {
    Toml(&'a str),
    Structured(Config),
    /// Run-time changes from the default: (index into RUNTIME_KEYS, value).
    Changes(Vec<(u8, f64)>),
}

/// `lo <= v <= hi` (and so not NaN).
fn within(key: &str, v: f64, lo: f64, hi: f64) {
    assert!(
        v >= lo && v <= hi,
        "{key} = {v} accepted outside [{lo}, {hi}]"
    );
}

fn positive(key: &str, v: f64) {
    assert!(v > 0.0 && v.is_finite(), "{key} = {v} accepted, not > 0");
}

fn calibration(name: &str, c: &Calibration) {
    positive(
        &format!("{name}.sensitivity_mv_per_g"),
        c.sensitivity_mv_per_g,
    );
    positive(&format!("{name}.gain"), c.gain);
    assert!(
        (8..=31).contains(&c.adc_bits),
        "{name}.adc_bits {}",
        c.adc_bits
    );
    assert!(c.adc_vref_v > 0.0 && c.adc_vref_v <= 100.0, "{name} {c:?}");
    assert!(c.offset_v.abs() < c.adc_vref_v, "{name}.offset_v {c:?}");
}

/// The ranges as the refusals (and `rigd --help`) state them.
fn documented_ranges(c: &Config) {
    let r = &c.rig;
    within("rig.mass_kg", r.mass_kg, 1e-4, 1e3);
    within("rig.k_on_npm", r.k_on_npm, 1e-3, 1e9);
    assert!(r.k_off_npm > 0.0 && r.k_off_npm <= r.k_on_npm, "{r:?}");
    within("rig.zeta_on", r.zeta_on, 0.0, 0.7);
    within("rig.zeta_off", r.zeta_off, 0.0, 0.7);
    calibration("calibration_mass", &c.calibration_mass);
    calibration("calibration_base", &c.calibration_base);
    let k = &c.conditioning;
    within("zero_window_s", k.zero_window_s, 0.001, 10.0);
    within("max_abs_accel_mps2", k.max_abs_accel_mps2, 1.0, 1e5);
    assert!(k.base_offset_mps2.is_finite() && k.mass_offset_mps2.is_finite());
    assert!((1..=100_000).contains(&k.max_invalid_run), "{k:?}");
    let e = &c.estimator;
    within("highpass_hz", e.highpass_hz, 0.01, 5.0);
    within("accel_noise_mps2", e.accel_noise_mps2, 1e-6, 100.0);
    within("model_noise_mps2", e.model_noise_mps2, 1e-6, 1000.0);
    let s = &c.shock;
    within("onset_threshold_mps2", s.onset_threshold_mps2, 0.01, 1e4);
    within("onset_delay_s", s.onset_delay_s, 0.0, 1.0);
    within("end_delay_s", s.end_delay_s, 0.0, 1.0);
    within("end_fraction", s.end_fraction, 0.001, 0.9);
    within("shock.max_duration_s", s.max_duration_s, 0.001, 10.0);
    within("minima_hysteresis_mps2", s.minima_hysteresis_mps2, 0.0, 100.0);
    let q = &c.residual;
    within("hysteresis", q.hysteresis, 0.0, 0.5);
    within("min_dwell_s", q.min_dwell_s, 0.0, 0.1);
    within("start_amplitude_m", q.start_amplitude_m, 1e-9, 0.1);
    within("stop_amplitude_m", q.stop_amplitude_m, 0.0, 0.1);
    assert!(q.stop_amplitude_m < q.start_amplitude_m, "{q:?}");
    within("stop_hold_s", q.stop_hold_s, 0.0, 10.0);
    within("residual.max_duration_s", q.max_duration_s, 0.01, 3600.0);
    within("noise_stop_factor", q.noise_stop_factor, 0.0, 20.0);
    within(
        "noise_hysteresis_factor",
        q.noise_hysteresis_factor,
        0.0,
        20.0,
    );
    within("actuation_delay_s", c.delay.actuation_delay_s, 0.0, 0.1);
    let m = &c.monitor;
    assert!((1..=100).contains(&m.growth_half_cycles), "{m:?}");
    within("growth_ratio", m.growth_ratio, 1.0, 10.0);
    assert!((4..=1000).contains(&m.max_switches_per_period), "{m:?}");
    within("max_displacement_m", m.max_displacement_m, 1e-6, 1.0);
    within("model_margin", m.model_margin, 0.005, 1.0);
    let k = &c.coil;
    within("supply_v", k.supply_v, 0.1, 24.0);
    within("resistance_ohm", k.resistance_ohm, 0.1, 1e4);
    within("thermal_resistance_k_per_w", k.thermal_resistance_k_per_w, 0.01, 1000.0);
    within("thermal_time_constant_s", k.thermal_time_constant_s, 0.1, 1e5);
    within("ambient_c", k.ambient_c, -40.0, 60.0);
    within("max_temperature_c", k.max_temperature_c, 0.0, 200.0);
    assert!(k.ambient_c < k.warn_temperature_c && k.warn_temperature_c < k.max_temperature_c, "{k:?}");
    assert!((1..=60_000).contains(&c.safety.sample_timeout_ms));
    within("rearm_after_s", c.control.rearm_after_s, 0.0, 3600.0);
    let t = &c.timing;
    within("rate_hz", t.rate_hz, 100.0, 100_000.0);
    assert!(
        (-1..=1023).contains(&t.cpu)
            && (0..=99).contains(&t.fifo_priority)
            && (-1..=100_000).contains(&t.cpu_latency_us),
        "{t:?}"
    );
}

fn check_accepted(c: &Config) {
    documented_ranges(c);
    let printed = c.to_toml();
    let back = Config::from_toml(&printed)
        .unwrap_or_else(|e| panic!("--print-config does not parse back: {e}\n{printed}"));
    assert_eq!(
        &back, c,
        "--print-config changed the configuration:\n{printed}"
    );
    for key in RUNTIME_KEYS.iter().map(|k| k.key) {
        let v = c.get(key).expect("a run-time key has a value");
        assert_eq!(c.with(key, v).as_ref(), Ok(c), "{key} = {v} set to itself");
    }
}

fuzz_target!(|data: &[u8]| {
    let Ok(input) = Input::arbitrary_take_rest(Unstructured::new(data)) else {
        return;
    };
    match input {
        Input::Toml(text) => {
            if let Ok(c) = Config::from_toml(text) {
                check_accepted(&c);
            }
        }
        Input::Structured(c) => {
            if c.validate().is_ok() {
                check_accepted(&c);
            }
        }
        Input::Changes(changes) => {
            let mut c = Config::default();
            for (i, v) in changes {
                let key = RUNTIME_KEYS[i as usize % RUNTIME_KEYS.len()].key;
                if let Ok(next) = c.with(key, v) {
                    c = next;
                    check_accepted(&c);
                }
            }
        }
    }
});
