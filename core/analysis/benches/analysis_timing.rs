//! Prints the run time of the heavier analyses on rig-sized records.
//! Run with `cargo bench -p rig-analysis`.

use std::f64::consts::PI;
use std::hint::black_box;
use std::time::Instant;

use rig_analysis::{
    DecayOptions, SrsOptions, SrsResponse, WelchOptions, frf_estimate, log_decrement,
    log_frequencies, shock_response_spectrum,
};

fn time<T>(label: &str, runs: u32, mut f: impl FnMut() -> T) {
    black_box(f());
    let start = Instant::now();
    for _ in 0..runs {
        black_box(f());
    }
    let per_run = start.elapsed() / runs;
    println!("{label:<60} {:>10.3} ms", per_run.as_secs_f64() * 1e3);
}

fn main() {
    let dt = 1e-4;
    let n = 100_000; // 10 s at 10 kHz
    // Half-sine shock followed by a decaying rig response and a little noise.
    let mut state: u64 = 1;
    let record: Vec<f64> = (0..n)
        .map(|k| {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let noise = (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
            let t = k as f64 * dt;
            let pulse = if t < 0.025 {
                (PI * t / 0.025).sin()
            } else {
                0.0
            };
            pulse + (-t).exp() * (2.0 * PI * 17.75 * t).sin() + 0.01 * noise
        })
        .collect();
    let freqs = log_frequencies(1.0, 1000.0, 10.0).unwrap();
    for response in [
        SrsResponse::AbsoluteAcceleration,
        SrsResponse::RelativeDisplacement,
    ] {
        let options = SrsOptions {
            response,
            ..SrsOptions::default()
        };
        time(
            &format!("SRS {response:?}, {} freqs, 10 s at 10 kHz", freqs.len()),
            5,
            || shock_response_spectrum(&record, dt, &freqs, &options).unwrap(),
        );
    }
    let mass: Vec<f64> = record.iter().rev().copied().collect();
    time("Welch H1/H2/coherence, nperseg 16384, 10 s", 5, || {
        frf_estimate(&record, &mass, dt, &WelchOptions::with_nperseg(16384)).unwrap()
    });
    time("log decrement, 10 s", 5, || {
        log_decrement(&record, dt, &DecayOptions::default()).unwrap()
    });
}
