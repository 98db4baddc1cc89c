//! The vehicle's camera: pinhole intrinsics with a Kannala-Brandt fisheye lens (OpenCV's
//! `cv::fisheye`, ROS `equidistant`) or a radial-tangential one (OpenCV's default model, ROS
//! `plumb_bob`), and where it sits on the vehicle ([`CameraMount`]).
//!
//! Loads ROS `camera_info` / OpenCV `FileStorage` YAML, and the authors' calibration format (`cameras/*.yaml`: `intrinsic_coeffs` is K row-major,
//! `distortion_coeffs` holds k1..k4; the `plumb_bob` label in those files is a mislabel, the
//! authors ran them through `cv2.fisheye`). The default camera, the FLIR Blackfly with a Senko
//! fisheye calibrated in the test tank, ships inside this crate, as does the stock BlueROV2
//! camera's 1080p calibration.

use std::path::Path;

mod mount;
pub use mount::CameraMount;

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// The authors' tank calibration of the FLIR Blackfly + Senko fisheye (1440 x 1080).
pub const DEFAULT_CAMERA_YAML: &str = include_str!("../cameras/flir_senko_tank.yaml");
/// Name of the default camera, for reports.
pub const DEFAULT_CAMERA_NAME: &str = "flir_senko_tank.yaml";
/// The stock BlueROV2 camera's 1080p stream (a rectilinear lens, `plumb_bob`), ROS
/// `camera_info` format.
pub const BLUEROV2_CAMERA_YAML: &str = include_str!("../cameras/bluerov2_1080p.yaml");
/// Name of the BlueROV2 camera, for reports.
pub const BLUEROV2_CAMERA_NAME: &str = "bluerov2_1080p.yaml";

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

/// A calibrated camera: pinhole intrinsics `K` and a lens model.
///
/// `u = fx x' + skew y' + cx`, `v = fy y' + cy`, where `(x', y')` is the ray's distorted
/// position on the plane z = 1 given by [`Lens`]. Serialized (in noise calibration files) with
/// the lens as `k` (fisheye k1..k4) or `plumb_bob` (k1, k2, p1, p2, k3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "CameraRecord", into = "CameraRecord")]
pub struct Camera {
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
    /// K\[0\]\[1\], pixels (OpenCV's fisheye `alpha` times `fx`; OpenCV's pinhole calls
    /// ignore it, so pixels are deskewed before them).
    pub skew: f64,
    /// The lens's distortion.
    pub lens: Lens,
}

/// A lens model: how a ray's direction becomes a point `(x', y')` before `K`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Lens {
    /// Kannala-Brandt (OpenCV `cv::fisheye`, ROS `equidistant`): `θd = θ (1 + k1 θ² + k2 θ⁴ +
    /// k3 θ⁶ + k4 θ⁸)`, `(x', y') = θd (x, y) / r`. Holds k1..k4.
    Fisheye([f64; 4]),
    /// Radial-tangential (OpenCV's default model, ROS `plumb_bob`) of the point `(x, y) / z`:
    /// `x' = x (1 + k1 r² + k2 r⁴ + k3 r⁶) + 2 p1 x y + p2 (r² + 2 x²)`,
    /// `y' = y (1 + k1 r² + k2 r⁴ + k3 r⁶) + p1 (r² + 2 y²) + 2 p2 x y`. Holds k1, k2, p1, p2,
    /// k3 in OpenCV's order.
    PlumbBob([f64; 5]),
}

impl Lens {
    /// The model's name as ROS `camera_info` spells it.
    #[must_use]
    pub fn ros_name(&self) -> &'static str {
        match self {
            Self::Fisheye(_) => "equidistant",
            Self::PlumbBob(_) => "plumb_bob",
        }
    }

    /// The coefficients, in OpenCV's order.
    #[must_use]
    pub fn coefficients(&self) -> &[f64] {
        match self {
            Self::Fisheye(k) => k,
            Self::PlumbBob(d) => d,
        }
    }
}

/// The serialized form of [`Camera`]: the lens as `k` (fisheye, the form of the files written
/// before pinhole cameras existed) or `plumb_bob`.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct CameraRecord {
    width: u32,
    height: u32,
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    skew: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    k: Option<[f64; 4]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    plumb_bob: Option<[f64; 5]>,
}

impl TryFrom<CameraRecord> for Camera {
    type Error = String;

    fn try_from(r: CameraRecord) -> Result<Self, String> {
        let lens = match (r.k, r.plumb_bob) {
            (Some(k), None) => Lens::Fisheye(k),
            (None, Some(d)) => Lens::PlumbBob(d),
            (Some(_), Some(_)) => {
                return Err("camera has both `k` (fisheye) and `plumb_bob`".to_owned());
            }
            (None, None) => {
                return Err("camera has no lens: `k` (fisheye) or `plumb_bob`".to_owned());
            }
        };
        let camera = Self {
            width: r.width,
            height: r.height,
            fx: r.fx,
            fy: r.fy,
            cx: r.cx,
            cy: r.cy,
            skew: r.skew,
            lens,
        };
        camera.validate()?;
        Ok(camera)
    }
}

impl From<Camera> for CameraRecord {
    fn from(c: Camera) -> Self {
        let (k, plumb_bob) = match c.lens {
            Lens::Fisheye(k) => (Some(k), None),
            Lens::PlumbBob(d) => (None, Some(d)),
        };
        Self {
            width: c.width,
            height: c.height,
            fx: c.fx,
            fy: c.fy,
            cx: c.cx,
            cy: c.cy,
            skew: c.skew,
            k,
            plumb_bob,
        }
    }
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
    /// breadcrumb's own key: the mount, `[x, y, z, roll, pitch, yaw]` (see [`CameraMount`]).
    camera_mount: Option<Vec<f64>>,
}

/// A ROS / OpenCV matrix: `{rows, cols, data}` (OpenCV adds `dt`).
#[derive(Deserialize)]
struct MatrixField {
    data: Vec<f64>,
}

/// Distortion model names, in ROS and OpenCV files, that mean the Kannala-Brandt fisheye.
const FISHEYE_MODEL_NAMES: [&str; 4] = ["equidistant", "fisheye", "kannala_brandt", "kb4"];

/// Distortion model names that mean the radial-tangential (pinhole) model.
const PINHOLE_MODEL_NAMES: [&str; 3] = ["plumb_bob", "radtan", "pinhole"];

/// Which model a file's `distortion_model` names.
#[derive(Clone, Copy)]
enum ModelName {
    Fisheye,
    PlumbBob,
}

impl Camera {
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
        Self::with_mount_from_file(path).map(|(camera, _)| camera)
    }

    /// [`Self::from_file`], with the mount the file gives, if any (see
    /// [`Self::with_mount_from_yaml_str`]).
    ///
    /// # Errors
    /// [`CameraError`] naming the file and, where one is at fault, the field.
    pub fn with_mount_from_file(path: &Path) -> Result<(Self, Option<CameraMount>), CameraError> {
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
        Self::with_mount_from_yaml_str(&text, &path.display().to_string())
    }

    /// Parses a calibration file; `origin` names the source in errors.
    ///
    /// Two layouts are recognised by their keys: the authors' (`intrinsic_coeffs`,
    /// `distortion_coeffs`; their `distortion_model` label is ignored, it is a known mislabel), and
    /// ROS `camera_info` or OpenCV `FileStorage` YAML (`camera_matrix`,
    /// `distortion_coefficients`, whose `distortion_model` names the lens: `equidistant`,
    /// `fisheye`, `kannala_brandt` or `kb4` for the fisheye, `plumb_bob`, `radtan` or `pinhole`
    /// for the pinhole; without one, four coefficients are a fisheye's, as
    /// `cv::fisheye::calibrate` writes them, and any other number is refused).
    ///
    /// # Errors
    /// [`CameraError`] naming `origin` and the field at fault.
    pub fn from_yaml_str(text: &str, origin: &str) -> Result<Self, CameraError> {
        Self::with_mount_from_yaml_str(text, origin).map(|(camera, _)| camera)
    }

    /// [`Self::from_yaml_str`], with the mount the file gives, if any: breadcrumb's own key
    /// `camera_mount: [x, y, z, roll, pitch, yaw]` (metres, degrees; see [`CameraMount`]),
    /// which ROS and OpenCV readers ignore.
    ///
    /// # Errors
    /// [`CameraError`] naming `origin` and the field at fault.
    pub fn with_mount_from_yaml_str(
        text: &str,
        origin: &str,
    ) -> Result<(Self, Option<CameraMount>), CameraError> {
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
        let (k, d, k_name, d_name, model) = if let Some(camera_matrix) = file.camera_matrix {
            let coefficients = file
                .distortion_coefficients
                .as_ref()
                .map_or(0, |d| d.data.len());
            let model = match file
                .distortion_model
                .as_deref()
                .map(str::to_ascii_lowercase)
            {
                // cv::fisheye::calibrate writes four coefficients and no model name;
                // cv::calibrateCamera five (or more), also without one: say which.
                None if coefficients == 4 => ModelName::Fisheye,
                None => {
                    return Err(field(
                        "distortion_model",
                        format!(
                            "is missing, and {coefficients} distortion coefficients do not say \
                             which lens this is: add `distortion_model: plumb_bob` (OpenCV's \
                             calibrateCamera) or `distortion_model: equidistant` (its fisheye)"
                        ),
                    ));
                }
                Some(m) if FISHEYE_MODEL_NAMES.contains(&m.as_str()) => ModelName::Fisheye,
                Some(m) if PINHOLE_MODEL_NAMES.contains(&m.as_str()) => ModelName::PlumbBob,
                Some(_) => {
                    let model = file.distortion_model.unwrap_or_default();
                    return Err(field(
                        "distortion_model",
                        format!(
                            "is `{model}`, a model breadcrumb does not have (expected a fisheye \
                             model, {}, or a pinhole one, {})",
                            FISHEYE_MODEL_NAMES.join(", "),
                            PINHOLE_MODEL_NAMES.join(", ")
                        ),
                    ));
                }
            };
            let d = file
                .distortion_coefficients
                .ok_or_else(|| missing("distortion_coefficients"))?;
            (
                camera_matrix.data,
                d.data,
                "camera_matrix",
                "distortion_coefficients",
                model,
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
            // The authors' `plumb_bob` label is a mislabel: they ran these through cv2.fisheye.
            (
                one_row(k_rows),
                one_row(d_rows),
                "intrinsic_coeffs",
                "distortion_coeffs",
                ModelName::Fisheye,
            )
        };
        if k.len() != 9 {
            return Err(field(
                k_name,
                "must be one row of 9 numbers (K row-major)".to_owned(),
            ));
        }
        let lens = match model {
            // Five coefficients appear in the authors' in-air file; they used the first four.
            ModelName::Fisheye => match d.as_slice() {
                [k1, k2, k3, k4] | [k1, k2, k3, k4, _] => Lens::Fisheye([*k1, *k2, *k3, *k4]),
                _ => {
                    return Err(field(
                        d_name,
                        "must be one row of 4 (or 5) numbers, k1..k4".to_owned(),
                    ));
                }
            },
            // OpenCV reads four as k1, k2, p1, p2 with k3 = 0.
            ModelName::PlumbBob => match d.as_slice() {
                [k1, k2, p1, p2] => Lens::PlumbBob([*k1, *k2, *p1, *p2, 0.0]),
                [k1, k2, p1, p2, k3] => Lens::PlumbBob([*k1, *k2, *p1, *p2, *k3]),
                _ => {
                    return Err(field(
                        d_name,
                        format!(
                            "must be 5 numbers (k1, k2, p1, p2, k3) for plumb_bob, not {}",
                            d.len()
                        ),
                    ));
                }
            },
        };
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
            lens,
        };
        camera
            .validate()
            .map_err(|problem| field(k_name, problem))?;
        let mount = file
            .camera_mount
            .map(|v| {
                let v: [f64; 6] = v.try_into().map_err(|_| {
                    field(
                        "camera_mount",
                        "must be six numbers [x, y, z, roll, pitch, yaw] (metres, degrees)"
                            .to_owned(),
                    )
                })?;
                CameraMount::from_xyz_rpy(v).map_err(|problem| field("camera_mount", problem))
            })
            .transpose()?;
        Ok((camera, mount))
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
        if let Some(bad) = values
            .iter()
            .chain(self.lens.coefficients())
            .find(|v| !v.is_finite())
        {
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

    /// The first angle off axis (radians) where the lens model stops increasing, if any: past
    /// it the model folds back and pixels have no unique ray. For the fisheye, where `θd(θ)`
    /// stops increasing (below π); for the pinhole, where the radial part
    /// `r (1 + k1 r² + k2 r⁴ + k3 r⁶)` of `r = tan θ` does (below π/2). Scans in 1 mrad steps,
    /// then bisects; callers
    /// that need it often should keep it.
    #[must_use]
    pub fn fold_angle_rad(&self) -> Option<f64> {
        const STEP: f64 = 1e-3;
        let end = match self.lens {
            Lens::Fisheye(_) => core::f64::consts::PI,
            Lens::PlumbBob(_) => core::f64::consts::FRAC_PI_2,
        };
        let mut lo = 0.0;
        while lo + STEP < end {
            let hi = lo + STEP;
            if self.radial_slope(hi) <= 0.0 {
                let (mut a, mut b) = (lo, hi);
                for _ in 0..60 {
                    let m = 0.5 * (a + b);
                    if self.radial_slope(m) <= 0.0 {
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

    /// The slope of the lens's radial mapping at angle `theta` off axis: `dθd/dθ` for the
    /// fisheye, `d(r_d)/dr` at `r = tan θ` for the pinhole. Positive short of the fold.
    fn radial_slope(&self, theta: f64) -> f64 {
        match self.lens {
            Lens::Fisheye(k) => fisheye_slope(k, theta),
            Lens::PlumbBob(d) => plumb_bob_slope(d, theta.tan().powi(2)),
        }
    }

    /// The largest angle off axis (radians) at which a ray is usable: short of the fold; for
    /// the fisheye also short of `θd = π/2`, which OpenCV's fisheye undistortion clamps; for the
    /// pinhole at most 85° (its image plane holds nothing at 90°).
    #[must_use]
    pub fn usable_angle_rad(&self) -> f64 {
        let fold = self.fold_angle_rad();
        match self.lens {
            Lens::Fisheye(k) => {
                let fold = fold.unwrap_or(core::f64::consts::PI);
                if fisheye_theta_d(k, fold) <= core::f64::consts::FRAC_PI_2 {
                    return fold;
                }
                // θd(θ) is increasing up to the fold, so θd < π/2 is an angle bound below it.
                let (mut lo, mut hi) = (0.0, fold);
                for _ in 0..80 {
                    let m = 0.5 * (lo + hi);
                    if fisheye_theta_d(k, m) < core::f64::consts::FRAC_PI_2 {
                        lo = m;
                    } else {
                        hi = m;
                    }
                }
                lo
            }
            Lens::PlumbBob(_) => fold.unwrap_or(f64::INFINITY).min(85_f64.to_radians()),
        }
    }

    /// Mean focal length `(fx + fy) / 2`, pixels: the image scale near the optical axis.
    #[must_use]
    pub fn focal_px(&self) -> f64 {
        0.5 * (self.fx + self.fy)
    }

    /// The pixel of a distorted point `(x', y')` on the plane z = 1.
    fn pixel_of(&self, xd: f64, yd: f64) -> [f64; 2] {
        [
            self.fx * xd + self.skew * yd + self.cx,
            self.fy * yd + self.cy,
        ]
    }

    /// The distorted point `(x', y')` of a pixel: `K⁻¹` with the skew.
    fn distorted_of(&self, px: [f64; 2]) -> (f64, f64) {
        let yd = (px[1] - self.cy) / self.fy;
        let xd = (px[0] - self.cx - self.skew * yd) / self.fx;
        (xd, yd)
    }

    /// Distorted pixel of a point in the camera frame (z along the optical axis), or `None` for
    /// a point that is not finite, not in front of the lens (z <= 0), or (pinhole) past the
    /// angle where the lens model folds back.
    #[must_use]
    pub fn project(&self, p_camera: &Vector3<f64>) -> Option<[f64; 2]> {
        if !p_camera.iter().all(|v| v.is_finite()) || p_camera.z <= 0.0 {
            return None;
        }
        match self.lens {
            Lens::Fisheye(k) => {
                let r = p_camera.x.hypot(p_camera.y);
                let theta = r.atan2(p_camera.z);
                let theta_d = fisheye_theta_d(k, theta);
                // On the axis θd / r tends to 1 / z.
                let scale = if r > 1e-12 {
                    theta_d / r
                } else {
                    1.0 / p_camera.z
                };
                Some(self.pixel_of(scale * p_camera.x, scale * p_camera.y))
            }
            Lens::PlumbBob(d) => {
                let (x, y) = (p_camera.x / p_camera.z, p_camera.y / p_camera.z);
                // Past the fold the model maps the ray to a pixel another ray has.
                if !plumb_bob_unfolded(d, x * x + y * y) {
                    return None;
                }
                let (xd, yd) = plumb_bob(d, x, y);
                Some(self.pixel_of(xd, yd))
            }
        }
    }

    /// The unit ray (camera frame) seen at a distorted pixel: the inverse of [`Self::project`]
    /// (for the fisheye also for rays 90° or more off axis). `None` for a non-finite pixel or
    /// one past the angle where the lens model folds back, where no unique ray exists.
    ///
    /// The fisheye solves `θd(θ) = |(x', y')|` by Newton's method from `θ = θd`; the pinhole
    /// solves the two equations of its distortion by Newton's method from `(x', y')`; both to
    /// machine precision.
    #[must_use]
    pub fn unproject(&self, px: [f64; 2]) -> Option<Vector3<f64>> {
        if !px.iter().all(|v| v.is_finite()) {
            return None;
        }
        let (xd, yd) = self.distorted_of(px);
        match self.lens {
            Lens::Fisheye(k) => fisheye_unproject(k, xd, yd),
            Lens::PlumbBob(d) => {
                let (x, y) = plumb_bob_inverse(d, xd, yd)?;
                if !plumb_bob_unfolded(d, x * x + y * y) {
                    return None;
                }
                Some(Vector3::new(x, y, 1.0).normalize())
            }
        }
    }

    /// Undistorted normalized coordinates `(x / z, y / z)` of a distorted pixel: what OpenCV's
    /// `fisheye::undistortPoints` or `undistortPoints` returns. `None` where the ray is 90° or
    /// more off axis (it has no point on the plane z = 1) or [`Self::unproject`] fails.
    #[must_use]
    pub fn undistort(&self, px: [f64; 2]) -> Option<[f64; 2]> {
        let ray = self.unproject(px)?;
        (ray.z > 0.0).then(|| [ray.x / ray.z, ray.y / ray.z])
    }

    /// The pixel with the skew term taken out: `u − skew (v − cy) / fy`. OpenCV's
    /// `fisheye::undistortPoints`, `projectPoints` and `undistortPoints` ignore `K[0][1]`, so
    /// pixels go through this before and after them.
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

/// `θd(θ) = θ (1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸)`, the distorted angle of a ray `θ` off axis.
#[must_use]
pub fn fisheye_theta_d(k: [f64; 4], theta: f64) -> f64 {
    let t2 = theta * theta;
    let [k1, k2, k3, k4] = k;
    theta * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
}

/// `dθd/dθ` of the fisheye at `theta`.
fn fisheye_slope(k: [f64; 4], theta: f64) -> f64 {
    let t2 = theta * theta;
    let [k1, k2, k3, k4] = k;
    1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + t2 * (7.0 * k3 + t2 * 9.0 * k4)))
}

/// The slope of the pinhole's radial part `r (1 + k1 r² + k2 r⁴ + k3 r⁶)` at `r² = u`.
fn plumb_bob_slope(d: [f64; 5], u: f64) -> f64 {
    let [k1, k2, _, _, k3] = d;
    1.0 + u * (3.0 * k1 + u * (5.0 * k2 + u * 7.0 * k3))
}

fn fisheye_unproject(k: [f64; 4], xd: f64, yd: f64) -> Option<Vector3<f64>> {
    let slope = |theta: f64| fisheye_slope(k, theta);
    let theta_d = xd.hypot(yd);
    if theta_d < 1e-15 {
        return Some(Vector3::z());
    }
    let mut theta = theta_d.min(core::f64::consts::PI);
    for _ in 0..50 {
        let step = (fisheye_theta_d(k, theta) - theta_d) / slope(theta);
        theta = (theta - step).clamp(0.0, core::f64::consts::PI);
        if step.abs() < 1e-15 {
            break;
        }
    }
    // Past the angle where θd(θ) stops increasing the lens model folds back: such a pixel
    // has no unique ray.
    let solved = (fisheye_theta_d(k, theta) - theta_d).abs() <= 1e-12 * theta_d.max(1.0);
    if !solved || slope(theta) <= 0.0 || theta >= core::f64::consts::PI {
        return None;
    }
    let (sin, cos) = theta.sin_cos();
    Some(Vector3::new(sin * xd / theta_d, sin * yd / theta_d, cos))
}

/// The radial-tangential distortion of the normalized point `(x, y)`: `(x', y')`.
#[must_use]
pub fn plumb_bob(d: [f64; 5], x: f64, y: f64) -> (f64, f64) {
    let [k1, k2, p1, p2, k3] = d;
    let r2 = x * x + y * y;
    let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
    (
        x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
        y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
    )
}

/// Whether the radial part of the distortion, `r (1 + k1 r² + k2 r⁴ + k3 r⁶)`, still increases
/// everywhere out to `r² = r2` (the model has not folded back by then): its slope
/// `1 + 3 k1 u + 5 k2 u² + 7 k3 u³` (u = r²), a cubic with at most three roots, is positive at
/// 64 points of `[0, r2]` and at `r2` itself. Cheap (no trigonometry): called per pixel.
#[must_use]
pub fn plumb_bob_unfolded(d: [f64; 5], r2: f64) -> bool {
    r2.is_finite() && (1..=64).all(|i| plumb_bob_slope(d, r2 * f64::from(i) / 64.0) > 0.0)
}

/// The normalized point whose radial-tangential distortion is `(xd, yd)`: Newton's method on
/// both equations from `(xd, yd)`, to machine precision. `None` where it does not converge or
/// the distortion's Jacobian is not positive (the model folds there).
fn plumb_bob_inverse(d: [f64; 5], xd: f64, yd: f64) -> Option<(f64, f64)> {
    let [k1, k2, p1, p2, k3] = d;
    let (mut x, mut y) = (xd, yd);
    let jacobian = |x: f64, y: f64| {
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        let dr = 2.0 * k1 + r2 * (4.0 * k2 + r2 * 6.0 * k3);
        (
            radial + dr * x * x + 2.0 * p1 * y + 6.0 * p2 * x,
            dr * x * y + 2.0 * p1 * x + 2.0 * p2 * y,
            dr * x * y + 2.0 * p1 * x + 2.0 * p2 * y,
            radial + dr * y * y + 6.0 * p1 * y + 2.0 * p2 * x,
        )
    };
    for _ in 0..50 {
        let (fx, fy) = plumb_bob(d, x, y);
        let (ex, ey) = (fx - xd, fy - yd);
        let (a, b, c, e) = jacobian(x, y);
        let det = a * e - b * c;
        if !(det.is_finite() && det > 0.0) {
            return None;
        }
        let (sx, sy) = ((e * ex - b * ey) / det, (a * ey - c * ex) / det);
        x -= sx;
        y -= sy;
        if sx.hypot(sy) <= 4.0 * f64::EPSILON * (1.0 + x.hypot(y)) {
            break;
        }
    }
    let (fx, fy) = plumb_bob(d, x, y);
    let (a, b, c, e) = jacobian(x, y);
    let solved = (fx - xd).hypot(fy - yd) <= 1e-13 * (1.0 + xd.hypot(yd));
    (solved && a * e - b * c > 0.0 && x.is_finite() && y.is_finite()).then_some((x, y))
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
    camera: Camera,
    max_angle_rad: f64,
    min_side_px: f64,
}

impl MarkerView {
    /// The gate for `camera`, refusing markers whose shortest image side is below
    /// `min_side_px`.
    #[must_use]
    pub fn new(camera: Camera, min_side_px: f64) -> Self {
        Self {
            max_angle_rad: camera.usable_angle_rad(),
            camera,
            min_side_px,
        }
    }

    /// The camera.
    #[must_use]
    pub fn camera(&self) -> &Camera {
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

    fn fisheye_k(cam: &Camera) -> [f64; 4] {
        match cam.lens {
            Lens::Fisheye(k) => k,
            Lens::PlumbBob(_) => panic!("not a fisheye"),
        }
    }

    #[test]
    fn default_camera_is_the_tank_calibration() {
        let cam = Camera::default_camera();
        assert_eq!((cam.width, cam.height), (1440, 1080));
        assert!((cam.fx - 443.461445).abs() < 1e-9);
        assert!((cam.cy - 536.589714).abs() < 1e-9);
        assert!((fisheye_k(&cam)[3] + 0.0016422394287517912).abs() < 1e-15);
    }

    #[test]
    fn in_air_file_uses_first_four_coefficients() {
        let text = include_str!("../cameras/flir_senko_land.yaml");
        let cam = Camera::from_yaml_str(text, "land").unwrap();
        assert_eq!(fisheye_k(&cam), [-0.000133, 0.007506, -0.000986, -0.000111]);
    }

    #[test]
    fn optical_axis_projects_to_principal_point() {
        let cam = Camera::default_camera();
        let px = cam.project(&Vector3::new(0.0, 0.0, 1.0)).unwrap();
        assert!((px[0] - cam.cx).abs() < 1e-12 && (px[1] - cam.cy).abs() < 1e-12);
        assert!(cam.project(&Vector3::new(0.1, 0.0, -1.0)).is_none());
    }

    #[test]
    fn small_angle_projection_matches_pinhole() {
        let cam = Camera::default_camera();
        let px = cam.project(&Vector3::new(0.001, 0.0, 1.0)).unwrap();
        assert!((px[0] - (cam.cx + cam.fx * 0.001)).abs() < 1e-6);
    }

    #[test]
    fn unproject_inverts_project_beyond_ninety_degrees() {
        let cam = Camera::default_camera();
        for theta_deg in [0.0_f64, 1.0, 30.0, 60.0, 89.0, 95.0, 110.0] {
            for phi_deg in [0.0_f64, 37.0, 145.0, 260.0] {
                let (t, f) = (theta_deg.to_radians(), phi_deg.to_radians());
                let ray = Vector3::new(t.sin() * f.cos(), t.sin() * f.sin(), t.cos());
                // project() takes points in front only; rays past 90° go through the pixel math.
                let px = if ray.z > 0.0 {
                    cam.project(&ray).unwrap()
                } else {
                    let (xd, yd) = (
                        fisheye_theta_d(fisheye_k(&cam), t) * f.cos(),
                        fisheye_theta_d(fisheye_k(&cam), t) * f.sin(),
                    );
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
        let view = MarkerView::new(Camera::default_camera(), MIN_MARKER_SIDE_PX);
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
        let mut folding = Camera::default_camera();
        folding.lens = Lens::Fisheye([-0.5, 0.0, 0.0, 0.0]);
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
        let mut cam = Camera::default_camera();
        cam.lens = Lens::Fisheye([0.0, 0.0, 0.0, -0.05]); // dθd/dθ = 1 - 0.45 θ⁸ folds at θ ≈ 1.1 rad
        assert!(cam.unproject([cam.cx + 0.9 * cam.fx, cam.cy]).is_some());
        assert!(cam.unproject([cam.cx + 1.2 * cam.fx, cam.cy]).is_none());
        let fold = cam.fold_angle_rad().unwrap();
        assert!(
            (fold - (1.0_f64 / 0.45).powf(1.0 / 8.0)).abs() < 1e-9,
            "{fold}"
        );
        assert!(Camera::default_camera().fold_angle_rad().unwrap() > 1.9);
    }

    #[test]
    fn ros_and_opencv_camera_info_files_load() {
        let ros = "image_width: 1440\nimage_height: 1080\ncamera_name: cam1\n\
            camera_matrix:\n  rows: 3\n  cols: 3\n  data: [443.4, 0, 730.0, 0, 442.9, 536.6, 0, 0, 1]\n\
            distortion_model: equidistant\n\
            distortion_coefficients:\n  rows: 1\n  cols: 4\n  data: [0.019, -0.005, 0.0067, -0.0016]\n";
        let cam = Camera::from_yaml_str(ros, "ros.yaml").unwrap();
        assert_eq!((cam.width, cam.fx, cam.cy), (1440, 443.4, 536.6));
        assert_eq!(fisheye_k(&cam), [0.019, -0.005, 0.0067, -0.0016]);

        let opencv = "%YAML:1.0\n---\nimage_width: 640\nimage_height: 480\n\
            camera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 300., 0., 320., 0., 301., 240., 0., 0., 1. ]\n\
            distortion_coefficients: !!opencv-matrix\n   rows: 4\n   cols: 1\n   dt: d\n   data: [ 0.1, 0.01, 0.001, 0.0001 ]\n";
        let cam = Camera::from_yaml_str(opencv, "cv.yaml").unwrap();
        assert_eq!(
            (cam.width, cam.fy, fisheye_k(&cam)[3]),
            (640, 301.0, 0.0001)
        );

        let pinhole = ros.replace("equidistant", "plumb_bob").replace(
            "[0.019, -0.005, 0.0067, -0.0016]",
            "[0.019, -0.005, 0.0067, -0.0016, 0.001]",
        );
        let cam = Camera::from_yaml_str(&pinhole, "ros.yaml").unwrap();
        assert_eq!(
            cam.lens,
            Lens::PlumbBob([0.019, -0.005, 0.0067, -0.0016, 0.001])
        );
        let e = Camera::from_yaml_str(&ros.replace("equidistant", "rational_polynomial"), "r.yaml")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("r.yaml") && e.contains("distortion_model") && e.contains("rational"),
            "{e}"
        );
        let e = Camera::from_yaml_str(
            &ros.replace("equidistant", "plumb_bob").replace(
                "[0.019, -0.005, 0.0067, -0.0016]",
                "[0.019, -0.005, 0.0067]",
            ),
            "p.yaml",
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("distortion_coefficients") && e.contains("plumb_bob"),
            "{e}"
        );
        let unnamed = ros.replace("distortion_model: equidistant\n", "").replace(
            "[0.019, -0.005, 0.0067, -0.0016]",
            "[0.01, 0.02, 0.001, 0.002, 0.0]",
        );
        let e = Camera::from_yaml_str(&unnamed, "cv.yaml")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("distortion_model") && e.contains("plumb_bob"),
            "{e}"
        );
        let short = ros.replace("[0.019, -0.005, 0.0067, -0.0016]", "[0.1, 0.2]");
        let e = Camera::from_yaml_str(&short, "ros.yaml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("distortion_coefficients"), "{e}");
    }

    #[test]
    fn bad_files_name_the_field() {
        let no_k = "image_width: 10\nimage_height: 10\ndistortion_coeffs:\n- [0,0,0,0]\n";
        let e = Camera::from_yaml_str(no_k, "f.yaml")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("f.yaml") && e.contains("intrinsic_coeffs"),
            "{e}"
        );

        let short_k = "image_width: 10\nimage_height: 10\nintrinsic_coeffs:\n- [1,2,3]\ndistortion_coeffs:\n- [0,0,0,0]\n";
        let e = Camera::from_yaml_str(short_k, "f.yaml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("9 numbers"), "{e}");

        let neg_f = "image_width: 10\nimage_height: 10\nintrinsic_coeffs:\n- [-1,0,5,0,1,5,0,0,1]\ndistortion_coeffs:\n- [0,0,0,0]\n";
        let e = Camera::from_yaml_str(neg_f, "f.yaml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("focal"), "{e}");

        let e = Camera::from_yaml_str("[not, a, map", "f.yaml")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("f.yaml: not a camera calibration"), "{e}");

        let e = Camera::from_file(Path::new("/nonexistent/cam.yaml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("/nonexistent/cam.yaml"), "{e}");
    }

    #[test]
    fn the_bluerov2_camera_is_a_pinhole() {
        let cam = Camera::from_yaml_str(BLUEROV2_CAMERA_YAML, BLUEROV2_CAMERA_NAME).unwrap();
        assert_eq!((cam.width, cam.height), (1920, 1080));
        assert_eq!(
            cam.lens,
            Lens::PlumbBob([0.019645, 0.007271, -0.004324, -0.001628, 0.0])
        );
        assert_eq!(cam.lens.ros_name(), "plumb_bob");
        // Its radial mapping never folds; the usable angle is the pinhole's cap.
        assert!(cam.fold_angle_rad().is_none());
        assert!((cam.usable_angle_rad() - 85_f64.to_radians()).abs() < 1e-12);
    }

    #[test]
    fn pinhole_unproject_inverts_project() {
        let mut cam = Camera::from_yaml_str(BLUEROV2_CAMERA_YAML, BLUEROV2_CAMERA_NAME).unwrap();
        for skew in [0.0, 2.5] {
            cam.skew = skew;
            for theta_deg in [0.0_f64, 0.5, 10.0, 30.0, 45.0, 60.0] {
                for phi_deg in [0.0_f64, 37.0, 145.0, 260.0] {
                    let (t, f) = (theta_deg.to_radians(), phi_deg.to_radians());
                    let ray = Vector3::new(t.sin() * f.cos(), t.sin() * f.sin(), t.cos());
                    let px = cam.project(&ray).unwrap();
                    let back = cam.unproject(px).unwrap();
                    assert!(
                        (back - ray).norm() < 1e-12,
                        "θ {theta_deg}°, φ {phi_deg}°: {back:?} vs {ray:?}"
                    );
                }
            }
        }
        assert!(cam.project(&Vector3::new(0.1, 0.0, 0.0)).is_none());
        // A lens whose radial part folds at r = 1 (θ = 45°): no ray past it.
        cam.lens = Lens::PlumbBob([-1.0 / 3.0, 0.0, 0.0, 0.0, 0.0]);
        let fold = cam.fold_angle_rad().unwrap();
        assert!((fold - core::f64::consts::FRAC_PI_4).abs() < 1e-9, "{fold}");
        assert!(cam.unproject([cam.cx + 0.5 * cam.fx, cam.cy]).is_some());
        assert!(cam.unproject([cam.cx + 0.7 * cam.fx, cam.cy]).is_none());
        // A ray past the fold has no pixel of its own: none is given.
        let at = |deg: f64| Vector3::new(deg.to_radians().tan(), 0.0, 1.0);
        assert!(cam.project(&at(40.0)).is_some());
        assert!(cam.project(&at(50.0)).is_none());
    }

    #[test]
    fn cameras_serialize_with_their_lens() {
        let fisheye = Camera::default_camera();
        let json = serde_json::to_string(&fisheye).unwrap();
        assert!(
            json.contains("\"k\":[") && !json.contains("plumb_bob"),
            "{json}"
        );
        assert_eq!(serde_json::from_str::<Camera>(&json).unwrap(), fisheye);
        let pinhole = Camera::from_yaml_str(BLUEROV2_CAMERA_YAML, BLUEROV2_CAMERA_NAME).unwrap();
        let json = serde_json::to_string(&pinhole).unwrap();
        assert!(json.contains("\"plumb_bob\":["), "{json}");
        assert_eq!(serde_json::from_str::<Camera>(&json).unwrap(), pinhole);
        let both = json.replace("\"plumb_bob\"", "\"k\":[0,0,0,0],\"plumb_bob\"");
        let e = serde_json::from_str::<Camera>(&both)
            .unwrap_err()
            .to_string();
        assert!(e.contains("both"), "{e}");
    }
}
