//! The Kannala-Brandt fisheye camera (OpenCV's `cv::fisheye` model) of the vehicle.
//!
//! Loads the authors' calibration format (`cameras/*.yaml`: `intrinsic_coeffs` is K row-major,
//! `distortion_coeffs` holds k1..k4; the `plumb_bob` label in those files is a mislabel, the
//! authors ran them through `cv2.fisheye`). The default camera, the FLIR Blackfly with a Senko
//! fisheye calibrated in the test tank, ships inside this crate.

use std::path::Path;

use nalgebra::{Matrix3, Rotation3, Vector3};
use serde::{Deserialize, Serialize};

/// The authors' tank calibration of the FLIR Blackfly + Senko fisheye (1440 x 1080).
pub const DEFAULT_CAMERA_YAML: &str = include_str!("../cameras/flir_senko_tank.yaml");
/// Name of the default camera, for reports.
pub const DEFAULT_CAMERA_NAME: &str = "flir_senko_tank.yaml";

/// Why a camera file was refused. Each variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum CameraError {
    /// The file could not be read.
    #[error("{path}: cannot read: {source}")]
    Io {
        /// The file.
        path: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// The file is not YAML of the expected shape.
    #[error("{origin}: not a camera calibration: {detail}")]
    Parse {
        /// The file.
        origin: String,
        /// The parser's message.
        detail: String,
    },
    /// A field has a value the model cannot use.
    #[error("{origin}: field `{field}` {problem}")]
    Field {
        /// The file.
        origin: String,
        /// The field.
        field: &'static str,
        /// What is wrong with it.
        problem: String,
    },
}

/// The largest camera file read (the authors' is 600 bytes, a ROS `camera_info` about 1 KB).
pub const MAX_CAMERA_FILE_BYTES: u64 = 256 * 1024;

/// The deepest nesting a camera file may have (the files nest three levels).
pub const MAX_CAMERA_NESTING: usize = 16;

/// The first nesting depth beyond `max` in YAML `text`, if any: flow collections (every `[`
/// and `{`, quoted or not, a comment or not) and block nesting (a deeper indent than the line
/// before, and each `- ` opening a line: `- - - x` nests three sequences), counted together, a
/// line at a time. An estimate that errs towards depth, enough to refuse a pathological
/// document before the parser sees it.
fn yaml_nesting_beyond(text: &str, max: usize) -> Option<usize> {
    let mut indents: Vec<usize> = Vec::new();
    let mut flow = 0_usize;
    for line in text.lines() {
        let body = line.trim_start();
        if body.is_empty() {
            continue;
        }
        let indent = line.len() - body.len();
        while indents.last().is_some_and(|&i| i >= indent) {
            indents.pop();
        }
        indents.push(indent);
        let mut rest = body;
        let mut dashes = 0_usize;
        while let Some(r) = rest
            .strip_prefix("- ")
            .or_else(|| rest.strip_prefix('-').filter(|r| r.is_empty()))
        {
            dashes += 1;
            rest = r.trim_start();
        }
        for c in rest.chars() {
            match c {
                '[' | '{' => flow += 1,
                ']' | '}' => flow = flow.saturating_sub(1),
                _ => {}
            }
            if indents.len() + dashes + flow > max {
                return Some(indents.len() + dashes + flow);
            }
        }
        if indents.len() + dashes + flow > max {
            return Some(indents.len() + dashes + flow);
        }
    }
    None
}

/// Kannala-Brandt intrinsics: `θd = θ (1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸)`,
/// `u = fx x' + skew y' + cx`, `v = fy y' + cy` with `(x', y') = θd / r (x, y) / z`-direction.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FisheyeCamera {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Focal length along x, pixels.
    pub fx: f64,
    /// Focal length along y, pixels.
    pub fy: f64,
    /// Principal point x, pixels.
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// K\[0\]\[1\], pixels (OpenCV's `alpha` times `fx`).
    pub skew: f64,
    /// Distortion k1..k4.
    pub k: [f64; 4],
}

/// The calibration file layouts understood (extra keys are ignored): the authors' own
/// (`intrinsic_coeffs`, `distortion_coeffs`), and ROS `camera_info` / OpenCV `FileStorage`
/// (`camera_matrix`, `distortion_coefficients`, each a matrix with `data`).
#[derive(Deserialize)]
struct CameraFile {
    image_width: Option<u32>,
    image_height: Option<u32>,
    intrinsic_coeffs: Option<Vec<Vec<f64>>>,
    distortion_coeffs: Option<Vec<Vec<f64>>>,
    camera_matrix: Option<MatrixField>,
    distortion_coefficients: Option<MatrixField>,
    distortion_model: Option<String>,
}

/// A ROS / OpenCV matrix: `{rows, cols, data}` (OpenCV adds `dt`).
#[derive(Deserialize)]
struct MatrixField {
    data: Vec<f64>,
}

/// Distortion model names, in ROS and OpenCV files, that mean the Kannala-Brandt fisheye.
const FISHEYE_MODEL_NAMES: [&str; 4] = ["equidistant", "fisheye", "kannala_brandt", "kb4"];

impl FisheyeCamera {
    /// The default camera (the authors' tank calibration).
    #[must_use]
    pub fn default_camera() -> Self {
        Self::from_yaml_str(DEFAULT_CAMERA_YAML, DEFAULT_CAMERA_NAME)
            .expect("the shipped default camera file is valid (checked by a unit test)")
    }

    /// Loads a camera file.
    ///
    /// # Errors
    /// [`CameraError`] naming the file and, where one is at fault, the field.
    pub fn from_file(path: &Path) -> Result<Self, CameraError> {
        use std::io::Read as _;
        let io = |source| CameraError::Io {
            path: path.display().to_string(),
            source,
        };
        let file = std::fs::File::open(path).map_err(io)?;
        let len = file.metadata().map_err(io)?.len();
        if len > MAX_CAMERA_FILE_BYTES {
            return Err(CameraError::Parse {
                origin: path.display().to_string(),
                detail: format!(
                    "{len} bytes, more than the {MAX_CAMERA_FILE_BYTES} a camera file may have"
                ),
            });
        }
        let mut text = String::new();
        file.take(MAX_CAMERA_FILE_BYTES)
            .read_to_string(&mut text)
            .map_err(io)?;
        Self::from_yaml_str(&text, &path.display().to_string())
    }

    /// Parses a calibration file; `origin` names the source in errors.
    ///
    /// Two layouts are recognised by their keys: the authors' (`intrinsic_coeffs`,
    /// `distortion_coeffs`; their `distortion_model` label is ignored, it is a known mislabel), and
    /// ROS `camera_info` or OpenCV `FileStorage` YAML (`camera_matrix`,
    /// `distortion_coefficients`, whose `distortion_model`, when present, must name the fisheye
    /// model: `equidistant`, `fisheye` or `kannala_brandt`).
    ///
    /// # Errors
    /// [`CameraError`] naming `origin` and the field at fault.
    pub fn from_yaml_str(text: &str, origin: &str) -> Result<Self, CameraError> {
        // OpenCV's FileStorage writes a YAML 1.0 directive and a custom tag that YAML 1.2
        // parsers refuse; neither carries information.
        let cleaned;
        let text = if text.starts_with("%YAML:") || text.contains("!!opencv-matrix") {
            cleaned = text
                .lines()
                .filter(|l| !l.starts_with("%YAML:") && l.trim() != "---")
                .collect::<Vec<_>>()
                .join("\n")
                .replace("!!opencv-matrix", "");
            cleaned.as_str()
        } else {
            text
        };
        // A camera file is a few hundred bytes, three levels deep; the YAML parser's time grows
        // fast with nesting (a 200 KB document of nested lists took 38 s to refuse).
        if text.len() as u64 > MAX_CAMERA_FILE_BYTES {
            return Err(CameraError::Parse {
                origin: origin.to_owned(),
                detail: format!(
                    "{} bytes, more than the {MAX_CAMERA_FILE_BYTES} a camera file may have",
                    text.len()
                ),
            });
        }
        if let Some(depth) = yaml_nesting_beyond(text, MAX_CAMERA_NESTING) {
            return Err(CameraError::Parse {
                origin: origin.to_owned(),
                detail: format!(
                    "nested {depth} levels deep, more than the {MAX_CAMERA_NESTING} a camera file may be"
                ),
            });
        }
        let file: CameraFile = serde_norway::from_str(text).map_err(|e| CameraError::Parse {
            origin: origin.to_owned(),
            detail: e.to_string(),
        })?;
        let field = |field: &'static str, problem: String| CameraError::Field {
            origin: origin.to_owned(),
            field,
            problem,
        };
        let missing = |name: &'static str| field(name, "is missing".to_owned());
        let width = file.image_width.ok_or_else(|| missing("image_width"))?;
        let height = file.image_height.ok_or_else(|| missing("image_height"))?;
        if width == 0 || height == 0 {
            return Err(field(
                "image_width",
                format!("gives an empty image ({width} x {height})"),
            ));
        }
        let (k, d, k_name, d_name) = if let Some(camera_matrix) = file.camera_matrix {
            if let Some(model) = &file.distortion_model
                && !FISHEYE_MODEL_NAMES.contains(&model.to_ascii_lowercase().as_str())
            {
                return Err(field(
                    "distortion_model",
                    format!(
                        "is `{model}`, not a fisheye model (expected one of {})",
                        FISHEYE_MODEL_NAMES.join(", ")
                    ),
                ));
            }
            let d = file
                .distortion_coefficients
                .ok_or_else(|| missing("distortion_coefficients"))?;
            (
                camera_matrix.data,
                d.data,
                "camera_matrix",
                "distortion_coefficients",
            )
        } else {
            let k_rows = file
                .intrinsic_coeffs
                .ok_or_else(|| missing("intrinsic_coeffs (or camera_matrix)"))?;
            let d_rows = file
                .distortion_coeffs
                .ok_or_else(|| missing("distortion_coeffs"))?;
            let one_row = |rows: Vec<Vec<f64>>| match <[Vec<f64>; 1]>::try_from(rows) {
                Ok([row]) => row,
                Err(_) => Vec::new(),
            };
            (
                one_row(k_rows),
                one_row(d_rows),
                "intrinsic_coeffs",
                "distortion_coeffs",
            )
        };
        if k.len() != 9 {
            return Err(field(
                k_name,
                "must be one row of 9 numbers (K row-major)".to_owned(),
            ));
        }
        // Five coefficients appear in the authors' in-air file; they used the first four.
        if d.len() != 4 && d.len() != 5 {
            return Err(field(
                d_name,
                "must be one row of 4 (or 5) numbers, k1..k4".to_owned(),
            ));
        }
        if let Some(bad) = k.iter().find(|v| !v.is_finite()) {
            return Err(field(k_name, format!("holds {bad}")));
        }
        if let Some(bad) = d.iter().find(|v| !v.is_finite()) {
            return Err(field(d_name, format!("holds {bad}")));
        }
        let last_row_ok = k[3] == 0.0 && k[6] == 0.0 && k[7] == 0.0 && k[8] == 1.0;
        if !last_row_ok {
            return Err(field(
                k_name,
                "is not an upper-triangular K with K[2][2] = 1".to_owned(),
            ));
        }
        let camera = Self {
            width,
            height,
            fx: k[0],
            fy: k[4],
            cx: k[2],
            cy: k[5],
            skew: k[1],
            k: [d[0], d[1], d[2], d[3]],
        };
        camera
            .validate()
            .map_err(|problem| field(k_name, problem))?;
        Ok(camera)
    }

    /// Checks the intrinsics of a camera however it was built (a file, a calibration, code): a
    /// non-empty image, finite values, positive focal lengths, the principal point inside the
    /// image. Returns what is wrong.
    ///
    /// # Errors
    /// A description of the first problem found.
    pub fn validate(&self) -> Result<(), String> {
        let (width, height) = (self.width, self.height);
        if width == 0 || height == 0 {
            return Err(format!("gives an empty image ({width} x {height})"));
        }
        let values = [self.fx, self.fy, self.cx, self.cy, self.skew];
        if let Some(bad) = values.iter().chain(self.k.iter()).find(|v| !v.is_finite()) {
            return Err(format!("holds {bad}"));
        }
        if self.fx <= 0.0 || self.fy <= 0.0 {
            return Err(format!(
                "has non-positive focal lengths fx = {}, fy = {}",
                self.fx, self.fy
            ));
        }
        if !(0.0..=f64::from(width)).contains(&self.cx)
            || !(0.0..=f64::from(height)).contains(&self.cy)
        {
            return Err(format!(
                "puts the principal point ({}, {}) outside the {width} x {height} image",
                self.cx, self.cy
            ));
        }
        Ok(())
    }

    /// The first angle off axis (radians, below π) where `θd(θ)` stops increasing, if any: past
    /// it the lens model folds back and pixels have no unique ray. Scans in 1 mrad steps, then
    /// bisects; callers that need it often should keep it.
    #[must_use]
    pub fn fold_angle_rad(&self) -> Option<f64> {
        const STEP: f64 = 1e-3;
        let mut lo = 0.0;
        while lo + STEP < core::f64::consts::PI {
            let hi = lo + STEP;
            if self.theta_d_derivative(hi) <= 0.0 {
                let (mut a, mut b) = (lo, hi);
                for _ in 0..60 {
                    let m = 0.5 * (a + b);
                    if self.theta_d_derivative(m) <= 0.0 {
                        b = m;
                    } else {
                        a = m;
                    }
                }
                return Some(a);
            }
            lo = hi;
        }
        None
    }

    /// `θd(θ) = θ (1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸)`, the distorted angle of a ray `θ` off axis.
    #[must_use]
    pub fn theta_d(&self, theta: f64) -> f64 {
        let t2 = theta * theta;
        let [k1, k2, k3, k4] = self.k;
        theta * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
    }

    fn theta_d_derivative(&self, theta: f64) -> f64 {
        let t2 = theta * theta;
        let [k1, k2, k3, k4] = self.k;
        1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + t2 * (7.0 * k3 + t2 * 9.0 * k4)))
    }

    /// Mean focal length `(fx + fy) / 2`, pixels: the image scale near the optical axis.
    #[must_use]
    pub fn focal_px(&self) -> f64 {
        0.5 * (self.fx + self.fy)
    }

    /// Distorted pixel of a point in the camera frame (z along the optical axis), or `None` for
    /// a point at the centre or not in front of the lens (z <= 0).
    #[must_use]
    pub fn project(&self, p_camera: &Vector3<f64>) -> Option<[f64; 2]> {
        if !p_camera.iter().all(|v| v.is_finite()) || p_camera.z <= 0.0 {
            return None;
        }
        let r = p_camera.x.hypot(p_camera.y);
        let theta = r.atan2(p_camera.z);
        let theta_d = self.theta_d(theta);
        // On the axis θd / r tends to 1 / z.
        let scale = if r > 1e-12 {
            theta_d / r
        } else {
            1.0 / p_camera.z
        };
        let (xd, yd) = (scale * p_camera.x, scale * p_camera.y);
        Some([
            self.fx * xd + self.skew * yd + self.cx,
            self.fy * yd + self.cy,
        ])
    }

    /// The unit ray (camera frame) seen at a distorted pixel: the inverse of [`Self::project`],
    /// also for rays 90° or more off axis. `None` for a non-finite pixel or one past the angle
    /// where the lens model folds back (`dθd/dθ <= 0`), where no unique ray exists.
    ///
    /// Solves `θd(θ) = |(x', y')|` by Newton's method from `θ = θd`, to machine precision.
    #[must_use]
    pub fn unproject(&self, px: [f64; 2]) -> Option<Vector3<f64>> {
        if !px.iter().all(|v| v.is_finite()) {
            return None;
        }
        let yd = (px[1] - self.cy) / self.fy;
        let xd = (px[0] - self.cx - self.skew * yd) / self.fx;
        let theta_d = xd.hypot(yd);
        if theta_d < 1e-15 {
            return Some(Vector3::z());
        }
        let mut theta = theta_d.min(core::f64::consts::PI);
        for _ in 0..50 {
            let step = (self.theta_d(theta) - theta_d) / self.theta_d_derivative(theta);
            theta = (theta - step).clamp(0.0, core::f64::consts::PI);
            if step.abs() < 1e-15 {
                break;
            }
        }
        // Past the angle where θd(θ) stops increasing the lens model folds back: such a pixel
        // has no unique ray.
        let solved = (self.theta_d(theta) - theta_d).abs() <= 1e-12 * theta_d.max(1.0);
        if !solved || self.theta_d_derivative(theta) <= 0.0 || theta >= core::f64::consts::PI {
            return None;
        }
        let (sin, cos) = theta.sin_cos();
        Some(Vector3::new(sin * xd / theta_d, sin * yd / theta_d, cos))
    }

    /// Undistorted normalized coordinates `(x / z, y / z)` of a distorted pixel: what OpenCV's
    /// `fisheye::undistortPoints` returns. `None` where the ray is 90° or more off axis (it has
    /// no point on the plane z = 1) or [`Self::unproject`] fails.
    #[must_use]
    pub fn undistort(&self, px: [f64; 2]) -> Option<[f64; 2]> {
        let ray = self.unproject(px)?;
        (ray.z > 0.0).then(|| [ray.x / ray.z, ray.y / ray.z])
    }

    /// The pixel with the skew term taken out: `u − skew (v − cy) / fy`. OpenCV's
    /// `fisheye::undistortPoints` ignores `K[0][1]`, so pixels go through this before it.
    #[must_use]
    pub fn deskew(&self, px: [f64; 2]) -> [f64; 2] {
        [px[0] - self.skew * (px[1] - self.cy) / self.fy, px[1]]
    }

    /// True when the pixel lies inside the image.
    #[must_use]
    pub fn contains(&self, px: [f64; 2]) -> bool {
        (0.0..f64::from(self.width)).contains(&px[0])
            && (0.0..f64::from(self.height)).contains(&px[1])
    }
}

/// `vehicle_from_camera` of the vehicle's downward camera (the authors' mount): camera z along
/// the vehicle's −z (down), camera x along the vehicle's x (forward), camera y along its −y;
/// the camera sits at the vehicle's origin, so the vehicle's position is the camera's.
#[must_use]
pub fn vehicle_from_downward_camera() -> Rotation3<f64> {
    Rotation3::from_matrix_unchecked(Matrix3::new(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0))
}

/// The smallest side, in pixels, at which a square marker counts as seen: below about ten pixels
/// an AprilTag 36h11 (eight cells across with its border) cannot be decoded.
pub const MIN_MARKER_SIDE_PX: f64 = 10.0;

/// The corners (camera frame) of a flat square marker of side `side_m` centred at `p`, parallel
/// to the image plane and facing the camera, turned `yaw_rad` about the optical axis; in
/// OpenCV `SOLVEPNP_IPPE_SQUARE`'s order (the marker's top-left, top-right, bottom-right,
/// bottom-left, its x right and y up).
#[must_use]
pub fn flat_marker_corners(p: &Vector3<f64>, side_m: f64, yaw_rad: f64) -> [Vector3<f64>; 4] {
    let h = side_m / 2.0;
    let (sin, cos) = yaw_rad.sin_cos();
    // Facing the camera, the marker's z is the camera's -z, so its y is the camera's -y.
    [[-h, h], [h, h], [h, -h], [-h, -h]].map(|[x, y]| {
        let (x, y) = (x, -y);
        p + Vector3::new(cos * x - sin * y, sin * x + cos * y, 0.0)
    })
}

/// Why a marker is not usably in view.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ViewProblem {
    /// A corner is not in front of the lens.
    BehindCamera,
    /// A corner falls outside the image (its pixel).
    OutsideImage([f64; 2]),
    /// A corner is past the usable angle: where the lens model folds back, or where the distorted
    /// angle θd reaches π/2, which OpenCV's fisheye undistortion clamps (its pixel).
    PastUsableAngle([f64; 2]),
    /// The marker's shortest side in the image, pixels, is below the minimum.
    TooSmall(f64),
}

impl core::fmt::Display for ViewProblem {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::BehindCamera => write!(f, "a corner is behind the camera"),
            Self::OutsideImage(px) => {
                write!(
                    f,
                    "a corner is outside the image (pixel ({:.1}, {:.1}))",
                    px[0], px[1]
                )
            }
            Self::PastUsableAngle(px) => write!(
                f,
                "a corner is past the lens model's usable angle (pixel ({:.1}, {:.1}))",
                px[0], px[1]
            ),
            Self::TooSmall(side) => write!(f, "the marker is only {side:.1} px across"),
        }
    }
}

/// Decides whether a marker is usably in view of a camera: every corner in front, inside the
/// image, short of the usable angle, and the marker big enough to detect.
#[derive(Debug, Clone)]
pub struct MarkerView {
    camera: FisheyeCamera,
    max_angle_rad: f64,
    min_side_px: f64,
}

impl MarkerView {
    /// The gate for `camera`, refusing markers whose shortest image side is below
    /// `min_side_px`.
    #[must_use]
    pub fn new(camera: FisheyeCamera, min_side_px: f64) -> Self {
        // θd(θ) is increasing up to the fold, so θd < π/2 is an angle bound below it.
        let fold = camera.fold_angle_rad().unwrap_or(core::f64::consts::PI);
        let (mut lo, mut hi) = (0.0, fold);
        if camera.theta_d(fold) > core::f64::consts::FRAC_PI_2 {
            for _ in 0..80 {
                let m = 0.5 * (lo + hi);
                if camera.theta_d(m) < core::f64::consts::FRAC_PI_2 {
                    lo = m;
                } else {
                    hi = m;
                }
            }
        } else {
            lo = fold;
        }
        Self {
            camera,
            max_angle_rad: lo,
            min_side_px,
        }
    }

    /// The camera.
    #[must_use]
    pub fn camera(&self) -> &FisheyeCamera {
        &self.camera
    }

    /// The largest usable angle off axis, radians.
    #[must_use]
    pub fn max_angle_rad(&self) -> f64 {
        self.max_angle_rad
    }

    /// The corners' pixels, or why the marker is not usably in view.
    ///
    /// # Errors
    /// The first [`ViewProblem`] found.
    pub fn corners_px(&self, corners: &[Vector3<f64>; 4]) -> Result<[[f64; 2]; 4], ViewProblem> {
        let mut px = [[0.0; 2]; 4];
        for (slot, c) in px.iter_mut().zip(corners) {
            let p = self.camera.project(c).ok_or(ViewProblem::BehindCamera)?;
            if !self.camera.contains(p) {
                return Err(ViewProblem::OutsideImage(p));
            }
            if c.xy().norm().atan2(c.z) >= self.max_angle_rad {
                return Err(ViewProblem::PastUsableAngle(p));
            }
            *slot = p;
        }
        let side = (0..4)
            .map(|i| {
                let (a, b) = (px[i], px[(i + 1) % 4]);
                (a[0] - b[0]).hypot(a[1] - b[1])
            })
            .fold(f64::INFINITY, f64::min);
        if side < self.min_side_px {
            return Err(ViewProblem::TooSmall(side));
        }
        Ok(px)
    }

    /// [`Self::corners_px`] of a flat marker (see [`flat_marker_corners`]).
    ///
    /// # Errors
    /// The first [`ViewProblem`] found.
    pub fn flat_marker_px(
        &self,
        p: &Vector3<f64>,
        side_m: f64,
        yaw_rad: f64,
    ) -> Result<[[f64; 2]; 4], ViewProblem> {
        self.corners_px(&flat_marker_corners(p, side_m, yaw_rad))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_camera_is_the_tank_calibration() {
        let cam = FisheyeCamera::default_camera();
        assert_eq!((cam.width, cam.height), (1440, 1080));
        assert!((cam.fx - 443.461445).abs() < 1e-9);
        assert!((cam.cy - 536.589714).abs() < 1e-9);
        assert!((cam.k[3] + 0.0016422394287517912).abs() < 1e-15);
    }

    #[test]
    fn in_air_file_uses_first_four_coefficients() {
        let text = include_str!("../cameras/flir_senko_land.yaml");
        let cam = FisheyeCamera::from_yaml_str(text, "land").unwrap();
        assert_eq!(cam.k, [-0.000133, 0.007506, -0.000986, -0.000111]);
    }

    #[test]
    fn optical_axis_projects_to_principal_point() {
        let cam = FisheyeCamera::default_camera();
        let px = cam.project(&Vector3::new(0.0, 0.0, 1.0)).unwrap();
        assert!((px[0] - cam.cx).abs() < 1e-12 && (px[1] - cam.cy).abs() < 1e-12);
        assert!(cam.project(&Vector3::new(0.1, 0.0, -1.0)).is_none());
    }

    #[test]
    fn small_angle_projection_matches_pinhole() {
        let cam = FisheyeCamera::default_camera();
        let px = cam.project(&Vector3::new(0.001, 0.0, 1.0)).unwrap();
        assert!((px[0] - (cam.cx + cam.fx * 0.001)).abs() < 1e-6);
    }

    #[test]
    fn unproject_inverts_project_beyond_ninety_degrees() {
        let cam = FisheyeCamera::default_camera();
        for theta_deg in [0.0_f64, 1.0, 30.0, 60.0, 89.0, 95.0, 110.0] {
            for phi_deg in [0.0_f64, 37.0, 145.0, 260.0] {
                let (t, f) = (theta_deg.to_radians(), phi_deg.to_radians());
                let ray = Vector3::new(t.sin() * f.cos(), t.sin() * f.sin(), t.cos());
                // project() takes points in front only; rays past 90° go through the pixel math.
                let px = if ray.z > 0.0 {
                    cam.project(&ray).unwrap()
                } else {
                    let (xd, yd) = (cam.theta_d(t) * f.cos(), cam.theta_d(t) * f.sin());
                    [cam.fx * xd + cam.skew * yd + cam.cx, cam.fy * yd + cam.cy]
                };
                let back = cam.unproject(px).unwrap();
                assert!(
                    (back - ray).norm() < 1e-12,
                    "θ {theta_deg}°, φ {phi_deg}°: {back:?} vs {ray:?}"
                );
            }
        }
        assert!(
            cam.undistort([cam.cx + 800.0, cam.cy]).is_none(),
            "past 90°"
        );
        assert!(cam.unproject([f64::NAN, 1.0]).is_none());
    }

    #[test]
    fn marker_view_names_what_is_wrong() {
        let view = MarkerView::new(FisheyeCamera::default_camera(), MIN_MARKER_SIDE_PX);
        let side = 0.1143;
        assert!(
            view.flat_marker_px(&Vector3::new(0.0, 0.0, 1.0), side, 0.3)
                .is_ok()
        );
        assert!(matches!(
            view.flat_marker_px(&Vector3::new(0.0, 1.5, 0.25), side, 0.0),
            Err(ViewProblem::OutsideImage(_))
        ));
        assert!(matches!(
            view.flat_marker_px(&Vector3::new(0.0, 0.0, -1.0), side, 0.0),
            Err(ViewProblem::BehindCamera)
        ));
        // 0.1143 m at 6 m is about 8 px across.
        assert!(matches!(
            view.flat_marker_px(&Vector3::new(0.0, 0.0, 6.0), side, 0.0),
            Err(ViewProblem::TooSmall(s)) if s < 10.0
        ));
        // A lens that folds at 47°: a marker at 55° is past the usable angle, though in the image.
        let mut folding = FisheyeCamera::default_camera();
        folding.k = [-0.5, 0.0, 0.0, 0.0];
        let view = MarkerView::new(folding, MIN_MARKER_SIDE_PX);
        assert!(view.max_angle_rad() < 0.83);
        assert!(matches!(
            view.flat_marker_px(&Vector3::new(1.4, 0.0, 1.0), side, 0.0),
            Err(ViewProblem::PastUsableAngle(_))
        ));
        // The corners lie on the marker's square, turned by the yaw.
        let c = flat_marker_corners(&Vector3::new(0.2, 0.1, 1.0), side, 0.5);
        for i in 0..4 {
            let d = (c[i] - c[(i + 1) % 4]).norm();
            assert!((d - side).abs() < 1e-12 && c[i].z == 1.0);
        }
    }

    #[test]
    fn folded_lens_pixels_have_no_ray() {
        let mut cam = FisheyeCamera::default_camera();
        cam.k = [0.0, 0.0, 0.0, -0.05]; // dθd/dθ = 1 - 0.45 θ⁸ folds at θ ≈ 1.1 rad
        assert!(cam.unproject([cam.cx + 0.9 * cam.fx, cam.cy]).is_some());
        assert!(cam.unproject([cam.cx + 1.2 * cam.fx, cam.cy]).is_none());
        let fold = cam.fold_angle_rad().unwrap();
        assert!(
            (fold - (1.0_f64 / 0.45).powf(1.0 / 8.0)).abs() < 1e-9,
            "{fold}"
        );
        assert!(FisheyeCamera::default_camera().fold_angle_rad().unwrap() > 1.9);
    }

    #[test]
    fn ros_and_opencv_camera_info_files_load() {
        let ros = "image_width: 1440\nimage_height: 1080\ncamera_name: cam1\n\
            camera_matrix:\n  rows: 3\n  cols: 3\n  data: [443.4, 0, 730.0, 0, 442.9, 536.6, 0, 0, 1]\n\
            distortion_model: equidistant\n\
            distortion_coefficients:\n  rows: 1\n  cols: 4\n  data: [0.019, -0.005, 0.0067, -0.0016]\n";
        let cam = FisheyeCamera::from_yaml_str(ros, "ros.yaml").unwrap();
        assert_eq!((cam.width, cam.fx, cam.cy), (1440, 443.4, 536.6));
        assert_eq!(cam.k, [0.019, -0.005, 0.0067, -0.0016]);

        let opencv = "%YAML:1.0\n---\nimage_width: 640\nimage_height: 480\n\
            camera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 300., 0., 320., 0., 301., 240., 0., 0., 1. ]\n\
            distortion_coefficients: !!opencv-matrix\n   rows: 4\n   cols: 1\n   dt: d\n   data: [ 0.1, 0.01, 0.001, 0.0001 ]\n";
        let cam = FisheyeCamera::from_yaml_str(opencv, "cv.yaml").unwrap();
        assert_eq!((cam.width, cam.fy, cam.k[3]), (640, 301.0, 0.0001));

        let pinhole = ros.replace("equidistant", "plumb_bob");
        let e = FisheyeCamera::from_yaml_str(&pinhole, "ros.yaml")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("ros.yaml") && e.contains("distortion_model") && e.contains("plumb_bob"),
            "{e}"
        );
        let short = ros.replace("[0.019, -0.005, 0.0067, -0.0016]", "[0.1, 0.2]");
        let e = FisheyeCamera::from_yaml_str(&short, "ros.yaml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("distortion_coefficients"), "{e}");
    }

    #[test]
    fn bad_files_name_the_field() {
        let no_k = "image_width: 10\nimage_height: 10\ndistortion_coeffs:\n- [0,0,0,0]\n";
        let e = FisheyeCamera::from_yaml_str(no_k, "f.yaml")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("f.yaml") && e.contains("intrinsic_coeffs"),
            "{e}"
        );

        let short_k = "image_width: 10\nimage_height: 10\nintrinsic_coeffs:\n- [1,2,3]\ndistortion_coeffs:\n- [0,0,0,0]\n";
        let e = FisheyeCamera::from_yaml_str(short_k, "f.yaml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("9 numbers"), "{e}");

        let neg_f = "image_width: 10\nimage_height: 10\nintrinsic_coeffs:\n- [-1,0,5,0,1,5,0,0,1]\ndistortion_coeffs:\n- [0,0,0,0]\n";
        let e = FisheyeCamera::from_yaml_str(neg_f, "f.yaml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("focal"), "{e}");

        let e = FisheyeCamera::from_yaml_str("[not, a, map", "f.yaml")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("f.yaml: not a camera calibration"), "{e}");

        let e = FisheyeCamera::from_file(Path::new("/nonexistent/cam.yaml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("/nonexistent/cam.yaml"), "{e}");
    }
}
