//! AprilTag detection of a 1440 x 1080 rendered frame with 1, 2 and 4 markers in view, on 1 and
//! 2 threads (full resolution, the detector service's defaults): the full-frame pass, and the
//! tracking detector's pass over windows around the tags it saw last.
//!
//! `cargo bench -p breadcrumb-benches --bench detection`

use std::hint::black_box;
use std::time::Duration;

use breadcrumb_benches::frames::frame_with_markers;
use breadcrumb_detector::{DetectorConfig, MarkerDetector, Pass, TrackingConfig, TrackingDetector};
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
    // The windows pass of the tracking detector (the detector service's default between its
    // full passes): the same frame, every tag already tracked; with 2 threads the windows are
    // searched two at a time.
    let mut group = c.benchmark_group("detection_windows_1440x1080");
    for markers in [1u32, 2, 4] {
        let (frame, w, h) = frame_with_markers(markers);
        for threads in [1u8, 2] {
            let mut tracker = windows_only(threads);
            let first = tracker.detect(&frame, w, h, w).expect("detects");
            assert_eq!(first.tags.len(), markers as usize);
            group.bench_with_input(
                BenchmarkId::new(format!("{threads}_threads"), markers),
                &markers,
                |b, _| {
                    b.iter(|| {
                        let d = tracker.detect(black_box(&frame), w, h, w).expect("detects");
                        assert_eq!(d.pass, Pass::Windows);
                        black_box(d)
                    })
                },
            );
        }
    }
    group.finish();
}

/// A tracking detector that never makes a periodic full pass.
fn windows_only(threads: u8) -> TrackingDetector {
    TrackingDetector::new(
        &DetectorConfig {
            threads,
            ..DetectorConfig::default()
        },
        TrackingConfig {
            full_frame_every: u32::MAX,
            ..TrackingConfig::default()
        },
    )
    .expect("tracker")
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20).measurement_time(Duration::from_secs(4));
    targets = detection
}
criterion_main!(benches);
