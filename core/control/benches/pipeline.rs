//! Time per sample of the controller pipeline (criterion). Samples of a real shock and its
//! residual vibration are recorded first, then replayed through the pipeline.

use criterion::{Criterion, criterion_group, criterion_main};
use rig_control::config::{Compensation, Config};
use rig_control::{Operator, Outcome, Pipeline, SampleIn};
use rig_model::{Plant, Preset, Pulse};
use std::hint::black_box;

fn samples() -> Vec<SampleIn> {
    let rig = Preset::Nylon12V.params();
    let pulse = Pulse::VersedSine {
        amplitude_m: 0.5e-3,
        tau_s: 0.44 * rig.period_on(),
    };
    let mut plant = Plant::new(rig, pulse, 0.05, 1.0);
    (0..10_000u64)
        .map(|i| {
            let t = i as f64 * 1e-4;
            plant.advance_to(t);
            let o = plant.observe();
            SampleIn {
                seq: i,
                t_ns: (t * 1e9) as u64,
                base_accel_mps2: o.base.accel_mps2,
                mass_accel_mps2: o.vdd,
                flags: 0,
            }
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let s = samples();
    for (name, predictive) in [
        ("pipeline_per_sample", false),
        ("pipeline_per_sample_predictive_10ms", true),
    ] {
        let mut cfg = Config::default();
        if predictive {
            cfg.delay.actuation_delay_s = 0.01;
            cfg.delay.compensation = Compensation::Predictive;
        }
        c.bench_function(name, |b| {
            let mut pipe = Pipeline::new(cfg.clone());
            let mut out = Outcome::default();
            pipe.operator(Operator::Arm, &mut out).unwrap();
            let mut i = 0usize;
            let mut seq = 0u64;
            b.iter(|| {
                let mut x = s[i % s.len()];
                x.seq = seq;
                x.t_ns = seq * 100_000;
                pipe.process(black_box(&x), &mut out);
                i += 1;
                seq += 1;
                black_box(out.command.level())
            })
        });
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
