//! The pure-Rust Kannala-Brandt model of `breadcrumb-camera-model` against OpenCV's
//! `cv::fisheye`, over the whole image.
#![allow(clippy::unwrap_used, missing_docs)]

use breadcrumb_camera_model::Camera;
use breadcrumb_noise_calibration::cv::CvCamera;
use nalgebra::Vector3;

fn cameras() -> Vec<Camera> {
    let land = Camera::from_yaml_str(
        include_str!("../../camera-model/cameras/flir_senko_land.yaml"),
        "land",
    )
    .unwrap();
    vec![Camera::default_camera(), land]
}

/// Every 8th pixel of the image, both ways, plus the last row and column.
fn pixel_grid(cam: &Camera) -> Vec<[f64; 2]> {
    let xs: Vec<f64> = (0..cam.width)
        .step_by(8)
        .chain([cam.width - 1])
        .map(f64::from)
        .collect();
    let ys: Vec<f64> = (0..cam.height)
        .step_by(8)
        .chain([cam.height - 1])
        .map(f64::from)
        .collect();
    ys.iter()
        .flat_map(|&v| xs.iter().map(move |&u| [u, v]))
        .collect()
}

#[test]
fn projection_agrees_with_opencv_over_the_whole_image() {
    for cam in cameras() {
        let cv = CvCamera::new(&cam).unwrap();
        // Rays through every pixel that has one in front of the lens.
        let rays: Vec<Vector3<f64>> = pixel_grid(&cam)
            .into_iter()
            .filter_map(|px| cam.unproject(px))
            .filter(|r| r.z > 1e-3)
            .collect();
        assert!(rays.len() > 15_000, "{}", rays.len());
        let ours: Vec<[f64; 2]> = rays.iter().map(|r| cam.project(r).unwrap()).collect();
        let theirs = cv.project(&rays).unwrap();
        let worst = ours
            .iter()
            .zip(&theirs)
            .map(|(a, b)| (a[0] - b[0]).hypot(a[1] - b[1]))
            .fold(0.0, f64::max);
        assert!(worst < 1e-6, "projection differs from OpenCV by {worst} px");
    }
}

#[test]
fn undistortion_agrees_with_opencv_over_the_whole_image() {
    for cam in cameras() {
        let cv = CvCamera::new(&cam).unwrap();
        let pixels = pixel_grid(&cam);
        let theirs = cv.undistort(&pixels).unwrap();
        let mut compared = 0;
        let mut beyond = 0;
        let mut worst: f64 = 0.0;
        for (px, t) in pixels.iter().zip(&theirs) {
            // OpenCV clamps θd to π/2 before solving for θ; past that (the far image corners)
            // it answers for a different ray. breadcrumb refuses markers there.
            let yd = (px[1] - cam.cy) / cam.fy;
            let xd = (px[0] - cam.cx - cam.skew * yd) / cam.fx;
            if xd.hypot(yd) >= core::f64::consts::FRAC_PI_2 {
                beyond += 1;
                continue;
            }
            match cam.undistort(*px) {
                Some(o) => {
                    // Distance on the normalized plane, in pixels of the focal length; and the
                    // pixel OpenCV's answer projects back to, against the input.
                    let back = cam.project(&Vector3::new(t[0], t[1], 1.0)).unwrap();
                    worst = worst.max((back[0] - px[0]).hypot(back[1] - px[1]));
                    let plane = (o[0] - t[0]).hypot(o[1] - t[1]) * cam.focal_px();
                    let scale = 1.0 + o[0].hypot(o[1]).powi(2);
                    worst = worst.max(plane / scale);
                    compared += 1;
                }
                None => beyond += 1,
            }
        }
        assert!(
            worst < 1e-6,
            "undistortion differs from OpenCV by {worst} px"
        );
        // Only the image corners are past OpenCV's limit.
        assert!(
            compared > 15_000 && beyond * 2 < compared,
            "{compared} / {beyond}"
        );
    }
}

/// The stock BlueROV2 camera, and the same with a strong distortion and a skew (so every term of
/// the model and the deskew are exercised).
fn pinhole_cameras() -> Vec<Camera> {
    let bluerov =
        Camera::from_yaml_str(breadcrumb_camera_model::BLUEROV2_CAMERA_YAML, "bluerov2").unwrap();
    let mut strong = bluerov.clone();
    strong.lens = breadcrumb_camera_model::Lens::PlumbBob([-0.28, 0.09, 0.0012, -0.0008, -0.012]);
    strong.skew = 1.5;
    vec![bluerov, strong]
}

#[test]
fn pinhole_projection_agrees_with_opencv_over_the_whole_image() {
    for cam in pinhole_cameras() {
        let cv = CvCamera::new(&cam).unwrap();
        let rays: Vec<Vector3<f64>> = pixel_grid(&cam)
            .into_iter()
            .filter_map(|px| cam.unproject(px))
            .collect();
        assert!(rays.len() > 30_000, "{}", rays.len());
        let ours: Vec<[f64; 2]> = rays.iter().map(|r| cam.project(r).unwrap()).collect();
        let theirs = cv.project(&rays).unwrap();
        let worst = ours
            .iter()
            .zip(&theirs)
            .map(|(a, b)| (a[0] - b[0]).hypot(a[1] - b[1]))
            .fold(0.0, f64::max);
        assert!(
            worst < 1e-6,
            "projectPoints differs from the model by {worst} px"
        );
    }
}

#[test]
fn pinhole_undistortion_agrees_with_opencv_over_the_whole_image() {
    for cam in pinhole_cameras() {
        let cv = CvCamera::new(&cam).unwrap();
        let pixels = pixel_grid(&cam);
        // undistortPointsIter with eps 1e-12 px and 100 iterations.
        let theirs = cv.undistort(&pixels).unwrap();
        let mut worst: f64 = 0.0;
        let mut compared = 0;
        for (px, t) in pixels.iter().zip(&theirs) {
            let o = cam
                .undistort(*px)
                .unwrap_or_else(|| panic!("no ray at {px:?}"));
            // The two answers on the normalized plane, in pixels of the focal length; and the
            // pixel OpenCV's answer projects back to, against the input.
            let plane = (o[0] - t[0]).hypot(o[1] - t[1]) * cam.focal_px();
            let back = cam.project(&Vector3::new(t[0], t[1], 1.0)).unwrap();
            worst = worst
                .max(plane)
                .max((back[0] - px[0]).hypot(back[1] - px[1]));
            compared += 1;
        }
        assert!(compared > 30_000);
        assert!(
            worst < 1e-6,
            "undistortPointsIter differs from the model by {worst} px"
        );
    }
}
