//! AprilTag detection of a 1440 x 1080 rendered frame with 1, 2 and 4 markers in view, on 1 and
//! 2 threads (full resolution, the detector service's defaults).
//!
//! `cargo bench -p breadcrumb-benches --bench detection`

use std::hint::black_box;
use std::time::Duration;

use breadcrumb_benches::frames::frame_with_markers;
use breadcrumb_detector::{DetectorConfig, MarkerDetector};
use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};

fn detection(c: &mut Criterion) {
    let mut group = c.benchmark_group("detection_1440x1080");
    for markers in [1u32, 2, 4] {
        let (frame, w, h) = frame_with_markers(markers);
        for threads in [1u8, 2] {
            let mut detector = MarkerDetector::new(&DetectorConfig {
                threads,
                ..DetectorConfig::default()
            })
            .expect("detector");
            let found = detector.detect(&frame, w, h, w).expect("detects").len();
            assert_eq!(found, markers as usize, "every marker in view is found");
            group.bench_with_input(
                BenchmarkId::new(format!("{threads}_threads"), markers),
                &markers,
                |b, _| {
                    b.iter(|| {
                        black_box(
                            detector
                                .detect(black_box(&frame), w, h, w)
                                .expect("detects"),
                        )
                    })
                },
            );
        }
    }
    group.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20).measurement_time(Duration::from_secs(4));
    targets = detection
}
criterion_main!(benches);
