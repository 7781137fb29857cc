//! One closed-loop sample of the studies (`plant-sim sweep closed-loop`, transmissibility):
//! the simulator's step (exact plant, accelerometers, summary) and the real controller
//! pipeline answering it, at 10 kHz. Each iteration is a whole 0.5 s run (5 000 samples);
//! the throughput is in samples, so criterion's "elem/s" is samples per second and the
//! time per sample is its inverse. In the model crate's `plant_step` is the plant alone.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use plant_sim::closed_loop::{self, Start};
use plant_sim::scenario::Scenario;
use rig_protocol::Mode;
use std::hint::black_box;

const RATE_HZ: f64 = 10_000.0;
const DURATION_S: f64 = 0.5;

fn case(
    c: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>,
    name: &str,
    sc: Scenario,
    mode: Mode,
) {
    let built = sc.build().expect("a valid scenario");
    let cfg = rig_control::config::Config::default();
    let start = Start {
        mode: Some(mode),
        arm: true,
    };
    c.bench_function(name, |b| {
        b.iter(|| {
            black_box(closed_loop::run(
                &built,
                RATE_HZ,
                DURATION_S,
                0.05,
                0.0,
                1,
                cfg.clone(),
                start,
            ))
        })
    });
}

fn closed_loop_sample(c: &mut Criterion) {
    let mut g = c.benchmark_group("closed_loop_sample");
    g.sample_size(10);
    g.throughput(Throughput::Elements((RATE_HZ * DURATION_S) as u64));
    let base = Scenario {
        duration_s: DURATION_S,
        onset_s: 0.05,
        ..Scenario::default()
    };
    // The closed-loop sweep's default: a tap on the mass, then the on-off law (the RL
    // coil switching every quarter cycle).
    let tap = Scenario {
        pulse: "impulse".into(),
        ..base.clone()
    };
    case(&mut g, "simple_tap_residual", tap.clone(), Mode::Residual);
    // No excitation: the loop at rest.
    let rest = Scenario {
        pulse: "none".into(),
        ..base.clone()
    };
    case(&mut g, "simple_at_rest", rest, Mode::Residual);
    // The base moving throughout (a 20 Hz dwell), combined strategy.
    let sine = Scenario {
        pulse: "sine".into(),
        freq_hz: Some(20.0),
        ramp_s: 0.05,
        ..base.clone()
    };
    case(&mut g, "simple_base_sine_combined", sine, Mode::Combined);
    // The compound model (Ω = 3) tapped.
    let compound = Scenario {
        model: "compound".into(),
        ..tap
    };
    case(&mut g, "compound_tap_residual", compound, Mode::Residual);
    g.finish();
}

criterion_group!(benches, closed_loop_sample);
criterion_main!(benches);
