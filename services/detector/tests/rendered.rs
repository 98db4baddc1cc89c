//! The detector on frames the simulator renders: ids, corner order and pose against the truth.

use breadcrumb_camera_model::Camera;
use breadcrumb_detector::{DetectorConfig, MarkerDetector, PoseStage};
use breadcrumb_sim::{RenderOptions, Renderer, World};
use nalgebra::{Matrix3, Point3, Rotation3, UnitQuaternion, Vector3};

fn down(yaw: f64) -> Rotation3<f64> {
    let (s, c) = yaw.sin_cos();
    Rotation3::from_matrix_unchecked(Matrix3::new(c, s, 0.0, s, -c, 0.0, 0.0, 0.0, -1.0))
}

#[test]
fn rendered_markers_are_found_with_their_pose() {
    let camera = Camera::default_camera();
    let mut renderer = Renderer::new(camera.clone(), RenderOptions::default());
    let world = World::marker_field(3, 2, 2);
    let eye = Point3::new(0.9, 0.5, 1.1);
    let r = down(0.4);
    let (w, h) = (camera.width as usize, camera.height as usize);
    let mut img = vec![0u8; w * h];
    renderer
        .render(&world, &eye, &r, 1, &mut img, w)
        .expect("renders");

    let mut detector = MarkerDetector::new(&DetectorConfig::default()).expect("detector");
    let tags = detector.detect(&img, w, h, w).expect("detects");
    let mut ids: Vec<u32> = tags.iter().map(|t| t.id).collect();
    ids.sort_unstable();
    assert_eq!(
        ids,
        vec![0, 1, 2, 3, 4, 5],
        "every marker of the field is found"
    );

    let mut stage = PoseStage::new(&camera, world.marker_side_m).expect("opencv");
    let mut checked = 0;
    let calibration = breadcrumb_noise::Calibration::shipped();
    let model = breadcrumb_noise::NoiseModel::new(calibration.predictor());
    let camera_from_world = r.inverse();
    for tag in &tags {
        let m = world
            .markers
            .iter()
            .find(|m| m.id == tag.id)
            .expect("a known id");
        let truth = camera_from_world * (Point3::from(Vector3::from(m.pose.position_m())) - eye);
        // Corners: the truth's projection in IPPE order, within a fraction of a pixel.
        let world_corner = |x: f64, y: f64| {
            let (s, c) = m.pose.yaw_rad.sin_cos();
            let half = world.marker_side_m / 2.0;
            let p = Vector3::new(
                m.pose.x_m + half * (c * x - s * y),
                m.pose.y_m + half * (s * x + c * y),
                m.pose.z_m,
            );
            camera
                .project(&(camera_from_world * (p - eye.coords)))
                .expect("in view")
        };
        let expected = [
            world_corner(-1.0, 1.0),
            world_corner(1.0, 1.0),
            world_corner(1.0, -1.0),
            world_corner(-1.0, -1.0),
        ];
        for (got, want) in tag.corners_px.iter().zip(&expected) {
            let e = (got[0] - want[0]).hypot(got[1] - want[1]);
            // Sub-pixel: the noise model assumes about 0.15 px after refinement.
            assert!(
                e < 0.4,
                "marker {} corner off by {e} px: {got:?} vs {want:?}",
                tag.id
            );
        }
        let obs = stage.observe(tag).expect("opencv").expect("a pose");
        let p = Vector3::from(obs.position_camera_m);
        let err = (p - truth).norm();
        // Within what the calibrated noise model predicts there (4 sigma: a Mahalanobis
        // distance squared under 16), and within a centimetre.
        assert!(err < 0.01, "marker {} position off by {err} m", tag.id);
        if let Ok(pred) = model.covariance(&truth) {
            checked += 1;
            let d = p - truth;
            let m2 = (d.transpose() * pred.covariance_m2.try_inverse().expect("SPD") * d)[(0, 0)];
            assert!(
                m2 < 16.0,
                "marker {}: error {err} m is {m2:.1} in squared sigmas",
                tag.id
            );
        }
        // Orientation: camera_from_marker = camera_from_world * Rz(yaw).
        let [qw, qx, qy, qz] = obs.orientation_camera;
        let got = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(qw, qx, qy, qz));
        let want = UnitQuaternion::from_rotation_matrix(
            &(camera_from_world * Rotation3::from_axis_angle(&Vector3::z_axis(), m.pose.yaw_rad)),
        );
        assert!(
            got.angle_to(&want) < 0.05,
            "marker {} orientation off by {} rad",
            tag.id,
            got.angle_to(&want)
        );
    }
    assert!(
        checked >= 3,
        "the calibrated model covered {checked} markers"
    );
}

#[test]
fn bad_frames_and_settings_are_refused_by_name() {
    let mut detector = MarkerDetector::new(&DetectorConfig::default()).expect("detector");
    let err = detector
        .detect(&[0u8; 100], 20, 20, 20)
        .expect_err("too short");
    assert!(err.to_string().contains("100 bytes"), "{err}");
    let err = MarkerDetector::new(&DetectorConfig {
        family: "tag99h99".to_owned(),
        ..DetectorConfig::default()
    })
    .expect_err("unknown family");
    assert!(err.to_string().contains("tag99h99"), "{err}");
}
