//! Arbitrary text for plant-sim's `--pulse csv:FILE` (`scenario::parse_pulse_csv`). Input:
//! a byte choosing the `--amp` scale, then the text. An accepted pulse is finite
//! everywhere: its peaks, and the base motion at every tabulated time and past the end.
#![no_main]

use libfuzzer_sys::fuzz_target;
use plant_sim::scenario::parse_pulse_csv;

const SCALES: [f64; 4] = [1.0, -1.0, 1e-3, 1e3];

fuzz_target!(|data: &[u8]| {
    let Some((&pick, text)) = data.split_first() else {
        return;
    };
    let Ok(text) = std::str::from_utf8(text) else {
        return;
    };
    let scale = SCALES[usize::from(pick) % SCALES.len()];
    let Ok(pulse) = parse_pulse_csv(text, "fuzz.csv", scale) else {
        return;
    };
    let (peak_a, peak_d, end) = (pulse.peak_accel(), pulse.peak_disp(), pulse.end_s());
    assert!(
        peak_a.is_finite() && peak_d.is_finite(),
        "peaks {peak_a} {peak_d}"
    );
    assert!(end.is_finite() && end > 0.0, "end {end}");
    for i in 0..=64 {
        let t = end * f64::from(i) / 32.0;
        let m = pulse.at(t);
        assert!(
            m.disp_m.is_finite() && m.vel_mps.is_finite() && m.accel_mps2.is_finite(),
            "base motion at {t} s: {m:?}"
        );
    }
});
