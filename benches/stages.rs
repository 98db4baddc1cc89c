//! Stages of the localization loop that exist so far: the covariance prediction of one
//! observation (Algorithm 3 + Eq. 1) and the fusion of N readings (information form).
//!
//! `cargo bench -p breadcrumb-benches --bench stages`

use std::hint::black_box;

use breadcrumb_fusion::{Reading, fuse};
use breadcrumb_noise::{
    DEFAULT_ALPHA_M, DEFAULT_MARKER_SIDE_M, DEFAULT_PIXEL_NOISE_PX, NoiseModel, certainty,
};
use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use nalgebra::{Matrix3, Vector3};

fn covariance_prediction(c: &mut Criterion) {
    let model = NoiseModel::first_principles(443.19, DEFAULT_MARKER_SIDE_M, DEFAULT_PIXEL_NOISE_PX)
        .expect("valid parameters");
    let p = Vector3::new(0.4, -0.3, 1.0);
    c.bench_function("covariance_prediction", |b| {
        b.iter(|| {
            let pred = model.covariance(black_box(&p)).expect("in domain");
            black_box(certainty(pred.lambda_max_m2, DEFAULT_ALPHA_M))
        });
    });
}

fn fusion(c: &mut Criterion) {
    let mut group = c.benchmark_group("fusion");
    for n in [2_usize, 4, 8, 16, 32] {
        let readings: Vec<Reading> = (0..n)
            .map(|i| {
                let t = i as f64;
                let a = Matrix3::new(1.0, 0.1 * t, 0.0, 0.0, 1.0, 0.2, 0.05 * t, 0.0, 1.0);
                Reading {
                    position_m: Vector3::new(t * 0.01, 0.0, 1.0),
                    covariance_m2: a * a.transpose() * 1e-5,
                }
            })
            .collect();
        group.bench_with_input(BenchmarkId::from_parameter(n), &readings, |b, r| {
            b.iter(|| black_box(fuse(black_box(r)).expect("valid readings")));
        });
    }
    group.finish();
}

criterion_group!(benches, covariance_prediction, fusion);
criterion_main!(benches);
