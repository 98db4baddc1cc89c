//! The OpenCV source on a video file OpenCV wrote: every frame comes, in order, with
//! increasing stamps, on the capture thread; bad specs and a missing file are named.
#![allow(clippy::unwrap_used, missing_docs)]

use std::time::{Duration, Instant};

use breadcrumb_camera::{OpencvSource, VideoRecorder, driver_stamp_ns};

const W: u32 = 320;
const H: u32 = 240;

/// A frame whose left part is bright for `i` columns of 16: frames tell apart after JPEG.
fn frame(i: u32) -> Vec<u8> {
    (0..H)
        .flat_map(|_| (0..W).map(move |x| if x < 16 * (i + 1) { 220 } else { 30 }))
        .collect()
}

fn bright_columns(pixels: &[u8]) -> usize {
    pixels[W as usize * (H as usize / 2)..W as usize * (H as usize / 2 + 1)]
        .iter()
        .filter(|&&p| p > 128)
        .count()
}

#[test]
fn a_video_file_plays_every_frame_in_order_with_increasing_stamps() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("flight.avi");
    let mut writer = VideoRecorder::create(&path, W, H, 30.0).unwrap();
    let n = 12;
    for i in 0..n {
        writer.record(&frame(i), W, H, W as usize).unwrap();
    }
    assert_eq!(writer.recorded(), u64::from(n));
    drop(writer);

    let mut source = OpencvSource::open(path.to_str().unwrap(), W, H, 200.0).unwrap();
    let mut out = vec![0_u8; (W * H) as usize];
    let mut stamps = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(20);
    while Instant::now() < deadline {
        match source.poll() {
            Ok(true) => {
                stamps.push(source.read(&mut out).unwrap());
                // Frame i has 16 (i + 1) bright columns, give or take JPEG's edge.
                let i = stamps.len() - 1;
                let bright = bright_columns(&out);
                assert!(bright.abs_diff(16 * (i + 1)) <= 2, "frame {i}: {bright}");
            }
            Ok(false) => std::thread::sleep(Duration::from_millis(1)),
            Err(e) => {
                assert!(e.to_string().contains("end of stream"), "{e}");
                break;
            }
        }
    }
    assert_eq!(stamps.len(), n as usize, "every frame of the file");
    assert!(
        stamps.windows(2).all(|w| w[0] < w[1]),
        "increasing stamps: {stamps:?}"
    );
    // Read at 200 Hz: 5 ms apart, not as fast as the decoder goes.
    let span = stamps[stamps.len() - 1] - stamps[0];
    assert!(span >= 40_000_000, "{span} ns for {n} frames");
    // A file carries no capture clock.
    assert_eq!(source.driver_stamps(), Some(false));
    assert_eq!(source.dropped(), 0);
    // After the end, nothing more, and no error again.
    assert!(!source.poll().unwrap());
}

#[test]
fn a_frame_of_another_size_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("small.avi");
    let mut writer = VideoRecorder::create(&path, W, H, 30.0).unwrap();
    writer.record(&frame(0), W, H, W as usize).unwrap();
    drop(writer);
    // The camera says 640 x 480: the file's frame is refused by its size.
    let mut source = OpencvSource::open(path.to_str().unwrap(), 640, 480, 100.0).unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    let e = loop {
        assert!(Instant::now() < deadline, "no verdict");
        match source.poll() {
            Ok(false) => std::thread::sleep(Duration::from_millis(1)),
            Ok(true) => panic!("a frame of the wrong size was handed over"),
            Err(e) => break e.to_string(),
        }
    };
    assert!(e.contains("320 x 240") && e.contains("640 x 480"), "{e}");
}

#[test]
fn a_missing_file_is_named() {
    let e = OpencvSource::open("/nonexistent/flight.avi", W, H, 10.0)
        .unwrap_err()
        .to_string();
    assert!(e.contains("/nonexistent/flight.avi"), "{e}");
}

#[test]
fn only_a_time_in_the_last_second_is_a_driver_stamp() {
    let now = 5_000_000_000_u64;
    assert_eq!(driver_stamp_ns(4_990.0, now), Some(4_990_000_000));
    assert_eq!(driver_stamp_ns(3_000.0, now), None, "two seconds old");
    assert_eq!(driver_stamp_ns(6_000.0, now), None, "in the future");
    assert_eq!(driver_stamp_ns(0.0, now), None, "no stamp");
    assert_eq!(driver_stamp_ns(f64::NAN, now), None);
}
