//! The OpenCV calls of marker pose estimation: projection and undistortion (`cv::fisheye` for
//! a fisheye lens; `projectPoints` and `undistortPointsIter` for a `plumb_bob` one), and
//! `solvePnP` with `SOLVEPNP_IPPE_SQUARE`. The detector service runs them on detected corners;
//! the noise calibration runs the same calls on simulated corners, so the calibrated noise is
//! the noise of this pipeline.
//!
//! OpenCV's `fisheye::undistortPoints`, `projectPoints` and `undistortPoints` ignore the skew
//! entry `K[0][1]` (`fisheye::projectPoints` takes it as a separate `alpha`), so pixels are
//! deskewed in Rust first ([`Camera::deskew`], exact) and OpenCV gets `K` without skew. Both directions are
//! checked against the pure-Rust model in this crate's tests.

use breadcrumb_camera_model::{Camera, Lens};
use nalgebra::{Rotation3, UnitQuaternion, Vector3};
use opencv::calib3d;
use opencv::core::{Mat, Point2d, Point3d, TermCriteria, TermCriteria_Type, Vec3d, Vector};
use opencv::prelude::*;

/// An OpenCV call failed; the message is OpenCV's.
#[derive(Debug, thiserror::Error)]
#[error("OpenCV {call}: {message}")]
pub struct CvError {
    /// The OpenCV function.
    pub call: &'static str,
    /// OpenCV's message.
    pub message: String,
}

fn cv_err(call: &'static str) -> impl Fn(opencv::Error) -> CvError {
    move |e| CvError {
        call,
        message: e.message,
    }
}

/// The camera as OpenCV matrices, built once per worker (OpenCV `Mat`s are not `Sync`).
pub struct CvCamera {
    k: Mat,
    d: Mat,
    alpha: f64,
    criteria: TermCriteria,
    camera: Camera,
}

impl CvCamera {
    /// OpenCV's view of `camera`.
    ///
    /// # Errors
    /// [`CvError`] if OpenCV cannot allocate the matrices.
    pub fn new(camera: &Camera) -> Result<Self, CvError> {
        let k = Mat::from_slice_2d(&[
            [camera.fx, 0.0, camera.cx],
            [0.0, camera.fy, camera.cy],
            [0.0, 0.0, 1.0],
        ])
        .map_err(cv_err("Mat"))?;
        let d = Mat::from_slice(camera.lens.coefficients())
            .and_then(|m| m.try_clone())
            .map_err(cv_err("Mat"))?;
        let criteria = match camera.lens {
            // Newton's method converges quadratically: stop when the step is below 1e-14 rad,
            // which leaves the angle exact to double precision (OpenCV's default stops at 1e-8).
            Lens::Fisheye(_) => TermCriteria::new(
                TermCriteria_Type::COUNT as i32 + TermCriteria_Type::EPS as i32,
                30,
                1e-14,
            ),
            // `undistortPointsIter`'s fixed-point iteration converges linearly; it stops when
            // the point reprojects within 1e-12 px (the default `undistortPoints`, 5
            // iterations, stops near 1e-5 px).
            Lens::PlumbBob(_) => TermCriteria::new(
                TermCriteria_Type::COUNT as i32 + TermCriteria_Type::EPS as i32,
                100,
                1e-12,
            ),
        }
        .map_err(cv_err("TermCriteria"))?;
        Ok(Self {
            k,
            d,
            alpha: camera.skew / camera.fx,
            criteria,
            camera: camera.clone(),
        })
    }

    /// OpenCV's projection of camera-frame points: `cv::fisheye::projectPoints` (skew passed as
    /// its `alpha`), or `projectPoints` (skew added back after it).
    ///
    /// # Errors
    /// [`CvError`].
    pub fn project(&self, points: &[Vector3<f64>]) -> Result<Vec<[f64; 2]>, CvError> {
        let object: Vector<Point3d> = points.iter().map(|p| Point3d::new(p.x, p.y, p.z)).collect();
        let mut image = Vector::<Point2d>::new();
        let zero = Vec3d::from([0.0; 3]);
        match self.camera.lens {
            Lens::Fisheye(_) => {
                calib3d::fisheye_project_points_vec(
                    &object,
                    &mut image,
                    &zero,
                    &zero,
                    &self.k,
                    &self.d,
                    self.alpha,
                    &mut opencv::core::no_array(),
                )
                .map_err(cv_err("fisheye::projectPoints"))?;
                Ok(image.iter().map(|p| [p.x, p.y]).collect())
            }
            Lens::PlumbBob(_) => {
                calib3d::project_points(
                    &object,
                    &zero,
                    &zero,
                    &self.k,
                    &self.d,
                    &mut image,
                    &mut opencv::core::no_array(),
                    0.0,
                )
                .map_err(cv_err("projectPoints"))?;
                let c = &self.camera;
                Ok(image
                    .iter()
                    .map(|p| [p.x + c.skew * (p.y - c.cy) / c.fy, p.y])
                    .collect())
            }
        }
    }

    /// OpenCV's undistortion of distorted pixels (deskewed first): `cv::fisheye::undistortPoints`
    /// or `undistortPointsIter`, giving normalized coordinates `(x / z, y / z)`.
    ///
    /// # Errors
    /// [`CvError`].
    pub fn undistort(&self, pixels: &[[f64; 2]]) -> Result<Vec<[f64; 2]>, CvError> {
        let distorted: Vector<Point2d> = pixels
            .iter()
            .map(|&px| {
                let [u, v] = self.camera.deskew(px);
                Point2d::new(u, v)
            })
            .collect();
        let mut undistorted = Vector::<Point2d>::new();
        self.undistort_into(&distorted, &mut undistorted)?;
        Ok(undistorted.iter().map(|p| [p.x, p.y]).collect())
    }

    fn undistort_into(
        &self,
        distorted: &Vector<Point2d>,
        undistorted: &mut Vector<Point2d>,
    ) -> Result<(), CvError> {
        match self.camera.lens {
            Lens::Fisheye(_) => calib3d::fisheye_undistort_points(
                distorted,
                undistorted,
                &self.k,
                &self.d,
                &opencv::core::no_array(),
                &opencv::core::no_array(),
                self.criteria,
            )
            .map_err(cv_err("fisheye::undistortPoints")),
            Lens::PlumbBob(_) => calib3d::undistort_points_iter(
                distorted,
                undistorted,
                &self.k,
                &self.d,
                &opencv::core::no_array(),
                &opencv::core::no_array(),
                self.criteria,
            )
            .map_err(cv_err("undistortPointsIter")),
        }
    }
}

/// A marker's pose in the camera frame: its centre (metres) and `camera_from_marker`.
pub type MarkerPose = (Vector3<f64>, UnitQuaternion<f64>);

/// A square marker's pose solver: undistortion then `SOLVEPNP_IPPE_SQUARE` on normalized
/// coordinates (identity K, no distortion), reusing its buffers between calls.
pub struct SquareSolver {
    object: Vector<Point3d>,
    identity: Mat,
    no_distortion: Mat,
    distorted: Vector<Point2d>,
    undistorted: Vector<Point2d>,
    rvec: Mat,
    tvec: Mat,
}

impl SquareSolver {
    /// A solver for markers of side `side_m`. The corner order is IPPE_SQUARE's: top-left,
    /// top-right, bottom-right, bottom-left in the marker's own frame (x right, y up).
    ///
    /// # Errors
    /// [`CvError`].
    pub fn new(side_m: f64) -> Result<Self, CvError> {
        let object: Vector<Point3d> = square_corners(side_m)
            .iter()
            .map(|c| Point3d::new(c[0], c[1], 0.0))
            .collect();
        let identity = Mat::from_slice_2d(&[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
            .map_err(cv_err("Mat"))?;
        Ok(Self {
            object,
            identity,
            no_distortion: Mat::default(),
            distorted: Vector::with_capacity(4),
            undistorted: Vector::with_capacity(4),
            rvec: Mat::default(),
            tvec: Mat::default(),
        })
    }

    /// The marker centre (camera frame, metres) recovered from its four distorted corner
    /// pixels, or `None` when PnP fails or gives a non-finite or behind-the-camera answer.
    ///
    /// # Errors
    /// [`CvError`] for an OpenCV exception (distinct from a PnP that finds no pose).
    pub fn solve(
        &mut self,
        camera: &CvCamera,
        corners_px: &[[f64; 2]; 4],
    ) -> Result<Option<Vector3<f64>>, CvError> {
        Ok(self.solve_pose(camera, corners_px)?.map(|(p, _)| p))
    }

    /// The marker's pose in the camera frame from its four distorted corner pixels: its
    /// centre (metres) and `camera_from_marker`; `None` as for [`Self::solve`].
    ///
    /// # Errors
    /// [`CvError`] for an OpenCV exception.
    pub fn solve_pose(
        &mut self,
        camera: &CvCamera,
        corners_px: &[[f64; 2]; 4],
    ) -> Result<Option<MarkerPose>, CvError> {
        self.distorted.clear();
        for &px in corners_px {
            let [u, v] = camera.camera.deskew(px);
            self.distorted.push(Point2d::new(u, v));
        }
        camera.undistort_into(&self.distorted, &mut self.undistorted)?;
        let found = calib3d::solve_pnp(
            &self.object,
            &self.undistorted,
            &self.identity,
            &self.no_distortion,
            &mut self.rvec,
            &mut self.tvec,
            false,
            calib3d::SOLVEPNP_IPPE_SQUARE,
        )
        .map_err(cv_err("solvePnP"))?;
        if !found {
            return Ok(None);
        }
        let t = |i: i32| self.tvec.at::<f64>(i).copied().map_err(cv_err("solvePnP"));
        let p = Vector3::new(t(0)?, t(1)?, t(2)?);
        let r = |i: i32| self.rvec.at::<f64>(i).copied().map_err(cv_err("solvePnP"));
        let axis_angle = Vector3::new(r(0)?, r(1)?, r(2)?);
        if !(p.iter().all(|v| v.is_finite())
            && p.z > 0.0
            && axis_angle.iter().all(|v| v.is_finite()))
        {
            return Ok(None);
        }
        let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::new(axis_angle));
        Ok(Some((p, rotation)))
    }
}

/// The corners of a square of side `side_m` in its own frame, in `SOLVEPNP_IPPE_SQUARE`'s order
/// (the order of [`breadcrumb_camera_model::flat_marker_corners`]).
#[must_use]
pub fn square_corners(side_m: f64) -> [[f64; 2]; 4] {
    let h = side_m / 2.0;
    [[-h, h], [h, h], [h, -h], [-h, -h]]
}
