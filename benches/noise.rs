//! The noise simulator: `breadcrumb simulate-noise`'s work for N samples at one position
//! (target: 4000 samples in under a second on this 2-core machine).
//!
//! `cargo bench -p breadcrumb-benches --bench noise`

use std::hint::black_box;
use std::time::Duration;

use breadcrumb_camera_model::Camera;
use breadcrumb_noise::{DEFAULT_MARKER_SIDE_M, DEFAULT_PIXEL_NOISE_PX};
use breadcrumb_noise_calibration::Simulator;
use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use nalgebra::Vector3;

fn simulate_noise(c: &mut Criterion) {
    let sim = Simulator::new(
        Camera::default_camera(),
        DEFAULT_MARKER_SIDE_M,
        DEFAULT_PIXEL_NOISE_PX,
    )
    .expect("valid parameters");
    let p = Vector3::new(0.3, -0.2, 1.0);
    let mut group = c.benchmark_group("simulate_noise");
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(5));
    for samples in [1000_usize, 4000] {
        group.bench_with_input(BenchmarkId::from_parameter(samples), &samples, |b, &n| {
            b.iter(|| black_box(sim.simulate(black_box(&p), 0.0, n, 1, 0).expect("in view")));
        });
    }
    group.finish();
}

criterion_group!(benches, simulate_noise);
criterion_main!(benches);
