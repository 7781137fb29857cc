//! How long the model studies take: a 4 × 100-point shock sweep (figs 3.6-3.8) and one
//! residual point. Sequential here (plant-sim sweep also spreads the rows over the cores).

use criterion::{Criterion, criterion_group, criterion_main};
use rig_model::studies::{self, Damping, Model};
use std::hint::black_box;

fn shock_sweep(c: &mut Criterion) {
    let mut g = c.benchmark_group("studies");
    g.sample_size(10);
    g.bench_function("shock_sweep_4x100_points", |b| {
        b.iter(|| {
            for tau_hat in [0.25, 0.5, 1.0, 2.0] {
                for i in 0..100 {
                    let sigma = i as f64 * 0.0099;
                    black_box(studies::shock_point(
                        Model::Simple,
                        sigma,
                        tau_hat,
                        0.0,
                        0.0,
                        0.0,
                        Damping::Fixed(0.0),
                    ));
                }
            }
        })
    });
    g.bench_function("residual_point", |b| {
        b.iter(|| black_box(studies::residual_point(Model::Simple, 0.5, 0.0, 0.0)))
    });
    g.finish();
}

criterion_group!(benches, shock_sweep);
criterion_main!(benches);
