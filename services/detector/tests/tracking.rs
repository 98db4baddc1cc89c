//! The tracking detector on rendered sequences: it finds what a full-frame pass finds, at the
//! same corners, while searching a fraction of the frame; it recovers a tag that leaves its
//! window on the same frame; it picks up a tag that came into view at the next full pass.

use breadcrumb_camera_model::Camera;
use breadcrumb_detector::{
    DetectorConfig, MarkerDetector, Pass, PoseStage, TagDetection, TrackingConfig,
    TrackingDetector, predict_hints,
};
use breadcrumb_sim::{RenderOptions, Renderer, World};
use nalgebra::{Matrix3, Point3, Rotation3};

fn down() -> Rotation3<f64> {
    Rotation3::from_matrix_unchecked(Matrix3::new(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0))
}

struct Scene {
    renderer: Renderer,
    w: usize,
    h: usize,
}

impl Scene {
    fn new() -> Self {
        let camera = Camera::default_camera();
        let (w, h) = (camera.width as usize, camera.height as usize);
        Self {
            renderer: Renderer::new(camera, RenderOptions::default()),
            w,
            h,
        }
    }

    fn frame(&mut self, world: &World, eye: Point3<f64>, seq: u64) -> Vec<u8> {
        let mut img = vec![0u8; self.w * self.h];
        self.renderer
            .render(world, &eye, &down(), seq, &mut img, self.w)
            .expect("renders");
        img
    }
}

fn detectors(every: u32) -> (TrackingDetector, MarkerDetector) {
    let config = DetectorConfig::default();
    let tracker = TrackingDetector::new(
        &config,
        TrackingConfig {
            full_frame_every: every,
            ..TrackingConfig::default()
        },
    )
    .expect("tracker");
    (tracker, MarkerDetector::new(&config).expect("detector"))
}

fn sorted(mut tags: Vec<TagDetection>) -> Vec<TagDetection> {
    tags.sort_by_key(|t| t.id);
    tags
}

fn ids(tags: &[TagDetection]) -> Vec<u32> {
    tags.iter().map(|t| t.id).collect()
}

#[test]
fn windows_find_what_the_full_frame_finds_at_the_same_corners() {
    let mut scene = Scene::new();
    let world = World::marker_field(3, 2, 2);
    let (mut tracker, mut full) = detectors(10);
    let mut passes = Vec::new();
    for k in 0..14u64 {
        // 1 cm a frame: 15 cm/s at 15 Hz.
        let eye = Point3::new(0.7 + 0.01 * k as f64, 0.45, 1.1);
        let img = scene.frame(&world, eye, k);
        let got = tracker
            .detect(&img, scene.w, scene.h, scene.w)
            .expect("tracks");
        let want = sorted(
            full.detect(&img, scene.w, scene.h, scene.w)
                .expect("detects"),
        );
        let tags = sorted(got.tags.clone());
        assert_eq!(ids(&tags), ids(&want), "frame {k}: {:?}", got.pass);
        assert!(!want.is_empty());
        for (a, b) in tags.iter().zip(&want) {
            for (p, q) in a.corners_px.iter().zip(&b.corners_px) {
                let e = (p[0] - q[0]).hypot(p[1] - q[1]);
                assert!(e < 1e-3, "frame {k} tag {}: corner off by {e} px", a.id);
            }
        }
        if got.pass == Pass::Windows {
            let share = got.pixels_searched as f64 / (scene.w * scene.h) as f64;
            assert!(
                share < 0.25,
                "frame {k}: windows cover {share:.2} of the frame"
            );
        }
        passes.push(got.pass);
    }
    // A full pass first and every 10th frame; windows in between.
    for (k, pass) in passes.iter().enumerate() {
        let want = if k % 10 == 0 {
            Pass::Full
        } else {
            Pass::Windows
        };
        assert_eq!(*pass, want, "frame {k}: {passes:?}");
    }
}

#[test]
fn a_tag_that_leaves_its_window_is_found_on_the_same_frame() {
    let mut scene = Scene::new();
    let mut world = World::marker_field(3, 2, 2);
    let eye = Point3::new(0.9, 0.45, 1.1);
    let (mut tracker, mut full) = detectors(100);
    let img = scene.frame(&world, eye, 0);
    let first = tracker
        .detect(&img, scene.w, scene.h, scene.w)
        .expect("tracks");
    assert_eq!(first.pass, Pass::Full);
    assert_eq!(first.tags.len(), 6);
    // The manipulator moves marker 4 a whole spacing: out of its window.
    let m = world
        .markers
        .iter_mut()
        .find(|m| m.id == 4)
        .expect("marker 4");
    m.pose.x_m += 0.3;
    m.pose.y_m += 0.15;
    let img = scene.frame(&world, eye, 1);
    let got = tracker
        .detect(&img, scene.w, scene.h, scene.w)
        .expect("tracks");
    let want = sorted(
        full.detect(&img, scene.w, scene.h, scene.w)
            .expect("detects"),
    );
    assert_eq!(got.pass, Pass::Recovered);
    assert_eq!(ids(&sorted(got.tags)), ids(&want));
    // And the next frame is back to windows, marker 4 included.
    let img = scene.frame(&world, eye, 2);
    let next = tracker
        .detect(&img, scene.w, scene.h, scene.w)
        .expect("tracks");
    assert_eq!(next.pass, Pass::Windows);
    assert_eq!(ids(&sorted(next.tags)), ids(&want));
}

#[test]
fn a_tag_coming_into_view_is_found_by_the_next_full_pass() {
    let mut scene = Scene::new();
    let mut world = World::marker_field(3, 2, 2);
    let eye = Point3::new(0.9, 0.45, 1.1);
    let (mut tracker, _) = detectors(5);
    let hidden = world.markers.pop().expect("marker 5");
    let img = scene.frame(&world, eye, 0);
    assert_eq!(
        tracker
            .detect(&img, scene.w, scene.h, scene.w)
            .expect("tracks")
            .tags
            .len(),
        5
    );
    world.markers.push(hidden);
    let mut seen_at = None;
    for k in 1..=5u64 {
        let img = scene.frame(&world, eye, k);
        let got = tracker
            .detect(&img, scene.w, scene.h, scene.w)
            .expect("tracks");
        if got.tags.iter().any(|t| t.id == 5) {
            assert_eq!(got.pass, Pass::Full, "frame {k}");
            seen_at = Some(k);
            break;
        }
    }
    assert_eq!(seen_at, Some(5), "found at the periodic pass, frame 5");
}

#[test]
fn a_bad_frame_is_refused_and_the_tracks_kept() {
    let mut scene = Scene::new();
    let world = World::marker_field(2, 1, 2);
    let eye = Point3::new(0.45, 0.15, 1.0);
    let (mut tracker, _) = detectors(15);
    let img = scene.frame(&world, eye, 0);
    assert_eq!(
        tracker
            .detect(&img, scene.w, scene.h, scene.w)
            .expect("tracks")
            .tags
            .len(),
        2
    );
    let e = tracker
        .detect(&img[..1000], scene.w, scene.h, scene.w)
        .expect_err("a short frame");
    assert!(e.to_string().contains("1000 bytes"), "{e}");
    let again = tracker
        .detect(&img, scene.w, scene.h, scene.w)
        .expect("tracks");
    assert_eq!(again.pass, Pass::Windows);
    assert_eq!(again.tags.len(), 2);
}

#[test]
fn tags_moving_at_the_missions_speed_stay_in_their_windows() {
    let mut scene = Scene::new();
    let world = World::marker_field(3, 2, 2);
    let (mut tracker, mut full) = detectors(100);
    for k in 0..8u64 {
        // 4 cm a frame: 0.6 m/s, the mission's cruise, at 15 Hz; speeding up along y too.
        let t = k as f64;
        let eye = Point3::new(0.6 + 0.04 * t, 0.35 + 0.002 * t * t, 1.0);
        let img = scene.frame(&world, eye, k);
        let got = tracker
            .detect(&img, scene.w, scene.h, scene.w)
            .expect("tracks");
        let want = sorted(
            full.detect(&img, scene.w, scene.h, scene.w)
                .expect("detects"),
        );
        assert_eq!(ids(&sorted(got.tags)), ids(&want), "frame {k}");
        let expected = if k == 0 { Pass::Full } else { Pass::Windows };
        assert_eq!(got.pass, expected, "frame {k}");
    }
}

#[test]
fn a_marker_the_map_predicts_in_view_is_found_on_the_next_frame() {
    let mut scene = Scene::new();
    let mut world = World::marker_field(3, 2, 2);
    let eye = Point3::new(0.9, 0.45, 1.1);
    let (mut tracker, _) = detectors(100);
    let hidden = world.markers.pop().expect("marker 5");
    let img = scene.frame(&world, eye, 0);
    let first = tracker
        .detect(&img, scene.w, scene.h, scene.w)
        .expect("tracks");
    assert_eq!(first.tags.len(), 5);
    // The map knows every marker; one observation gives the camera pose.
    let camera = Camera::default_camera();
    let mut stage = PoseStage::new(&camera, world.marker_side_m).expect("opencv");
    let anchor_tag = first.tags.iter().find(|t| t.id == 0).expect("marker 0");
    let anchor = stage.observe(anchor_tag).expect("opencv").expect("a pose");
    let map: Vec<_> = world
        .markers
        .iter()
        .chain([&hidden])
        .map(|m| (m.id, m.pose))
        .collect();
    let anchor_world = map[0].1;
    let hints = predict_hints(
        &camera,
        world.marker_side_m,
        12.0,
        &anchor,
        &anchor_world,
        map,
    );
    assert_eq!(
        hints.len(),
        6,
        "every marker of the map predicted in view: {hints:?}"
    );
    // Predicted within a few pixels of where the tracked ones are.
    for tag in &first.tags {
        let h = hints.iter().find(|h| h.id == tag.id).expect("hinted");
        for (p, q) in h.corners_px.iter().zip(&tag.corners_px) {
            let e = (p[0] - q[0]).hypot(p[1] - q[1]);
            assert!(e < 5.0, "marker {} predicted {e} px off", tag.id);
        }
    }
    tracker.expect(hints);
    world.markers.push(hidden);
    let img = scene.frame(&world, eye, 1);
    let got = tracker
        .detect(&img, scene.w, scene.h, scene.w)
        .expect("tracks");
    assert_eq!(got.pass, Pass::Windows);
    assert_eq!(ids(&sorted(got.tags)), vec![0, 1, 2, 3, 4, 5]);
    // A hint whose marker is not there costs its window, not a full pass.
    let mut gone = world.clone();
    gone.markers.retain(|m| m.id != 5);
    let img = scene.frame(&gone, eye, 2);
    let fake = predict_hints(
        &camera,
        world.marker_side_m,
        12.0,
        &anchor,
        &anchor_world,
        world.markers.iter().map(|m| (m.id, m.pose)),
    );
    let mut tracker2 = detectors(100).0;
    let img0 = scene.frame(&gone, eye, 3);
    let _ = tracker2
        .detect(&img0, scene.w, scene.h, scene.w)
        .expect("tracks");
    tracker2.expect(fake);
    let got = tracker2
        .detect(&img, scene.w, scene.h, scene.w)
        .expect("tracks");
    assert_eq!(got.pass, Pass::Windows);
    assert_eq!(got.tags.len(), 5);
}

#[test]
fn a_hint_that_finds_nothing_is_retried_only_now_and_then() {
    let mut scene = Scene::new();
    let world = World::marker_field(3, 2, 2);
    let eye = Point3::new(0.9, 0.45, 1.1);
    let camera = Camera::default_camera();
    let mut gone = world.clone();
    gone.markers.retain(|m| m.id != 5);
    let (mut tracker, _) = detectors(100);
    let img = scene.frame(&gone, eye, 0);
    let first = tracker
        .detect(&img, scene.w, scene.h, scene.w)
        .expect("tracks");
    let mut stage = PoseStage::new(&camera, world.marker_side_m).expect("opencv");
    let anchor = stage
        .observe(first.tags.iter().find(|t| t.id == 0).expect("marker 0"))
        .expect("opencv")
        .expect("a pose");
    // The map still has marker 5 where it no longer is.
    let map: Vec<_> = world.markers.iter().map(|m| (m.id, m.pose)).collect();
    let hints = predict_hints(
        &camera,
        world.marker_side_m,
        12.0,
        &anchor,
        &map[0].1,
        map.clone(),
    );
    assert!(hints.iter().any(|h| h.id == 5));
    let mut searched = Vec::new();
    for k in 1..=6u64 {
        tracker.expect(hints.clone());
        let got = tracker
            .detect(&img, scene.w, scene.h, scene.w)
            .expect("tracks");
        assert_eq!(got.pass, Pass::Windows, "frame {k}");
        assert_eq!(got.tags.len(), 5, "frame {k}");
        searched.push(got.pixels_searched);
    }
    // Frame 1 searches marker 5's window and misses; frames 2-4 skip it; frame 5 retries.
    assert!(searched[1] < searched[0], "{searched:?}");
    assert_eq!(searched[1], searched[2]);
    assert_eq!(searched[2], searched[3]);
    assert_eq!(searched[4], searched[0], "{searched:?}");
    assert_eq!(searched[5], searched[1], "{searched:?}");
}

#[test]
fn two_detectors_started_on_different_frames_pass_alike_from_the_first_periodic_pass() {
    let mut scene = Scene::new();
    let world = World::marker_field(3, 2, 2);
    let frames: Vec<(u64, Vec<u8>)> = (1003..1025u64)
        .map(|seq| {
            let eye = Point3::new(0.7 + 0.005 * (seq - 1003) as f64, 0.45, 1.1);
            (seq, scene.frame(&world, eye, seq))
        })
        .collect();
    // One detector ran before the recording began (it has passed frames 1003-1005); the other
    // is a replay's, starting on frame 1006.
    let (mut live, _) = detectors(10);
    let (mut replay, _) = detectors(10);
    let mut passes = (Vec::new(), Vec::new());
    for (seq, img) in &frames {
        let got = live
            .detect_frame(*seq, img, scene.w, scene.h, scene.w)
            .expect("tracks");
        passes.0.push((*seq, got.pass, got.tags));
        if *seq >= 1006 {
            let got = replay
                .detect_frame(*seq, img, scene.w, scene.h, scene.w)
                .expect("tracks");
            passes.1.push((*seq, got.pass, got.tags));
        }
    }
    let full = |p: &[(u64, Pass, Vec<TagDetection>)]| -> Vec<u64> {
        p.iter()
            .filter(|(_, pass, _)| *pass == Pass::Full)
            .map(|(s, _, _)| *s)
            .collect()
    };
    // The periodic pass falls on the first frame of each run of ten numbers, whenever the
    // detector began.
    assert_eq!(full(&passes.0), vec![1003, 1010, 1020]);
    assert_eq!(full(&passes.1), vec![1006, 1010, 1020]);
    // From there the two find the same tags at the same corners, to the bit.
    let from = |p: &[(u64, Pass, Vec<TagDetection>)]| -> Vec<(u64, Pass, Vec<TagDetection>)> {
        p.iter().filter(|(s, _, _)| *s >= 1010).cloned().collect()
    };
    assert_eq!(from(&passes.0), from(&passes.1));
}
