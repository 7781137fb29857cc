//! One sample-rate step (10 kHz) of the exact plant and the observation a simulator takes
//! after it, in the states a study meets: the simple model at rest, during a pulse, during
//! the RL coil's transient, and the compound model in free vibration with its masses
//! apart. Each iteration is one step; the state restarts from a clone where the case would
//! leave the state it measures.

use criterion::{Criterion, criterion_group, criterion_main};
use rig_model::{Plant, Preset, Pulse};
use std::hint::black_box;

/// The sample step, s (10 kHz).
const DT: f64 = 1e-4;

/// Steps `start` by [`DT`] per iteration for `span` steps, then starts over from it;
/// every `toggle` steps (if given) the coil drive changes at the current time.
fn steps(c: &mut Criterion, name: &str, start: Plant, span: u64, toggle: Option<u64>) {
    c.bench_function(name, |b| {
        let mut plant = start.clone();
        let (t0, mut n, mut level) = (start.time(), 0u64, 1.0);
        b.iter(|| {
            n += 1;
            if n > span {
                plant = start.clone();
                n = 1;
            }
            if let Some(k) = toggle
                && n % k == 0
            {
                level = 1.0 - level;
                let t = plant.time();
                plant.schedule().at(t, level);
            }
            plant.advance_to(t0 + n as f64 * DT);
            black_box(plant.observe())
        })
    });
}

fn plant_step(c: &mut Criterion) {
    let rig = Preset::Nylon12V.params();
    // At rest, coils on.
    steps(
        c,
        "plant_step/simple_at_rest",
        Plant::new(rig, Pulse::None, 0.2, 1.0),
        10_000,
        None,
    );
    // A 25 ms versed sine (τ/T 0.44, the demo's), the whole pulse, again and again.
    let pulse = Pulse::VersedSine {
        amplitude_m: 1e-3,
        tau_s: 0.025,
    };
    steps(
        c,
        "plant_step/simple_during_pulse",
        Plant::new(rig, pulse, 0.0, 1.0),
        250,
        None,
    );
    // Free vibration with the drive switched every 0.5 ms: the RL coil's current (L/R =
    // 0.135 ms) is always settling.
    let mut moving = Plant::new(rig, Pulse::None, 0.2, 1.0);
    moving.set_state(1e-3, 0.0);
    steps(
        c,
        "plant_step/simple_coil_transient",
        moving,
        10_000,
        Some(5),
    );
    // The compound model (Ω = 3), coils off: primary and secondary masses apart.
    let compound = rig.with_compound_omega(3.0, 0.05);
    let mut apart = Plant::new(compound, Pulse::None, 0.2, 0.0);
    apart.set_state(1e-3, 0.0);
    steps(c, "plant_step/compound_apart", apart, 10_000, None);
}

criterion_group!(benches, plant_step);
criterion_main!(benches);
