//! Stages of the localization loop that exist so far: undistortion + PnP of one marker's
//! corners, the covariance prediction of one observation (Algorithm 3 + Eq. 1; the shipped
//! calibration and the first-principles model) and the fusion of N readings (information form).
//!
//! `cargo bench -p breadcrumb-benches --bench stages`

use std::hint::black_box;

use breadcrumb_camera_model::Camera;
use breadcrumb_fusion::{Reading, fuse};
use breadcrumb_noise::{
    Calibration, DEFAULT_ALPHA_M, DEFAULT_MARKER_SIDE_M, DEFAULT_PIXEL_NOISE_PX, NoiseModel,
    certainty,
};
use breadcrumb_noise_calibration::Simulator;
use breadcrumb_noise_calibration::cv::{CvCamera, SquareSolver};
use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use nalgebra::{Matrix3, Vector3};

fn undistort_pnp(c: &mut Criterion) {
    let camera = Camera::default_camera();
    let sim = Simulator::new(
        camera.clone(),
        DEFAULT_MARKER_SIDE_M,
        DEFAULT_PIXEL_NOISE_PX,
    )
    .expect("valid parameters");
    let p = Vector3::new(0.4, -0.3, 1.0);
    let corners = sim
        .corners(&p, 0.3)
        .map(|x| camera.project(&x).expect("in front"));
    let cv = CvCamera::new(&camera).expect("OpenCV matrices");
    let mut solver = SquareSolver::new(DEFAULT_MARKER_SIDE_M).expect("OpenCV matrices");
    c.bench_function("undistort_pnp", |b| {
        b.iter(|| black_box(solver.solve(&cv, black_box(&corners)).expect("OpenCV runs")));
    });
}

fn covariance_prediction(c: &mut Criterion) {
    let mut group = c.benchmark_group("covariance_prediction");
    let p = Vector3::new(0.4, -0.3, 1.0);
    let calibrated = NoiseModel::new(Calibration::shipped().predictor());
    group.bench_function("calibrated", |b| {
        b.iter(|| {
            let pred = calibrated.covariance(black_box(&p)).expect("in domain");
            black_box(certainty(pred.lambda_max_m2, DEFAULT_ALPHA_M))
        });
    });
    let analytic =
        NoiseModel::first_principles(443.19, DEFAULT_MARKER_SIDE_M, DEFAULT_PIXEL_NOISE_PX)
            .expect("valid parameters");
    group.bench_function("first_principles", |b| {
        b.iter(|| {
            let pred = analytic.covariance(black_box(&p)).expect("in domain");
            black_box(certainty(pred.lambda_max_m2, DEFAULT_ALPHA_M))
        });
    });
    group.finish();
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

criterion_group!(benches, undistort_pnp, covariance_prediction, fusion);
criterion_main!(benches);
